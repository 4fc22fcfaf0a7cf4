"""Reference trajectories for the controller, in the z-up world frame.

Every trajectory is a frozen dataclass with ``duration_s`` (its nominal length, s) and
``evaluate(t_s) -> FlatReference``: position and its derivatives up to snap, yaw with its
rate and acceleration, at the times ``t_s`` (shape (n,), s from the trajectory's start).
Derivatives are analytic. The controller evaluates a whole prediction horizon every
control step, so ``evaluate`` is vectorised over times and costs a handful of numpy calls:
each trajectory is a fixed linear combination of a few basis functions of time (sines,
powers), so the whole reference is one small matrix product of a basis (n, m) with
coefficients (m, 18) computed once at construction.

Beyond ``duration_s`` the analytic formula continues (a waypoint keeps holding, a helix
keeps climbing); the runner decides what happens after the duration.

Trajectories start at the origin with yaw 0 (the start pose) unless a class says
otherwise; :class:`Relative` places one at the vehicle's actual start pose. Yaw is never
wrapped: it is a smooth function of time; wrap it where angles are compared.

Mission files describe a trajectory with one of the specs of
:mod:`mission.trajectory_specs`, whose ``build_trajectory`` makes it one of these.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.polynomial import Polynomial
from numpy.typing import NDArray

from offboard.reference import FlatReference, Trajectory

__all__ = [
    "MIN_SNAP_PEAK_SPEED_FACTOR",
    "FigureEight",
    "Helix",
    "MinSnapWaypoint",
    "Ramped",
    "Relative",
    "Waypoint",
    "min_snap_transfer_s",
]

FloatArray = NDArray[np.float64]
MAX_EXTENT_M = 1000.0  # mission files beyond this are typos, not flights
MAX_SPEED_M_S = 30.0
Vec3 = tuple[float, float, float]

# Columns of the flat (n, 18) array the basis products give: 5 position derivatives x 3
# axes, row-major (so [:, :15] is a view of shape (n, 5, 3)), then yaw, rate, accel.
_N_OUT = 18
_YAW = 15

# The rest-to-rest minimum-snap profile on s in [0, 1]: P(s) = 35 s^4 - 84 s^5 + 70 s^6
# - 20 s^7, the degree-7 polynomial with P(0) = 0, P(1) = 1 and zero first to third
# derivatives at both ends. Its peak slope is P'(1/2) = 35/16.
_P7 = np.array([0.0, 0.0, 0.0, 0.0, 35.0, -84.0, 70.0, -20.0])
MIN_SNAP_PEAK_SPEED_FACTOR = 35.0 / 16.0  # peak speed = factor * distance / transfer time


def _as_times(t_s: Any) -> FloatArray:
    t = np.asarray(t_s, dtype=np.float64)
    if t.ndim != 1:
        raise ValueError(f"t_s must have shape (n,), got {t.shape}")
    return t


def _powers(x: FloatArray, degree: int) -> FloatArray:
    """x^0 .. x^degree, shape (n, degree + 1), as a running product: as fast as
    ``np.power`` for x >= 0 and about ten times faster for negative x (np.power's slow
    path)."""
    out = np.empty((degree + 1, x.shape[0]))
    out[0] = 1.0
    out[1:] = x
    np.multiply.accumulate(out, axis=0, out=out)
    return out.T


def _reference(t: FloatArray, out: FloatArray) -> FlatReference:
    """FlatReference viewing a flat (n, 18) array (no copies)."""
    return FlatReference(
        t_s=t, pos_derivs_m=out[:, :_YAW].reshape(t.shape[0], 5, 3), yaw_derivs=out[:, _YAW:]
    )


def _sinusoid_rows(amplitude: float, omega: float, quarter_turns: int = 0) -> FloatArray:
    """Derivatives 0..4 of ``amplitude * sin(omega t + quarter_turns pi/2)`` as
    coefficients of the basis (sin(omega t), cos(omega t)): shape (2, 5)."""
    cos_q, sin_q = (1.0, 0.0, -1.0, 0.0), (0.0, 1.0, 0.0, -1.0)  # exact at multiples of pi/2
    rows = np.zeros((2, 5))
    for k in range(5):
        # d^k/dt^k sin(w t + phi) = w^k sin(w t + phi + k pi/2)
        m = (quarter_turns + k) % 4
        rows[0, k] = amplitude * omega**k * cos_q[m]
        rows[1, k] = amplitude * omega**k * sin_q[m]
    return rows


def _check_positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")


# ---------------------------------------------------------------------------------------
# Trajectories


@dataclass(frozen=True)
class Waypoint:
    """The paper's step: a constant reference at ``target_m`` (m) and ``yaw_rad`` from
    t = 0, all derivatives zero."""

    target_m: Vec3
    yaw_rad: float = 0.0
    duration_s: float = 100.0
    _row: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        row = np.zeros((1, _N_OUT))
        row[0, 0:3] = self.target_m
        row[0, _YAW] = self.yaw_rad
        object.__setattr__(self, "_row", row)

    def evaluate(self, t_s: FloatArray) -> FlatReference:
        t = _as_times(t_s)
        return _reference(t, np.repeat(self._row, t.shape[0], axis=0))


def min_snap_transfer_s(distance: float, peak_rate: float) -> float:
    """Transfer time (s) of the rest-to-rest minimum-snap profile that covers
    ``distance`` with peak rate ``peak_rate`` (m and m/s, or rad and rad/s):
    35/16 |distance| / peak_rate."""
    _check_positive("peak rate", peak_rate)
    return MIN_SNAP_PEAK_SPEED_FACTOR * abs(distance) / peak_rate


@dataclass(frozen=True)
class MinSnapWaypoint:
    """Smooth rest-to-rest transfer from ``start_m`` to ``target_m`` (m) in ``transfer_s``
    (s): the single minimum-snap segment with zero velocity, acceleration and jerk at
    both ends, p(t) = start + (target - start) P(t / transfer_s) with the degree-7 P
    above. It holds the target afterwards (and the start before t = 0). Yaw follows the
    same profile from ``yaw_start_rad`` to ``yaw_rad``.

    Snap is not constrained at the ends, so it jumps there: it is 840 d / T^4 from t = 0
    and zero from ``transfer_s`` on. Peak speed: 35/16 d / T, at T/2.
    """

    start_m: Vec3
    target_m: Vec3
    yaw_start_rad: float = 0.0
    yaw_rad: float = 0.0
    transfer_s: float = 10.0
    duration_s: float = 100.0
    _coeffs: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _check_positive("transfer_s", self.transfer_s)
        # profile[:, k]: coefficients, in powers of s = t / T, of d^k P(t / T) / dt^k
        p = Polynomial(_P7)
        profile = np.zeros((8, 5))
        for k in range(5):
            coef = np.asarray(p.deriv(k).coef, dtype=np.float64) / self.transfer_s**k
            profile[: coef.size, k] = coef
        start = np.asarray(self.start_m, dtype=np.float64)
        delta = np.asarray(self.target_m, dtype=np.float64) - start
        coeffs = np.zeros((8, _N_OUT))
        coeffs[:, :_YAW] = (profile[:, :, None] * delta).reshape(8, _YAW)
        coeffs[:, _YAW:] = profile[:, :3] * (self.yaw_rad - self.yaw_start_rad)
        coeffs[0, 0:3] += start
        coeffs[0, _YAW] += self.yaw_start_rad
        object.__setattr__(self, "_coeffs", coeffs)

    @classmethod
    def with_peak_speed(
        cls,
        start_m: Vec3,
        target_m: Vec3,
        peak_speed_m_s: float,
        *,
        yaw_start_rad: float = 0.0,
        yaw_rad: float = 0.0,
        peak_yaw_rate_rad_s: float | None = None,
        min_transfer_s: float = 1.0,
        duration_s: float = 100.0,
    ) -> MinSnapWaypoint:
        """The transfer whose peak speed is ``peak_speed_m_s`` (transfer_s = 35/16 d / v),
        lengthened if needed to keep the peak yaw rate within ``peak_yaw_rate_rad_s``,
        and never shorter than ``min_transfer_s`` (which also covers d = 0)."""
        distance = float(np.linalg.norm(np.subtract(target_m, start_m)))
        transfer_s = max(min_snap_transfer_s(distance, peak_speed_m_s), min_transfer_s)
        if peak_yaw_rate_rad_s is not None:
            yaw_change = yaw_rad - yaw_start_rad
            transfer_s = max(transfer_s, min_snap_transfer_s(yaw_change, peak_yaw_rate_rad_s))
        return cls(
            start_m=start_m,
            target_m=target_m,
            yaw_start_rad=yaw_start_rad,
            yaw_rad=yaw_rad,
            transfer_s=transfer_s,
            duration_s=duration_s,
        )

    def evaluate(self, t_s: FloatArray) -> FlatReference:
        t = _as_times(t_s)
        s = (t * (1.0 / self.transfer_s)).clip(0.0, 1.0)
        out = _powers(s, 7) @ self._coeffs
        # Clipping s holds the ends, where velocity, acceleration and jerk of the profile
        # vanish; snap does not, so zero it outside [0, T) explicitly.
        out[:, 12:15] *= ((t >= 0.0) & (t < self.transfer_s))[:, None]
        return _reference(t, out)


@dataclass(frozen=True)
class Helix:
    """The paper's helix (34): x = r sin(w t), y = -r + r cos(w t), z = c t + a sin(w t),
    constant yaw. The defaults give the paper's x = sin(pi t/10), y = -1 + cos(pi t/10),
    z = t + sin(pi t/10). It starts at the origin with velocity (r w, 0, c + a w): wrap it
    in :class:`Ramped` to start from rest."""

    radius_m: float = 1.0  # r
    angular_rate_rad_s: float = math.pi / 10.0  # w
    climb_rate_m_s: float = 1.0  # c
    z_amplitude_m: float = 1.0  # a
    yaw_rad: float = 0.0
    duration_s: float = 100.0
    _coeffs: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        r, w = self.radius_m, self.angular_rate_rad_s
        c, a = self.climb_rate_m_s, self.z_amplitude_m
        coeffs = np.zeros((4, _N_OUT))  # basis (sin w t, cos w t, t, 1)
        coeffs[0:2, 0:_YAW:3] = _sinusoid_rows(r, w)  # x
        coeffs[0:2, 1:_YAW:3] = _sinusoid_rows(r, w, 1)  # y: r cos(w t) (+ the -r below)
        coeffs[0:2, 2:_YAW:3] = _sinusoid_rows(a, w)  # z (+ c t below)
        coeffs[2, 2] = c
        coeffs[3, 5] = c
        coeffs[3, 1] = -r
        coeffs[3, _YAW] = self.yaw_rad
        object.__setattr__(self, "_coeffs", coeffs)

    def evaluate(self, t_s: FloatArray) -> FlatReference:
        t = _as_times(t_s)
        wt = t * self.angular_rate_rad_s
        basis = np.empty((t.shape[0], 4))
        np.sin(wt, out=basis[:, 0])
        np.cos(wt, out=basis[:, 1])
        basis[:, 2] = t
        basis[:, 3] = 1.0
        return _reference(t, basis @ self._coeffs)


# Faa di Bruno to 4th order for p(t) = f(tau(t)), with u_k = d^k tau / dt^k:
#   p'    = f' u1
#   p''   = f'' u1^2 + f' u2
#   p'''  = f''' u1^3 + 3 f'' u1 u2 + f' u3
#   p'''' = f'''' u1^4 + 6 f''' u1^2 u2 + f'' (3 u2^2 + 4 u1 u3) + f' u4
# written as p^(k) = sum_j B[k, j] f^(j): (k, j) -> terms (coefficient, factors), the
# factors indexing (1, u1, u2, u3, u4).
_FAA_DI_BRUNO: dict[tuple[int, int], tuple[tuple[float, tuple[int, ...]], ...]] = {
    (0, 0): ((1.0, ()),),
    (1, 1): ((1.0, (1,)),),
    (2, 1): ((1.0, (2,)),),
    (2, 2): ((1.0, (1, 1)),),
    (3, 1): ((1.0, (3,)),),
    (3, 2): ((3.0, (1, 2)),),
    (3, 3): ((1.0, (1, 1, 1)),),
    (4, 1): ((1.0, (4,)),),
    (4, 2): ((3.0, (2, 2)), (4.0, (1, 3))),
    (4, 3): ((6.0, (1, 1, 2)),),
    (4, 4): ((1.0, (1, 1, 1, 1)),),
}
_WARP_DEGREE = 28  # of u1^4 = P^4


def _time_warp_coeffs(ramp_s: float) -> FloatArray:
    """Coefficients (29, 26), in powers of x = 2 t / ramp_s - 1, of the time warp tau and
    of the 25 entries (row-major) of the Faa di Bruno matrix B, valid for t in [0, ramp_s].

    tau'(t) = P(t / T), the degree-7 profile above: it rises from 0 to 1 and the 2nd to
    4th derivatives of tau vanish at both ends, so tau is C^4 with tau = t - T/2 after the
    ramp (tau = T W(t / T) on it, W the integral of P, W(1) = 1/2) and tau = 0 before it.
    The entries of B are polynomials of the u_k, hence of x; expanding them here turns the
    whole composition into one matrix product per call. Powers of x on [-1, 1] rather than
    of t / T on [0, 1] keep the degree-28 expansion well conditioned (coefficient sums
    below 300, so rounding errors about 1e-14; in powers of t / T the bound is 4e-7).
    """
    half = Polynomial([0.5, 0.5])  # t / T = (x + 1) / 2
    p = Polynomial(_P7)(half)
    dx_dt = 2.0 / ramp_s
    u = [Polynomial([1.0]), p, *(p.deriv(k) * dx_dt**k for k in (1, 2, 3))]
    columns = [ramp_s * Polynomial(np.append(0.0, _P7 / np.arange(1.0, 9.0)))(half)]
    for k in range(5):
        for j in range(5):
            entry = Polynomial([0.0])
            for coeff, factors in _FAA_DI_BRUNO.get((k, j), ()):
                term = Polynomial([coeff])
                for i in factors:
                    term = term * u[i]
                entry = entry + term
            columns.append(entry)
    coeffs = np.zeros((_WARP_DEGREE + 1, len(columns)))
    for i, poly in enumerate(columns):
        coeffs[: poly.coef.size, i] = poly.coef
    return coeffs


@dataclass(frozen=True)
class Ramped:
    """``inner`` started from rest: evaluated at a warped time tau(t) that accelerates
    smoothly from standstill (tau' = 0) to the real clock (tau' = 1) over ``ramp_s`` (s),
    and is t - ramp_s/2 afterwards (so after the ramp this is ``inner`` delayed by
    ramp_s/2). Derivatives are composed exactly (Faa di Bruno to 4th order); tau is C^4, so
    position to snap stay continuous and the start is at rest (zero velocity,
    acceleration, jerk and snap). The speed never exceeds the inner trajectory's
    (0 <= tau' <= 1); the acceleration may, during the ramp. Before t = 0 it holds
    inner(0).

    ``duration_s`` is ``inner.duration_s + ramp_s / 2``, when the warped clock reaches the
    end of the inner trajectory."""

    inner: Trajectory
    ramp_s: float
    _coeffs: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _check_positive("ramp_s", self.ramp_s)
        object.__setattr__(self, "_coeffs", _time_warp_coeffs(self.ramp_s))

    @property
    def duration_s(self) -> float:
        return self.inner.duration_s + 0.5 * self.ramp_s

    def evaluate(self, t_s: FloatArray) -> FlatReference:
        t = _as_times(t_s)
        n = t.shape[0]
        T = self.ramp_s
        if n and t.min() >= T:
            # Past the ramp (most of a mission): tau = t - T/2 and B is the identity.
            ref = self.inner.evaluate(t - 0.5 * T)
            return FlatReference(t_s=t, pos_derivs_m=ref.pos_derivs_m, yaw_derivs=ref.yaw_derivs)
        x = (t * (2.0 / T) - 1.0).clip(-1.0, 1.0)
        warp = _powers(x, _WARP_DEGREE) @ self._coeffs  # (n, 26): tau on the ramp, B
        ref = self.inner.evaluate(warp[:, 0] + np.maximum(t - T, 0.0))
        b = warp[:, 1:].reshape(n, 5, 5)
        pos = b @ ref.pos_derivs_m
        yaw = (b[:, :3, :3] @ ref.yaw_derivs[:, :, None])[:, :, 0]
        return FlatReference(t_s=t, pos_derivs_m=pos, yaw_derivs=yaw)


@dataclass(frozen=True)
class _Lissajous:
    """x = A sin(w t), y = (A/2) sin(2 w t), z = altitude: the figure eight's curve."""

    amplitude_m: float
    angular_rate_rad_s: float
    altitude_m: float
    duration_s: float
    _coeffs: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        A, w = self.amplitude_m, self.angular_rate_rad_s
        coeffs = np.zeros((5, _N_OUT))  # basis (sin wt, cos wt, sin 2wt, cos 2wt, 1)
        coeffs[0:2, 0:_YAW:3] = _sinusoid_rows(A, w)
        coeffs[2:4, 1:_YAW:3] = _sinusoid_rows(A / 2.0, 2.0 * w)
        coeffs[4, 2] = self.altitude_m
        object.__setattr__(self, "_coeffs", coeffs)

    def evaluate(self, t_s: FloatArray) -> FlatReference:
        t = _as_times(t_s)
        wt = t * self.angular_rate_rad_s
        basis = np.empty((t.shape[0], 5))
        np.sin(wt, out=basis[:, 0])
        np.cos(wt, out=basis[:, 1])
        wt += wt
        np.sin(wt, out=basis[:, 2])
        np.cos(wt, out=basis[:, 3])
        basis[:, 4] = 1.0
        return _reference(t, basis @ self._coeffs)


@dataclass(frozen=True)
class FigureEight:
    """Figure eight (lemniscate of Gerono, a 1:2 Lissajous curve) in the horizontal plane:
    x = A sin(w t), y = (A/2) sin(2 w t), z = ``altitude_m``, yaw 0, w = 2 pi / period_s.
    With ``ramp_s > 0`` it starts from rest through :class:`Ramped` (and after the ramp
    runs ramp_s/2 behind the bare curve); ``ramp_s = 0`` starts at full speed.

    The curve's speed is A w sqrt(cos^2(w t) + cos^2(2 w t)): largest, sqrt(2) A w, at
    the crossing (where both cosines are 1, so the peak is known in closed form and
    needs no numerical search). The ramp never exceeds it.
    """

    amplitude_m: float
    period_s: float
    altitude_m: float = 0.0
    duration_s: float = 100.0
    ramp_s: float = 5.0
    _path: _Lissajous | Ramped = field(init=False, repr=False, compare=False)

    PEAK_SPEED_FACTOR = math.sqrt(2.0)  # peak speed / (A w); a class constant, not a field

    def __post_init__(self) -> None:
        _check_positive("amplitude_m", self.amplitude_m)
        _check_positive("period_s", self.period_s)
        if not (math.isfinite(self.ramp_s) and self.ramp_s >= 0.0):
            raise ValueError(f"ramp_s must be >= 0, got {self.ramp_s!r}")
        curve = _Lissajous(
            self.amplitude_m, 2.0 * math.pi / self.period_s, self.altitude_m, self.duration_s
        )
        path = curve if self.ramp_s == 0.0 else Ramped(curve, self.ramp_s)
        object.__setattr__(self, "_path", path)

    @property
    def peak_speed_m_s(self) -> float:
        return self.PEAK_SPEED_FACTOR * self.amplitude_m * 2.0 * math.pi / self.period_s

    @classmethod
    def from_peak_speed(
        cls,
        peak_speed_m_s: float,
        amplitude_m: float,
        altitude_m: float = 0.0,
        duration_s: float = 100.0,
        ramp_s: float = 5.0,
    ) -> FigureEight:
        """The figure eight of amplitude ``amplitude_m`` whose peak speed is exactly
        ``peak_speed_m_s``: period_s = 2 pi sqrt(2) A / v_peak."""
        _check_positive("peak_speed_m_s", peak_speed_m_s)
        _check_positive("amplitude_m", amplitude_m)
        period_s = 2.0 * math.pi * cls.PEAK_SPEED_FACTOR * amplitude_m / peak_speed_m_s
        return cls(amplitude_m, period_s, altitude_m, duration_s, ramp_s)

    def evaluate(self, t_s: FloatArray) -> FlatReference:
        return self._path.evaluate(t_s)


@dataclass(frozen=True)
class Relative:
    """``inner`` placed at a start pose: the position and all its derivatives rotated
    about z by ``yaw_rad``, then ``origin_m`` (z-up world, m) added to the position;
    ``yaw_rad`` added to the yaw."""

    inner: Trajectory
    origin_m: Vec3
    yaw_rad: float = 0.0
    _rot_t: FloatArray = field(init=False, repr=False, compare=False)
    _offset: FloatArray = field(init=False, repr=False, compare=False)
    _yaw_offset: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        object.__setattr__(self, "_rot_t", rot.T.copy())
        offset = np.zeros((5, 3))  # added to all derivatives: faster than to one row
        offset[0] = self.origin_m
        object.__setattr__(self, "_offset", offset)
        object.__setattr__(self, "_yaw_offset", np.array([self.yaw_rad, 0.0, 0.0]))

    @property
    def duration_s(self) -> float:
        return self.inner.duration_s

    def evaluate(self, t_s: FloatArray) -> FlatReference:
        ref = self.inner.evaluate(t_s)
        n = ref.t_s.shape[0]
        # Rows are vectors: v R^T = (R v)^T; one (5n, 3) product rather than n batched ones.
        pos = (ref.pos_derivs_m.reshape(5 * n, 3) @ self._rot_t).reshape(n, 5, 3)
        pos += self._offset
        yaw = ref.yaw_derivs + self._yaw_offset
        return FlatReference(t_s=ref.t_s, pos_derivs_m=pos, yaw_derivs=yaw)
