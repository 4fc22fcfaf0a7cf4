"""Rigid-body multirotor physics in world NED / body FRD, integrated with fixed-step RK4.

    p_dot = v
    m v_dot = -T R e3 + m g e3 - k_v v + m d(t)        T = b sum w_i^2 (along -z_FRD)
    q_dot = 0.5 q * [0, w]                               q: body FRD -> NED
    J w_dot = tau - w x (J w) - w x h - k_w w            h = -Ip sum_i(spin_i w_i) e3_FRD
    w_i_dot = (clip(w_cmd_i) - w_i) / tau_m              (tau_m = 0: w_i = clip(w_cmd_i))

``d(t)`` is the wind acceleration (``sitl_plant.wind``). The rotor-speed lag is linear
with a command held over each ``step`` call, so it is solved exactly (exponential)
rather than integrated; the forces and torques it produces are then exact at every RK4
stage time. The 13 rigid-body states are integrated as floats by
:func:`sitl_plant.rigid_body.rk4_steps`, compiled with numba where it is installed (numpy
on 3-vectors costs about 1 us per call, far too slow for a 1 kHz loop at 20x real time).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sitl_plant.airframe import G_M_S2, Airframe
from sitl_plant.floats import float_list
from sitl_plant.quat import qbody_z, qfrom_yaw, qrotate_inverse
from sitl_plant.rigid_body import COMPILED, rigid_body_constants, rk4_steps
from sitl_plant.wind import ConstantWind, NoWind, WindModel, accel_ned_many

Vec = NDArray[np.float64]
# (T, tau_x, tau_y, tau_z, h_z): collective thrust (N, along -z_FRD), torque (N m, FRD) and
# the rotors' angular momentum along z_FRD (N m s)
Wrench = tuple[float, float, float, float, float]
# the wrench samples of a call of Plant.step: rows of 5 (an array for the compiled steps)
Samples = NDArray[np.float64] | list[Wrench]


def _frozen_vector(value: ArrayLike, size: int | None, name: str) -> Vec:
    array = np.array(value, dtype=float)
    if array.ndim != 1 or (size is not None and array.shape[0] != size):
        expected = f"({size},)" if size is not None else "1-D"
        raise ValueError(f"{name} must have shape {expected}, got {array.shape}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class PlantState:
    """Vehicle state. Arrays are copied and read-only (so one snapshot may be shared).

    pos_ned_m (3,): position, world NED (m). vel_ned_m_s (3,): velocity, NED (m/s).
    q_wxyz (4,): attitude, body FRD -> NED. rates_frd_rad_s (3,): body rates, FRD (rad/s).
    rotor_speeds_rad_s (n,): rotor speeds (rad/s, >= 0).
    """

    pos_ned_m: Vec
    vel_ned_m_s: Vec
    q_wxyz: Vec
    rates_frd_rad_s: Vec
    rotor_speeds_rad_s: Vec

    def __post_init__(self) -> None:
        object.__setattr__(self, "pos_ned_m", _frozen_vector(self.pos_ned_m, 3, "pos_ned_m"))
        object.__setattr__(self, "vel_ned_m_s", _frozen_vector(self.vel_ned_m_s, 3, "vel_ned_m_s"))
        object.__setattr__(self, "q_wxyz", _frozen_vector(self.q_wxyz, 4, "q_wxyz"))
        object.__setattr__(
            self, "rates_frd_rad_s", _frozen_vector(self.rates_frd_rad_s, 3, "rates_frd_rad_s")
        )
        object.__setattr__(
            self,
            "rotor_speeds_rad_s",
            _frozen_vector(self.rotor_speeds_rad_s, None, "rotor_speeds_rad_s"),
        )
        if not float(np.linalg.norm(self.q_wxyz)) > 0.0:
            raise ValueError("q_wxyz must be a non-zero quaternion")


WIND_BLOCK_STEPS = 1000  # physics steps of wind sampled at once (1 s at 1 kHz)


def _rotor_coefficients(airframe: Airframe) -> tuple[tuple[float, ...], ...]:
    """Per rotor: its mixer column (T, tau_x, tau_y, tau_z per w^2) and its angular
    momentum along z_FRD per rad/s (spin +1 has momentum up, i.e. along -z_FRD)."""
    mixer = airframe.mixer_matrix()
    ip = airframe.rotor_inertia_kg_m2
    return tuple(
        (*(float(v) for v in mixer[:, i]), -ip * rotor.spin)
        for i, rotor in enumerate(airframe.rotors)
    )


def _steady_wrench(rotors: tuple[tuple[float, ...], ...], speeds: list[float]) -> Wrench:
    """Wrench ``(T, tau_x, tau_y, tau_z, h_z)`` of rotors held at ``speeds`` (rad/s):
    the mixer columns weighted by the speeds squared, the angular momenta by the speeds."""
    thrust = tau_x = tau_y = tau_z = h_z = 0.0
    for (mt, mx, my, mz, hk), w in zip(rotors, speeds, strict=True):
        sq = w * w
        thrust += mt * sq
        tau_x += mx * sq
        tau_y += my * sq
        tau_z += mz * sq
        h_z += hk * w
    return thrust, tau_x, tau_y, tau_z, h_z


def _wrench_coefficients(
    rotors: tuple[tuple[float, ...], ...], target: list[float], offset: list[float]
) -> tuple[Wrench, Wrench, tuple[float, float, float, float]]:
    """Wrench ``(T, tau_x, tau_y, tau_z, h_z)`` as ``A + B E + C E^2`` for rotor speeds
    ``w_i = target_i + offset_i E`` (E = exp(-t / tau_m)); h_z: rotor angular momentum
    along z_FRD (N m s), which has no E^2 term (C has four entries). One pass over the
    rotors, each sum in rotor order."""
    ta = xa = ya = za = ha = tb = xb = yb = zb = hb = tc = xc = yc = zc = 0.0
    for (mt, mx, my, mz, hk), wc, wd in zip(rotors, target, offset, strict=True):
        sa, sb, sc = wc * wc, 2.0 * wc * wd, wd * wd
        ta += mt * sa
        xa += mx * sa
        ya += my * sa
        za += mz * sa
        ha += hk * wc
        tb += mt * sb
        xb += mx * sb
        yb += my * sb
        zb += mz * sb
        hb += hk * wd
        tc += mt * sc
        xc += mx * sc
        yc += my * sc
        zc += mz * sc
    return (ta, xa, ya, za, ha), (tb, xb, yb, zb, hb), (tc, xc, yc, zc)


class Plant:
    """The simulated vehicle.

    ``ground_down_m``: the ground is the plane ``z_ned = ground_down_m`` (None: no
    ground). A vehicle on it whose net force does not lift it rests (velocity and rates
    zero, attitude kept); touching down stops the vertical motion and records the
    downward speed in ``last_touchdown_speed_m_s``. Default initial state: at rest,
    level, facing north, rotors stopped, at the origin.
    """

    def __init__(
        self,
        airframe: Airframe,
        wind: WindModel | None = None,
        physics_rate_hz: float = 1000.0,
        ground_down_m: float | None = 0.0,
        initial: PlantState | None = None,
    ) -> None:
        if not physics_rate_hz > 0.0:
            raise ValueError(f"physics_rate_hz must be > 0, got {physics_rate_hz!r}")
        self.airframe = airframe
        self.wind: WindModel = wind if wind is not None else NoWind()
        self.physics_rate_hz = float(physics_rate_hz)
        self.dt_s = 1.0 / self.physics_rate_hz
        self.ground_down_m = None if ground_down_m is None else float(ground_down_m)
        self.last_touchdown_speed_m_s: float | None = None
        self._n = len(airframe.rotors)
        # Constant wind models are sampled once instead of at every RK4 stage.
        self._constant_wind = (
            self.wind.accel_ned(0.0) if isinstance(self.wind, NoWind | ConstantWind) else None
        )
        self._constants = rigid_body_constants(airframe)
        self._rotor_coeffs = _rotor_coefficients(airframe)
        if initial is None:
            initial = PlantState(
                pos_ned_m=np.zeros(3),
                vel_ned_m_s=np.zeros(3),
                q_wxyz=np.array([1.0, 0.0, 0.0, 0.0]),
                rates_frd_rad_s=np.zeros(3),
                rotor_speeds_rad_s=np.zeros(self._n),
            )
        self.reset(initial)

    # -- state -------------------------------------------------------------------------

    def reset(self, state: PlantState, t_s: float = 0.0) -> None:
        """Set the state and the clock (s); clears the touchdown record."""
        if state.rotor_speeds_rad_s.shape != (self._n,):
            raise ValueError(
                f"rotor_speeds_rad_s must have {self._n} values for airframe "
                f"{self.airframe.name!r}, got {state.rotor_speeds_rad_s.shape}"
            )
        q = state.q_wxyz / float(np.linalg.norm(state.q_wxyz))
        self._y = [
            *(float(v) for v in state.pos_ned_m),
            *(float(v) for v in state.vel_ned_m_s),
            *(float(v) for v in q),
            *(float(v) for v in state.rates_frd_rad_s),
        ]
        self._w = [float(v) for v in state.rotor_speeds_rad_s]
        self._snapshot: PlantState | None = None
        # (first step, samples) of _wind_block_at, from this clock
        self._wind_block: tuple[int, NDArray[np.float64]] | None = None
        self._t0_s = float(t_s)
        self._steps = 0
        self.last_touchdown_speed_m_s = None
        self._resting = False
        if self.ground_down_m is not None and self._y[2] >= self.ground_down_m:
            self._y[2] = self.ground_down_m
            self._resting = not self._lifts(self._y, self._wrench_now(), self._wind_at(self.t_s))
            if self._resting:
                self._rest()

    @property
    def t_s(self) -> float:
        """Simulation time (s); a step count times the step, so it does not drift."""
        return self._t0_s + self._steps * self.dt_s

    @property
    def state(self) -> PlantState:
        """A snapshot of the current state (NED / FRD); the same (read-only) object until
        the plant steps or is reset."""
        if self._snapshot is None:
            y = self._y
            self._snapshot = PlantState(
                pos_ned_m=np.array(y[0:3]),
                vel_ned_m_s=np.array(y[3:6]),
                q_wxyz=np.array(y[6:10]),
                rates_frd_rad_s=np.array(y[10:13]),
                rotor_speeds_rad_s=np.array(self._w),
            )
        return self._snapshot

    def rigid_body_state(self) -> tuple[float, ...]:
        """The 13 rigid-body states as floats, without building a ``PlantState``:
        position NED (3), velocity NED (3), ``q_wxyz`` (4), body rates FRD (3)."""
        return tuple(self._y)

    def rotor_speeds_floats(self) -> tuple[float, ...]:
        """Rotor speeds (n,) in rad/s as floats."""
        return tuple(self._w)

    @property
    def on_ground(self) -> bool:
        """True while resting on the ground (held by it)."""
        return self._resting

    def hover_state(self, pos_ned_m: ArrayLike, yaw_rad: float = 0.0) -> PlantState:
        """A state hovering at ``pos_ned_m`` (NED, m) with heading ``yaw_rad`` (rad, from
        north towards east): level, at rest, rotors at the speeds that balance the weight."""
        return PlantState(
            pos_ned_m=np.asarray(pos_ned_m, dtype=float),
            vel_ned_m_s=np.zeros(3),
            q_wxyz=np.array(qfrom_yaw(yaw_rad)),
            rates_frd_rad_s=np.zeros(3),
            rotor_speeds_rad_s=self.airframe.hover_rotor_speeds_rad_s(),
        )

    # -- dynamics ----------------------------------------------------------------------

    def step(self, rotor_speed_cmd_rad_s: ArrayLike, duration_s: float) -> None:
        """Advance ``duration_s`` (s, rounded to a whole number of physics steps) holding
        the rotor speed command (n,) in rad/s; commands are clipped to the speed range."""
        if duration_s < 0.0:
            raise ValueError(f"duration_s must be >= 0, got {duration_s!r}")
        count = round(duration_s * self.physics_rate_hz)
        cmd = float_list(rotor_speed_cmd_rad_s)
        if len(cmd) != self._n:
            raise ValueError(f"expected {self._n} rotor speed commands, got {len(cmd)}")
        af = self.airframe
        lo, hi = af.rotor_speed_min_rad_s, af.rotor_speed_max_rad_s
        target = [min(max(c, lo), hi) if c == c else lo for c in cmd]  # NaN -> stopped
        lag = af.motor_time_constant_s > 0.0
        offset = [w - c for w, c in zip(self._w, target, strict=True)] if lag else [0.0] * self._n
        self._snapshot = None
        if count == 0:
            if not lag:
                self._w = target
            return
        wrenches, decay = self._wrench_samples(target, offset, count)
        self._integrate(wrenches, self._wind_samples(count))
        self._steps += count
        self._w = [c + d * decay for c, d in zip(target, offset, strict=True)] if lag else target

    def _wrench_samples(
        self, target: list[float], offset: list[float], count: int
    ) -> tuple[Samples, float]:
        """The rotors' wrench at the start of ``count`` physics steps, then at the middle
        and end of each (2 count + 1 rows of 5), and the lag's decay factor at the end.
        Rotor speeds are ``target + offset E`` with ``E = exp(-t / tau_m)`` (the lag,
        solved exactly), E a running product of half-step factors. Float tuples for the
        Python steps (numpy on so few rows cost them more than the rows themselves), an
        array for the compiled ones, which take one: the same operations in the same
        order, so both hold the same bits."""
        if not any(offset):  # rotors at their targets: one wrench over the whole call
            steady = [_steady_wrench(self._rotor_coeffs, target)] * (2 * count + 1)
            return (np.array(steady) if COMPILED else steady), 1.0
        (t0, x0, y0, z0, h0), (t1, x1, y1, z1, h1), (t2, x2, y2, z2) = _wrench_coefficients(
            self._rotor_coeffs, target, offset
        )
        factor = math.exp(-0.5 * self.dt_s / self.airframe.motor_time_constant_s)
        rows: list[Wrench] = []
        e = 1.0
        for i in range(2 * count + 1):
            if i:
                e *= factor
            ee = e * e
            rows.append((t0 + t1 * e + t2 * ee, x0 + x1 * e + x2 * ee, y0 + y1 * e + y2 * ee,
                         z0 + z1 * e + z2 * ee, h0 + h1 * e))  # fmt: skip
        return (np.array(rows) if COMPILED else rows), e

    def _wind_samples(self, count: int) -> NDArray[np.float64] | list[tuple[float, float, float]]:
        """The wind at the start of ``count`` physics steps, then at the middle and end
        of each: a constant wind's one value, else an (2 count + 1, 3) array, cut from
        samples taken a block of steps at a time (:meth:`_wind_block_at`)."""
        if self._constant_wind is not None:
            return [self._constant_wind] * (2 * count + 1)
        first, block = self._wind_block_at(count)
        k = self._steps - first
        return np.concatenate((block[k, 0:1], block[k : k + count, 1:].reshape(-1, 3)))

    def _wind_block_at(self, count: int) -> tuple[int, NDArray[np.float64]]:
        """The wind samples of ``WIND_BLOCK_STEPS`` (or ``count``) steps from this one: for
        each step k its start, middle and end, (steps, 3, 3), at the times (to the bit)
        t_s at step k's start plus 0, h/2 and h. One call of the wind model serves a
        block: 21 calls, or numpy on 21 samples, every control period cost more than
        the RK4 steps themselves."""
        block = self._wind_block
        if (
            block is not None
            and block[0] <= self._steps
            and self._steps + count <= block[0] + len(block[1])
        ):
            return block
        h, steps = self.dt_s, max(count, WIND_BLOCK_STEPS)
        starts = self._t0_s + (self._steps + np.arange(steps)) * h
        times = np.stack((starts, starts + 0.5 * h, starts + h), axis=1)
        samples = accel_ned_many(self.wind, times.reshape(-1)).reshape(steps, 3, 3)
        self._wind_block = (self._steps, samples)
        return self._wind_block

    def _integrate(
        self,
        wrenches: Samples,
        winds: NDArray[np.float64] | list[tuple[float, float, float]],
    ) -> None:
        """RK4 steps over the samples of :meth:`_wrench_samples` and :meth:`_wind_samples`;
        the ground holds a vehicle that does not lift off it and stops one reaching it.
        The steps in the air run in one call of :func:`rk4_steps` (compiled: the samples
        go to it as arrays), which returns at the end or after a step that ends on the
        ground."""
        ground, count = self.ground_down_m, (len(wrenches) - 1) // 2
        bottom = math.inf if ground is None else ground
        wind_rows: Any
        if COMPILED:
            wind_rows = np.asarray(winds, dtype=np.float64)
        else:
            wind_rows = winds.tolist() if isinstance(winds, np.ndarray) else winds
        y, k = self._y, 0
        while k < count:
            on_ground = y[2] >= bottom
            if on_ground:
                if not self._lifts(y, wrenches[2 * k], winds[2 * k]):
                    y = self._rest_at(y)
                    k += 1
                    continue
                self._resting = False
            last = k + 1 if on_ground else count
            stepped, k = rk4_steps(
                tuple(y), wrenches, wind_rows, k, last, bottom, self.dt_s, self._constants
            )
            y = list(stepped)
            if y[2] >= bottom:
                assert ground is not None  # bottom is inf without one
                y = self._touch_down(y, ground, wrenches[2 * k], winds[2 * k], not on_ground)
        self._y = y

    def _touch_down(
        self,
        y: list[float],
        ground: float,
        wr: Wrench,
        wd: tuple[float, float, float],
        from_air: bool,
    ) -> list[float]:
        """A step that ended on (or below) the ground: on it, the descent stopped (its
        speed recorded when it came from the air), resting unless the rotors lift it."""
        if y[5] > 0.0:
            if from_air:
                self.last_touchdown_speed_m_s = y[5]
            y[5] = 0.0
        y[2] = ground
        return y if self._lifts(y, wr, wd) else self._rest_at(y)

    def specific_force_frd(self) -> Vec:
        """What an accelerometer measures now (m/s^2, body FRD): acceleration minus
        gravity, i.e. the non-gravitational forces (thrust, drag, wind, ground) over m."""
        return np.array(self.specific_force_frd_floats())

    def specific_force_frd_floats(self) -> tuple[float, float, float]:
        """``specific_force_frd`` as a float tuple."""
        y = self._y
        q = (y[6], y[7], y[8], y[9])
        if self._resting:
            ned = (0.0, 0.0, -G_M_S2)  # the ground holds the weight
        else:
            thrust = self._wrench_now()[0]
            ax, ay, az = self._wind_at(self.t_s)
            kdm = self.airframe.drag_n_s_m / self.airframe.mass_kg
            r13, r23, r33 = qbody_z(q)
            a_t = -thrust / self.airframe.mass_kg
            ned = (
                a_t * r13 - kdm * y[3] + ax,
                a_t * r23 - kdm * y[4] + ay,
                a_t * r33 - kdm * y[5] + az,
            )
        return qrotate_inverse(q, ned)

    # -- helpers -----------------------------------------------------------------------

    def _wrench_now(self) -> tuple[float, ...]:
        return _steady_wrench(self._rotor_coeffs, self._w)

    def _wind_at(self, t_s: float) -> tuple[float, float, float]:
        if self._constant_wind is not None:
            return self._constant_wind
        return self.wind.accel_ned(t_s)

    def _lifts(self, y: list[float], wr: tuple[float, ...], wd: tuple[float, float, float]) -> bool:
        # net downward force at rest on the ground (drag is zero at rest)
        _, _, r33 = qbody_z((y[6], y[7], y[8], y[9]))
        m = self.airframe.mass_kg
        return -wr[0] * r33 + m * (G_M_S2 + wd[2]) < 0.0

    def _rest_at(self, y: list[float]) -> list[float]:
        """Rest on the ground from ``y``; the state then."""
        self._y = y
        self._rest()
        return self._y

    def _rest(self) -> None:
        self._snapshot = None
        y = list(self._y)
        y[3] = y[4] = y[5] = 0.0
        y[10] = y[11] = y[12] = 0.0
        if self.ground_down_m is not None:
            y[2] = self.ground_down_m
        self._y = y
        self._resting = True
