"""PX4's multicopter control cascade, ported to Python: the SITL vehicle's autopilot.

A faithful re-implementation (not a copy) of the structure, formulas and normalisation of
PX4 (v1.15+ layout), with PX4's default gains:

- ``PositionController``: ``mc_pos_control`` PositionControl (position P -> velocity
  PID in acceleration units -> acceleration -> thrust vector) and ``ControlMath``'s
  ``bodyzToAttitude`` (``thrust_to_attitude``).
- ``AttitudeController``: ``mc_att_control`` AttitudeControl (quaternion error on a
  reduced, tilt-priority attitude, yaw weight ``MC_YAW_WEIGHT``, yaw-rate feed-forward).
- ``RateController``: ``mc_rate_control`` / ``lib/rate_control`` (PID with K, FF,
  integrator limit and saturation anti-windup) plus the module's yaw torque low-pass.
- ``ControlAllocator``: ``control_allocator`` with ``ActuatorEffectivenessRotors``,
  ``ControlAllocationPseudoInverse`` normalisation and
  ``ControlAllocationSequentialDesaturation`` (``MC_AIRMODE``).
- ``InnerLoop``: gyro filtering as ``sensors/vehicle_angular_velocity`` (2nd-order
  Butterworth ``IMU_GYRO_CUTOFF`` on the rate, ``IMU_DGYRO_CUTOFF`` on its derivative), then
  attitude -> rate -> allocator -> rotor speeds for ``Plant.step``.

Frames: world NED, body FRD, quaternions ``q_wxyz`` Hamilton body -> world (as PX4).
Everything is pure: no clocks, no I/O; every time step ``dt_s`` is passed in.

Units: parameters keep PX4's units (angles and angular rates in degrees, as in the
parameter files); every function argument and return value is SI (rad, rad/s, m, m/s).
"Normalised torque" and "normalised thrust" are PX4's ``vehicle_torque_setpoint`` and
``vehicle_thrust_setpoint`` units: a motor command ``u`` in [0, 1] gives rotor thrust
``u * max_rotor_thrust`` (linear, ``THR_MDL_FAC = 0``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Any, NamedTuple, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sitl_plant.airframe import Airframe
from sitl_plant.quat import Quat, qconj, qmul, qnormalize

Vec = NDArray[np.float64]
V3 = tuple[float, float, float]

G_M_S2 = 9.80665  # PX4 CONSTANTS_ONE_G, used by PositionControl

_FLT_EPSILON = 1.1920929e-07  # float32 epsilon: PX4's thresholds are written with it

# ---------------------------------------------------------------------------------------
# Parameters
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Px4Params:
    """PX4 parameters used by the cascade; field = PX4 name in lower case, PX4 units.

    Defaults are PX4's (v1.15+; checked against a v1.18 development SITL parameter dump),
    e.g. ``mc_roll_p`` is ``MC_ROLL_P``. Build from a PX4-style dict with
    ``Px4Params.from_dict`` (keys in either case; parameters the cascade does not use,
    such as ``CA_ROTOR*`` or ``SIH_*``, are ignored).
    """

    # mc_att_control
    mc_roll_p: float = 4.0  # MC_ROLL_P (1/s)
    mc_pitch_p: float = 4.0  # MC_PITCH_P (1/s)
    mc_yaw_p: float = 2.8  # MC_YAW_P (1/s)
    mc_yaw_weight: float = 0.4  # MC_YAW_WEIGHT (-), yaw vs tilt priority
    mc_rollrate_max: float = 220.0  # MC_ROLLRATE_MAX (deg/s)
    mc_pitchrate_max: float = 220.0  # MC_PITCHRATE_MAX (deg/s)
    mc_yawrate_max: float = 200.0  # MC_YAWRATE_MAX (deg/s)
    # mc_rate_control (torques in normalised units per rad/s)
    mc_rollrate_p: float = 0.15  # MC_ROLLRATE_P
    mc_rollrate_i: float = 0.2  # MC_ROLLRATE_I
    mc_rollrate_d: float = 0.003  # MC_ROLLRATE_D
    mc_rollrate_ff: float = 0.0  # MC_ROLLRATE_FF
    mc_rollrate_k: float = 1.0  # MC_ROLLRATE_K
    mc_pitchrate_p: float = 0.15  # MC_PITCHRATE_P
    mc_pitchrate_i: float = 0.2  # MC_PITCHRATE_I
    mc_pitchrate_d: float = 0.003  # MC_PITCHRATE_D
    mc_pitchrate_ff: float = 0.0  # MC_PITCHRATE_FF
    mc_pitchrate_k: float = 1.0  # MC_PITCHRATE_K
    mc_yawrate_p: float = 0.2  # MC_YAWRATE_P
    mc_yawrate_i: float = 0.1  # MC_YAWRATE_I
    mc_yawrate_d: float = 0.0  # MC_YAWRATE_D
    mc_yawrate_ff: float = 0.0  # MC_YAWRATE_FF
    mc_yawrate_k: float = 1.0  # MC_YAWRATE_K
    mc_rr_int_lim: float = 0.3  # MC_RR_INT_LIM (normalised torque)
    mc_pr_int_lim: float = 0.3  # MC_PR_INT_LIM
    mc_yr_int_lim: float = 0.3  # MC_YR_INT_LIM
    mc_yaw_tq_cutoff: float = 2.0  # MC_YAW_TQ_CUTOFF (Hz), 0 = off
    # sensors/vehicle_angular_velocity
    imu_gyro_cutoff: float = 40.0  # IMU_GYRO_CUTOFF (Hz), rate fed to the controller, 0 = off
    imu_dgyro_cutoff: float = 20.0  # IMU_DGYRO_CUTOFF (Hz), D-term (30 Hz before v1.15)
    # control_allocator
    mc_airmode: int = 0  # MC_AIRMODE: 0 off, 1 roll/pitch, 2 roll/pitch/yaw
    # mc_pos_control
    mpc_xy_p: float = 0.95  # MPC_XY_P (1/s)
    mpc_z_p: float = 1.0  # MPC_Z_P (1/s)
    mpc_xy_vel_p_acc: float = 1.8  # MPC_XY_VEL_P_ACC (1/s)
    mpc_xy_vel_i_acc: float = 0.4  # MPC_XY_VEL_I_ACC (1/s^2)
    mpc_xy_vel_d_acc: float = 0.2  # MPC_XY_VEL_D_ACC (-)
    mpc_z_vel_p_acc: float = 4.0  # MPC_Z_VEL_P_ACC (1/s)
    mpc_z_vel_i_acc: float = 2.0  # MPC_Z_VEL_I_ACC (1/s^2)
    mpc_z_vel_d_acc: float = 0.0  # MPC_Z_VEL_D_ACC (-)
    mpc_xy_vel_max: float = 12.0  # MPC_XY_VEL_MAX (m/s)
    mpc_z_vel_max_up: float = 3.0  # MPC_Z_VEL_MAX_UP (m/s)
    mpc_z_vel_max_dn: float = 1.5  # MPC_Z_VEL_MAX_DN (m/s)
    mpc_thr_hover: float = 0.5  # MPC_THR_HOVER (normalised)
    mpc_thr_min: float = 0.12  # MPC_THR_MIN (normalised)
    mpc_thr_max: float = 1.0  # MPC_THR_MAX (normalised)
    mpc_thr_xy_marg: float = 0.3  # MPC_THR_XY_MARG (normalised)
    mpc_tiltmax_air: float = 45.0  # MPC_TILTMAX_AIR (deg)
    mpc_veld_lp: float = 5.0  # MPC_VELD_LP (Hz), velocity-derivative low-pass

    @classmethod
    def defaults(cls) -> Px4Params:
        """PX4's default values."""
        return cls()

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> Px4Params:
        """Defaults overridden by ``values`` (PX4 names, any case, PX4 units).

        Keys that are not parameters of this cascade are ignored, so a full PX4 parameter
        dump can be passed. A value that is not a finite number raises ValueError naming
        the parameter.
        """
        known = {f.name: f for f in fields(cls)}
        updates: dict[str, Any] = {}
        for key, raw in values.items():
            name = key.lower()
            if name not in known:
                continue
            try:
                value = float(raw)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"PX4 parameter {key}: {raw!r} is not a number") from exc
            if not math.isfinite(value):
                raise ValueError(f"PX4 parameter {key}: {raw!r} is not finite")
            if name == "mc_airmode":
                if value not in (0.0, 1.0, 2.0):
                    raise ValueError(f"PX4 parameter {key}: {raw!r}, expected 0, 1 or 2")
                updates[name] = int(value)
            else:
                updates[name] = value
        return replace(cls(), **updates)


# ---------------------------------------------------------------------------------------
# Plain-float helpers
# ---------------------------------------------------------------------------------------
# The cascade runs at 250-1000 Hz on 3- and 4-vectors. numpy costs about a microsecond
# per call on arrays that small, more than the arithmetic itself, so the hot path works
# on float tuples; the public methods convert at their boundary and return arrays.


def _floats(value: ArrayLike, size: int) -> tuple[float, ...]:
    """``value`` as a tuple of ``size`` floats (ValueError for another shape)."""
    out = np.asarray(value, dtype=float).reshape(size).tolist()
    return tuple(out)


def _vec3(value: ArrayLike) -> V3:
    x, y, z = _floats(value, 3)
    return x, y, z


def _quat4(value: ArrayLike) -> Quat:
    w, x, y, z = _floats(value, 4)
    return w, x, y, z


def _clamp(value: float, lo: float, hi: float) -> float:
    """``np.clip`` of one float, ``lo <= hi`` (NaN passes through). Comparisons rather
    than ``min(max())``: the control loop clamps dozens of values per tick."""
    return lo if value < lo else hi if value > hi else value


def _finite_or_zero(value: float) -> float:
    return value if math.isfinite(value) else 0.0


def _div(a: float, b: float) -> float:
    """``a / b`` with numpy's semantics for ``b == 0`` (inf or NaN, no exception)."""
    if b != 0.0:
        return a / b
    with np.errstate(divide="ignore", invalid="ignore"):
        return float(np.float64(a) / b)


def _norm3(v: V3) -> float:
    x, y, z = v
    return math.sqrt(x * x + y * y + z * z)


def _cross(a: V3, b: V3) -> V3:
    ax, ay, az = a
    bx, by, bz = b
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


def _dot3(a: V3, b: V3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _dot(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    total = 0.0
    for x, y in zip(a, b, strict=True):
        total += x * y
    return total


# ---------------------------------------------------------------------------------------
# Filters (PX4 mathlib)
# ---------------------------------------------------------------------------------------


class _LowPass2p:
    """2nd-order Butterworth low-pass (bilinear transform, direct form II), PX4's
    ``LowPassFilter2p``, on 3-vectors (float tuples). Passes through when the cutoff is
    0 or not below Nyquist. Coefficients follow the sample period ``dt_s`` of each call."""

    def __init__(self, cutoff_hz: float) -> None:
        self._cutoff_hz = float(cutoff_hz)
        self._dt_s = math.nan
        self._enabled = False
        self._b = (1.0, 0.0, 0.0)
        self._a = (0.0, 0.0)
        self._d1: V3 | None = None
        self._d2: V3 | None = None

    def _set_sample_period(self, dt_s: float) -> None:
        self._dt_s = dt_s
        fs = 1.0 / dt_s
        self._enabled = 0.0 < self._cutoff_hz < 0.5 * fs
        if not self._enabled:
            return
        ohm = math.tan(math.pi * self._cutoff_hz / fs)
        k = 2.0 * math.cos(math.pi / 4.0) * ohm
        c = 1.0 + k + ohm * ohm
        b0 = ohm * ohm / c
        self._b = (b0, 2.0 * b0, b0)
        self._a = (2.0 * (ohm * ohm - 1.0) / c, (1.0 - k + ohm * ohm) / c)

    def reset(self, sample: V3 | None = None) -> None:
        """Forget the history; with ``sample``, start in steady state at that value."""
        if sample is None or not self._enabled:
            self._d1 = self._d2 = None
            return
        gain = sum(self._b)
        d = (sample[0] / gain, sample[1] / gain, sample[2] / gain)
        self._d1 = self._d2 = d

    def apply(self, sample: V3, dt_s: float) -> V3:
        if dt_s != self._dt_s:
            self._set_sample_period(dt_s)
        if not self._enabled:
            return sample
        if self._d1 is None or self._d2 is None:
            self.reset(sample)
        assert self._d1 is not None and self._d2 is not None
        a1, a2 = self._a
        b0, b1, b2 = self._b
        (x0, x1, x2), (p0, p1, p2), (q0, q1, q2) = sample, self._d1, self._d2
        d0 = (x0 - p0 * a1 - q0 * a2, x1 - p1 * a1 - q1 * a2, x2 - p2 * a1 - q2 * a2)
        self._d2 = self._d1
        self._d1 = d0
        return (
            d0[0] * b0 + p0 * b1 + q0 * b2,
            d0[1] * b0 + p1 * b1 + q1 * b2,
            d0[2] * b0 + p2 * b1 + q2 * b2,
        )


class _AlphaFilter:
    """First-order low-pass ``y += dt / (dt + tau) (x - y)``, ``tau = 1 / (2 pi fc)``:
    PX4's ``AlphaFilter`` with a cutoff frequency; starts at 0 like PX4's."""

    def __init__(self, cutoff_hz: float) -> None:
        self._tau_s = 1.0 / (2.0 * math.pi * cutoff_hz) if cutoff_hz > _FLT_EPSILON else 0.0
        self._state = 0.0

    def reset(self, value: float = 0.0) -> None:
        self._state = float(value)

    def update(self, sample: float, dt_s: float) -> float:
        alpha = dt_s / (dt_s + self._tau_s) if dt_s + self._tau_s > 0.0 else 1.0
        self._state += alpha * (float(sample) - self._state)
        return self._state


class _BlockDerivative:
    """PX4's ``BlockDerivative`` on 3-vectors: backward difference through a first-order
    low-pass (``BlockLowPass``: ``a = b / (1 + b)``, ``b = 2 pi fc dt``); 0 on the first
    call."""

    def __init__(self, cutoff_hz: float) -> None:
        self._cutoff_hz = float(cutoff_hz)
        self._u: V3 | None = None
        self._state: V3 = (0.0, 0.0, 0.0)

    def reset(self) -> None:
        self._u = None
        self._state = (0.0, 0.0, 0.0)

    def update(self, value: V3, dt_s: float) -> V3:
        u = self._u
        if u is None:
            raw = (0.0, 0.0, 0.0)
        else:
            raw = ((value[0] - u[0]) / dt_s, (value[1] - u[1]) / dt_s, (value[2] - u[2]) / dt_s)
        self._u = value
        if self._cutoff_hz > 0.0:
            b = 2.0 * math.pi * self._cutoff_hz * dt_s
            a = b / (1.0 + b)
            s = self._state
            self._state = (
                a * raw[0] + (1.0 - a) * s[0],
                a * raw[1] + (1.0 - a) * s[1],
                a * raw[2] + (1.0 - a) * s[2],
            )
        else:
            self._state = raw
        return self._state


# ---------------------------------------------------------------------------------------
# Quaternion helpers PX4's matrix library has and sitl_plant.quat does not
# ---------------------------------------------------------------------------------------


def _canonical(q: Quat) -> Quat:
    """PX4 ``Quaternion::canonical``: sign such that the first non-zero component is > 0."""
    for c in q:
        if abs(c) > _FLT_EPSILON:
            return q if c > 0.0 else (-q[0], -q[1], -q[2], -q[3])
    return q


def _dcm_z(q: Quat) -> V3:
    """Third column of R(q): body z axis in world coordinates."""
    w, x, y, z = q
    return 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)


def _quat_between(src: V3, dst: V3) -> Quat:
    """Shortest rotation taking ``src`` to ``dst`` (PX4 ``Quaternion(src, dst)``)."""
    cr = _cross(src, dst)
    dt = _dot3(src, dst)
    if _norm3(cr) < 1e-5 and dt < 0.0:
        # antiparallel: rotate by pi about an axis perpendicular to src
        s0, s1, s2 = src
        a0, a1, a2 = abs(s0), abs(s1), abs(s2)
        if a0 < a1:
            axis = (0.0, s2, -s1) if a0 < a2 else (s1, -s0, 0.0)
        elif a1 < a2:
            axis = (-s2, 0.0, s0)
        else:
            axis = (s1, -s0, 0.0)
        n = _norm3(axis)
        q = (0.0, _div(axis[0], n), _div(axis[1], n), _div(axis[2], n))
    else:
        q = (dt + math.sqrt(_dot3(src, src) * _dot3(dst, dst)), *cr)
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return _div(w, n), _div(x, n), _div(y, n), _div(z, n)


def _quat_from_dcm(r: tuple[V3, V3, V3]) -> Quat:
    """Unit quaternion (w >= 0 branch choice as PX4 ``Quaternion(Dcm)``) of rotation ``r``
    (rows)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r
    tr = r00 + r11 + r22
    q: Quat
    if tr > 0.0:
        t = math.sqrt(1.0 + tr)
        s = 0.5 / t
        q = (0.5 * t, (r21 - r12) * s, (r02 - r20) * s, (r10 - r01) * s)
    elif r00 > r11 and r00 > r22:
        t = math.sqrt(1.0 + r00 - r11 - r22)
        s = 0.5 / t
        q = ((r21 - r12) * s, 0.5 * t, (r10 + r01) * s, (r02 + r20) * s)
    elif r11 > r22:
        t = math.sqrt(1.0 - r00 + r11 - r22)
        s = 0.5 / t
        q = ((r02 - r20) * s, (r10 + r01) * s, 0.5 * t, (r21 + r12) * s)
    else:
        t = math.sqrt(1.0 - r00 - r11 + r22)
        s = 0.5 / t
        q = ((r10 - r01) * s, (r02 + r20) * s, (r21 + r12) * s, 0.5 * t)
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return _div(w, n), _div(x, n), _div(y, n), _div(z, n)


# ---------------------------------------------------------------------------------------
# Attitude control (mc_att_control AttitudeControl)
# ---------------------------------------------------------------------------------------


class AttitudeController:
    """Quaternion attitude P controller with tilt priority (Brescianini et al. 2013, as
    PX4's AttitudeControl).

    The desired attitude is split into the tilt that aligns the thrust axis and a yaw
    rotation about it; the yaw part is scaled by ``MC_YAW_WEIGHT`` (and the yaw gain by
    its inverse, so the small-error yaw gain stays ``MC_YAW_P``), which lets roll/pitch
    errors be corrected first.
    """

    def __init__(self, params: Px4Params) -> None:
        self._yaw_w = min(max(params.mc_yaw_weight, 0.0), 1.0)
        yaw_gain = params.mc_yaw_p / self._yaw_w if self._yaw_w > 1e-4 else params.mc_yaw_p
        self._gain: V3 = (float(params.mc_roll_p), float(params.mc_pitch_p), float(yaw_gain))
        self._rate_limit: V3 = (
            math.radians(params.mc_rollrate_max),
            math.radians(params.mc_pitchrate_max),
            math.radians(params.mc_yawrate_max),
        )

    def update(
        self, q_sp_wxyz: ArrayLike, q_wxyz: ArrayLike, yaw_rate_ff_rad_s: float = 0.0
    ) -> Vec:
        """Body-rate setpoint (3,) in rad/s, FRD.

        ``q_sp_wxyz``, ``q_wxyz``: desired and current attitude, FRD -> NED (normalised
        here). ``yaw_rate_ff_rad_s``: feed-forward rotation rate about the world down axis
        (NaN = none), mapped into the body frame. The result is clamped to
        ``MC_*RATE_MAX``.
        """
        return np.array(self.rates_sp(_quat4(q_sp_wxyz), _quat4(q_wxyz), yaw_rate_ff_rad_s))

    def rates_sp(self, q_sp_wxyz: Quat, q_wxyz: Quat, yaw_rate_ff_rad_s: float = 0.0) -> V3:
        """``update`` on float tuples: the body-rate setpoint as a float tuple."""
        q = qnormalize(q_wxyz)
        qd = qnormalize(q_sp_wxyz)

        # reduced desired attitude: the shortest rotation of the thrust axis, yaw ignored
        qd_red = _quat_between(_dcm_z(q), _dcm_z(qd))
        if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
            # thrust axes opposite: full attitude control gives no yaw input anyway
            qd_red = qd
        else:
            qd_red = qmul(qd_red, q)

        # qd = qd_red * q_dyaw: scale the remaining yaw rotation by the yaw weight
        q_mix = _canonical(qmul(qconj(qd_red), qd))
        w_mix = _clamp(q_mix[0], -1.0, 1.0)
        z_mix = _clamp(q_mix[3], -1.0, 1.0)
        q_dyaw = (
            math.cos(self._yaw_w * math.acos(w_mix)),
            0.0,
            0.0,
            math.sin(self._yaw_w * math.asin(z_mix)),
        )
        qd = qmul(qd_red, q_dyaw)

        # error quaternion, sin(alpha/2)-scaled axis as the error vector
        _, ex, ey, ez = _canonical(qmul(qconj(q), qd))
        gx, gy, gz = self._gain
        rx, ry, rz = 2.0 * ex * gx, 2.0 * ey * gy, 2.0 * ez * gz

        if math.isfinite(yaw_rate_ff_rad_s):
            # world z axis expressed in the body frame: third row of R(q)
            w, x, y, z = q
            ff = yaw_rate_ff_rad_s
            rx += 2.0 * (x * z - w * y) * ff
            ry += 2.0 * (y * z + w * x) * ff
            rz += (1.0 - 2.0 * (x * x + y * y)) * ff

        lx, ly, lz = self._rate_limit
        return _clamp(rx, -lx, lx), _clamp(ry, -ly, ly), _clamp(rz, -lz, lz)


# ---------------------------------------------------------------------------------------
# Rate control (lib/rate_control RateControl + mc_rate_control's yaw torque filter)
# ---------------------------------------------------------------------------------------

_I_FACTOR_RATE = math.radians(400.0)  # PX4: the I gain vanishes at a 400 deg/s error


class RateController:
    """Body-rate PID -> normalised torque (3,), PX4's RateControl.

    ``torque = P e + I_state - D d(rate)/dt + FF rate_sp`` per axis, with ``P, I, D``
    multiplied by ``MC_*RATE_K`` (the ideal-form gain) and FF not. The integrator is
    clamped to ``MC_*_INT_LIM``, attenuated for large errors (PX4's ``i_factor``), frozen
    when landed and stopped from growing in the direction the allocator reports
    saturated (``set_saturation``). The yaw torque goes through ``MC_YAW_TQ_CUTOFF``.
    """

    def __init__(self, params: Px4Params) -> None:
        k = (params.mc_rollrate_k, params.mc_pitchrate_k, params.mc_yawrate_k)

        def scaled(roll: float, pitch: float, yaw: float) -> V3:
            return float(k[0] * roll), float(k[1] * pitch), float(k[2] * yaw)

        self._p = scaled(params.mc_rollrate_p, params.mc_pitchrate_p, params.mc_yawrate_p)
        self._i = scaled(params.mc_rollrate_i, params.mc_pitchrate_i, params.mc_yawrate_i)
        self._d = scaled(params.mc_rollrate_d, params.mc_pitchrate_d, params.mc_yawrate_d)
        self._ff = _vec3((params.mc_rollrate_ff, params.mc_pitchrate_ff, params.mc_yawrate_ff))
        self._int_lim = _vec3((params.mc_rr_int_lim, params.mc_pr_int_lim, params.mc_yr_int_lim))
        self._yaw_tq_cutoff_hz = params.mc_yaw_tq_cutoff
        self._dgyro_cutoff_hz = params.imu_dgyro_cutoff
        self.reset()

    def reset(self) -> None:
        """Zero the integrator and the filters (PX4 does this on disarm)."""
        self._int: V3 = (0.0, 0.0, 0.0)
        self._sat_pos = (False, False, False)
        self._sat_neg = (False, False, False)
        self._yaw_lpf = _AlphaFilter(self._yaw_tq_cutoff_hz)
        self._accel_lpf = _LowPass2p(self._dgyro_cutoff_hz)
        self._rates_prev: V3 | None = None

    @property
    def integral(self) -> Vec:
        """Integrator state (3,), normalised torque."""
        return np.array(self._int)

    def set_integral(self, values: ArrayLike) -> None:
        """Overwrite the integrator (3,), e.g. to carry it over to new gains."""
        self._int = _vec3(values)

    def set_saturation(self, positive: ArrayLike, negative: ArrayLike) -> None:
        """Allocator feedback per axis (3,) bool: torque could not be increased
        (``positive``) or decreased (``negative``)."""
        px, py, pz = np.asarray(positive, dtype=bool).reshape(3).tolist()
        nx, ny, nz = np.asarray(negative, dtype=bool).reshape(3).tolist()
        self._sat_pos, self._sat_neg = (px, py, pz), (nx, ny, nz)

    def set_saturation_flags(
        self, positive: tuple[bool, bool, bool], negative: tuple[bool, bool, bool]
    ) -> None:
        """``set_saturation`` with bool tuples."""
        self._sat_pos, self._sat_neg = positive, negative

    def update(
        self,
        rates_sp_frd_rad_s: ArrayLike,
        rates_frd_rad_s: ArrayLike,
        angular_accel_frd_rad_s2: ArrayLike | None,
        dt_s: float,
        landed: bool,
    ) -> Vec:
        """Normalised torque (3,), FRD.

        ``angular_accel_frd_rad_s2``: the D-term input (PX4: derivative of the gyro,
        ``IMU_DGYRO_CUTOFF`` Butterworth); None differentiates ``rates_frd_rad_s`` here
        with that filter. ``dt_s`` is clamped to [0.125 ms, 20 ms] as PX4 does.
        """
        accel = None if angular_accel_frd_rad_s2 is None else _vec3(angular_accel_frd_rad_s2)
        return np.array(
            self.torque(_vec3(rates_sp_frd_rad_s), _vec3(rates_frd_rad_s), accel, dt_s, landed)
        )

    def torque(self, rates_sp: V3, rates: V3, accel: V3 | None, dt_s: float, landed: bool) -> V3:
        """``update`` on float tuples: the normalised torque as a float tuple."""
        dt = _clamp(float(dt_s), 0.000125, 0.02)
        rx, ry, rz = rates
        # NaN setpoint axes: hold the current rate (PX4's vehicle_rates_setpoint handling)
        sx, sy, sz = rates_sp
        isfinite = math.isfinite
        sx, sy, sz = (
            sx if isfinite(sx) else rx,
            sy if isfinite(sy) else ry,
            sz if isfinite(sz) else rz,
        )

        if accel is None:
            prev = self._rates_prev
            raw: V3 = (0.0, 0.0, 0.0)
            if prev is not None:
                raw = ((rx - prev[0]) / dt, (ry - prev[1]) / dt, (rz - prev[2]) / dt)
            self._rates_prev = rates
            accel = self._accel_lpf.apply(raw, dt)

        error = (sx - rx, sy - ry, sz - rz)
        p, d, ff, integral = self._p, self._d, self._ff, self._int
        tx = p[0] * error[0] + integral[0] - d[0] * accel[0] + ff[0] * sx
        ty = p[1] * error[1] + integral[1] - d[1] * accel[1] + ff[1] * sy
        tz = p[2] * error[2] + integral[2] - d[2] * accel[2] + ff[2] * sz
        if not landed:
            self._update_integral(error, dt)

        # mc_rate_control: yaw torque low-pass, against rotor-acceleration torque spikes
        tz = self._yaw_lpf.update(tz, dt)
        return _finite_or_zero(tx), _finite_or_zero(ty), _finite_or_zero(tz)

    def _update_integral(self, error: V3, dt: float) -> None:
        new = []
        for k in range(3):
            e = error[k]
            if self._sat_pos[k] and e > 0.0:
                e = 0.0
            if self._sat_neg[k] and e < 0.0:
                e = 0.0
            # reduce the I gain for large errors (no bounce-back after flips)
            r = e / _I_FACTOR_RATE
            i_factor = 1.0 - r * r
            if not i_factor > 0.0:
                i_factor = 0.0
            candidate = self._int[k] + i_factor * self._i[k] * e * dt
            lim = self._int_lim[k]
            new.append(_clamp(candidate, -lim, lim) if math.isfinite(candidate) else self._int[k])
        self._int = (new[0], new[1], new[2])


# ---------------------------------------------------------------------------------------
# Control allocation (control_allocator)
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AllocatorSaturation:
    """What the allocator could not deliver, as PX4's ``control_allocator_status``.

    ``unallocated_torque``: commanded minus achieved normalised torque (3,);
    ``positive`` / ``negative``: per axis (3,) bool, torque limited from above / below
    (only set when the torque setpoint was not achieved, as PX4).
    """

    unallocated_torque: Vec
    positive: Vec
    negative: Vec

    @property
    def torque_achieved(self) -> bool:
        return bool(float(np.dot(self.unallocated_torque, self.unallocated_torque)) < 1e-6)


class _Allocation(NamedTuple):
    """``ControlAllocator.allocate_floats``' result, float / bool tuples."""

    motor_commands: tuple[float, ...]
    unallocated_torque: V3
    positive: tuple[bool, bool, bool]
    negative: tuple[bool, bool, bool]

    def saturation(self) -> AllocatorSaturation:
        return AllocatorSaturation(
            np.array(self.unallocated_torque),
            np.array(self.positive, dtype=bool),
            np.array(self.negative, dtype=bool),
        )


def rotor_effectiveness(airframe: Airframe) -> Vec:
    """PX4 effectiveness matrix (6, n) of the rotors: motor command (0..1) ->
    ``[tau_x, tau_y, tau_z, F_x, F_y, F_z]`` (N m, N; body FRD).

    PX4's ``ActuatorEffectivenessRotors`` with ``CA_ROTORn_P* = position_frd_m``, axis
    ``(0, 0, -1)``, ``CT = max_rotor_thrust_n`` and ``KM = spin * d / b``:
    ``thrust = CT axis``, ``moment = CT p x axis - CT KM axis``.
    """
    ct = airframe.max_rotor_thrust_n
    km_abs = airframe.torque_coeff_n_m_s2 / airframe.thrust_coeff_n_s2
    axis = np.array([0.0, 0.0, -1.0])
    columns = []
    for rotor in airframe.rotors:
        p = np.asarray(rotor.position_frd_m, dtype=float)
        km = rotor.spin * km_abs
        moment = ct * np.cross(p, axis) - ct * km * axis
        columns.append(np.concatenate((moment, ct * axis)))
    return np.array(columns, dtype=float).T


_U_MIN, _U_MAX = 0.0, 1.0  # motor command range
_U_MAX_YAW = _U_MAX + 0.15 * (_U_MAX - _U_MIN)  # yaw may use 15 % above full throttle


def _desaturation_gain(direction: tuple[float, ...], u: list[float], lo: float, hi: float) -> float:
    k_min = 0.0
    k_max = 0.0
    for d, ui in zip(direction, u, strict=True):
        # weak actuators would need large gains: PX4 skips them
        if abs(d) < 0.2:
            continue
        if ui < lo:
            k = (lo - ui) / d
            k_min = min(k_min, k)
            k_max = max(k_max, k)
        if ui > hi:
            k = (hi - ui) / d
            k_min = min(k_min, k)
            k_max = max(k_max, k)
    return k_min + k_max


def _desaturate(
    u: list[float], direction: tuple[float, ...], hi: float, increase_only: bool = False
) -> None:
    """Move ``u`` along ``direction`` to reduce saturation of [0, ``hi``] (in place): one
    full step, then a half step, as PX4 (which balances over- and under-shoot)."""
    if min(u) >= _U_MIN and max(u) <= hi:
        return  # nothing saturated (the common case)
    gain = _desaturation_gain(direction, u, _U_MIN, hi)
    if gain == 0.0 or (increase_only and gain < 0.0):
        return
    for i, d in enumerate(direction):
        u[i] += gain * d
    gain = 0.5 * _desaturation_gain(direction, u, _U_MIN, hi)
    if gain != 0.0:
        for i, d in enumerate(direction):
            u[i] += gain * d


class ControlAllocator:
    """Normalised torque + thrust -> motor commands in [0, 1] (n,), PX4's multirotor
    control allocation: pseudo-inverse of the rotor effectiveness, normalised as
    ``ControlAllocationPseudoInverse`` (roll and pitch share one scale, yaw its own,
    thrust by the mean rotor thrust-vector norm), then sequential desaturation.

    With ``MC_AIRMODE = 0`` the desaturation may only lower thrust, then gives up roll,
    then pitch, to stay in range; yaw is mixed last and is the first to be cut (with a
    15 % headroom above full throttle), then thrust is lowered again if needed.
    """

    def __init__(self, airframe: Airframe, airmode: int = 0) -> None:
        if airmode not in (0, 1, 2):
            raise ValueError(f"airmode {airmode!r}: expected 0, 1 or 2 (MC_AIRMODE)")
        self._airmode = airmode
        self._rotor_speed_max_rad_s = airframe.rotor_speed_max_rad_s
        self.effectiveness = rotor_effectiveness(airframe)
        self.effectiveness.setflags(write=False)
        self._n = self.effectiveness.shape[1]
        mix = np.asarray(np.linalg.pinv(self.effectiveness), dtype=np.float64)  # (n, 6)
        self.scale = self._allocation_scale(mix)
        self.scale.setflags(write=False)
        mix = mix / np.where(self.scale > _FLT_EPSILON, self.scale, 1.0)
        # tiny entries set to 0, as PX4, so desaturation does not divide by them
        mix[np.abs(mix) < 1e-3] = 0.0
        self.mix = mix
        self.mix.setflags(write=False)
        # float copies for the per-tick work: mixer rows and columns, torque rows of the
        # effectiveness with their scale
        self._mix_rows: tuple[tuple[float, ...], ...] = tuple(map(tuple, mix.tolist()))
        self._mix_cols: tuple[tuple[float, ...], ...] = tuple(map(tuple, mix.T.tolist()))
        self._torque_rows = tuple(map(tuple, self.effectiveness[:3].tolist()))
        self._torque_scale = tuple(self.scale[:3].tolist())
        # (column, coefficient) per rotor for the first mixing pass, zeros left out; yaw
        # (column 2) is mixed separately unless MC_AIRMODE = 2
        first_pass = (0, 1, 2, 3, 4, 5) if airmode == 2 else (0, 1, 3, 4, 5)
        self._first_pass_rows = tuple(
            tuple((j, row[j]) for j in first_pass if row[j] != 0.0) for row in self._mix_rows
        )

    @property
    def torque_per_unit_n_m(self) -> V3:
        """Body torque (N m, FRD, per axis) a normalised torque of 1 asks of the rotors
        (through the normalised mixer and the linear command-to-thrust map): what
        SET_ACTUATOR_CONTROL_TARGET's torque means on this airframe."""
        roll, pitch, yaw = (float(self.effectiveness[i] @ self.mix[:, i]) for i in range(3))
        return roll, pitch, yaw

    @staticmethod
    def _allocation_scale(mix: Vec) -> Vec:
        scale = np.ones(6)
        # roll and pitch: one scale, so that a unit command is the same on both axes
        roll_pitch = []
        for axis in (0, 1):
            nonzero = int(np.count_nonzero(np.abs(mix[:, axis]) > 1e-3))
            if nonzero > 0:
                roll_pitch.append(math.sqrt(float(np.sum(mix[:, axis] ** 2)) / (nonzero / 2.0)))
            else:
                roll_pitch.append(1.0)
        scale[0] = scale[1] = max(roll_pitch)
        scale[2] = float(np.max(mix[:, 2]))
        norms = np.linalg.norm(mix[:, 3:6], axis=1)
        nonzero = int(np.count_nonzero(norms > _FLT_EPSILON))
        if nonzero > 0:
            scale[3:6] = float(np.sum(norms)) / nonzero
        return scale

    def allocate(
        self, torque_norm_frd: ArrayLike, thrust_norm_frd: ArrayLike
    ) -> tuple[Vec, AllocatorSaturation]:
        """Motor commands (n,) in [0, 1] and the saturation report.

        ``torque_norm_frd`` (3,): normalised roll/pitch/yaw torque; ``thrust_norm_frd``
        (3,): normalised body thrust, ``(0, 0, -T)`` for collective thrust ``T``.
        """
        result = self.allocate_floats(_vec3(torque_norm_frd), _vec3(thrust_norm_frd))
        return np.array(result.motor_commands), result.saturation()

    def allocate_floats(self, torque_norm_frd: V3, thrust_norm_frd: V3) -> _Allocation:
        """``allocate`` on float tuples."""
        isfinite = math.isfinite
        c = [v if isfinite(v) else 0.0 for v in (*torque_norm_frd, *thrust_norm_frd)]
        cols = self._mix_cols
        u = []
        for row in self._first_pass_rows:
            total = 0.0
            for j, m in row:
                total += m * c[j]
            u.append(total)
        # the desaturation steps change nothing while every command is in range
        in_range = min(u) >= _U_MIN and max(u) <= _U_MAX
        if self._airmode == 0:
            if not in_range:
                _desaturate(u, cols[5], _U_MAX, increase_only=True)  # only reduce thrust
                _desaturate(u, cols[0], _U_MAX)
                _desaturate(u, cols[1], _U_MAX)
            self._mix_yaw(u, c[2])
        elif self._airmode == 1:
            if not in_range:
                _desaturate(u, cols[5], _U_MAX)
            self._mix_yaw(u, c[2])
        elif not in_range:
            _desaturate(u, cols[5], _U_MAX)
            _desaturate(u, cols[2], _U_MAX)  # roll/pitch before yaw
        commands = tuple([_clamp(v, _U_MIN, _U_MAX) for v in u])

        (row_x, row_y, row_z), (scale_x, scale_y, scale_z) = self._torque_rows, self._torque_scale
        ux = c[0] - _dot(row_x, commands) * scale_x
        uy = c[1] - _dot(row_y, commands) * scale_y
        uz = c[2] - _dot(row_z, commands) * scale_z
        if ux * ux + uy * uy + uz * uz < 1e-6:
            positive = negative = (False, False, False)
        else:
            positive = (ux > _FLT_EPSILON, uy > _FLT_EPSILON, uz > _FLT_EPSILON)
            negative = (ux < -_FLT_EPSILON, uy < -_FLT_EPSILON, uz < -_FLT_EPSILON)
        return _Allocation(commands, (ux, uy, uz), positive, negative)

    def rotor_speeds(self, motor_commands: ArrayLike) -> Vec:
        """Rotor speed commands (n,) in rad/s for the motor commands (see
        ``rotor_speeds_from_commands``)."""
        return rotor_speeds_from_commands(motor_commands, self._rotor_speed_max_rad_s)

    def rotor_speeds_floats(self, motor_commands: tuple[float, ...]) -> list[float]:
        """``rotor_speeds`` on floats."""
        w_max = self._rotor_speed_max_rad_s
        return [w_max * math.sqrt(_clamp(u, 0.0, 1.0)) for u in motor_commands]

    def _mix_yaw(self, u: list[float], yaw: float) -> None:
        for i, m in enumerate(self._mix_cols[2]):
            u[i] += m * yaw
        # cut yaw (not roll/pitch) to unsaturate, allowing some yaw at full throttle
        _desaturate(u, self._mix_cols[2], _U_MAX_YAW)
        _desaturate(u, self._mix_cols[5], _U_MAX, increase_only=True)


def rotor_speeds_from_commands(motor_commands: ArrayLike, rotor_speed_max_rad_s: float) -> Vec:
    """Rotor speeds (rad/s) for motor commands in [0, 1]: ``w_max sqrt(u)``.

    PX4 with ``THR_MDL_FAC = 0`` treats a command as linear in thrust, ``u T_max``; the
    plant's rotor makes ``b w^2``, so ``w = w_max sqrt(u)``. Commands are clipped to
    [0, 1]; a rotor minimum speed is the plant's to apply.
    """
    u = np.clip(np.asarray(motor_commands, dtype=float), 0.0, 1.0)
    return rotor_speed_max_rad_s * np.sqrt(u)


# ---------------------------------------------------------------------------------------
# Position control (mc_pos_control PositionControl + ControlMath)
# ---------------------------------------------------------------------------------------

_NAN3: V3 = (math.nan, math.nan, math.nan)


def thrust_to_attitude(thrust_ned: ArrayLike, yaw_sp_rad: float) -> tuple[Vec, float]:
    """Attitude (FRD -> NED quaternion, wxyz) whose body ``-z`` points along the thrust
    vector ``thrust_ned`` (3,) with heading ``yaw_sp_rad``, and the collective thrust
    ``|thrust_ned|`` (normalised): PX4's ``ControlMath::bodyzToAttitude``."""
    q, thrust = _thrust_to_attitude(_vec3(thrust_ned), float(yaw_sp_rad))
    return np.array(q), thrust


def _thrust_to_attitude(thrust_ned: V3, yaw_sp_rad: float) -> tuple[Quat, float]:
    tx, ty, tz = thrust_ned
    body_z: V3 = (-tx, -ty, -tz)
    if _dot3(body_z, body_z) < _FLT_EPSILON:
        body_z = (0.0, 0.0, 1.0)  # no direction: level
    n = _norm3(body_z)
    body_z = (body_z[0] / n, body_z[1] / n, body_z[2] / n)
    # desired yaw direction in the horizontal plane, rotated by pi/2
    y_c = (-math.sin(yaw_sp_rad), math.cos(yaw_sp_rad), 0.0)
    bx, by, bz = _cross(y_c, body_z)
    if body_z[2] < 0.0:
        bx, by, bz = -bx, -by, -bz  # keep the nose forward when inverted
    if abs(body_z[2]) < 1e-6:
        bx, by, bz = 0.0, 0.0, 1.0  # thrust horizontal: yaw undefined
    n = math.sqrt(bx * bx + by * by + bz * bz)
    body_x = (_div(bx, n), _div(by, n), _div(bz, n))
    body_y = _cross(body_z, body_x)
    rows = (
        (body_x[0], body_y[0], body_z[0]),
        (body_x[1], body_y[1], body_z[1]),
        (body_x[2], body_y[2], body_z[2]),
    )
    return _quat_from_dcm(rows), _norm3(thrust_ned)


def _add_if_not_nan(setpoint: float, addition: float) -> float:
    """PX4 ``ControlMath::addIfNotNan``: a NaN setpoint takes the addition, a NaN addition
    leaves the setpoint."""
    if not math.isfinite(setpoint):
        return addition
    return setpoint + addition if math.isfinite(addition) else setpoint


def _constrain_xy(
    v0: tuple[float, float], v1: tuple[float, float], max_norm: float
) -> tuple[float, float]:
    """PX4 ``ControlMath::constrainXY``: ``v0 + v1`` limited to ``max_norm``, keeping as
    much of ``v0`` (the priority part) as possible."""
    (x0, y0), (x1, y1) = v0, v1
    tx, ty = x0 + x1, y0 + y1
    n0 = math.sqrt(x0 * x0 + y0 * y0)
    if math.sqrt(tx * tx + ty * ty) <= max_norm:
        return tx, ty
    dx, dy = x1 - x0, y1 - y0
    if n0 >= max_norm or math.sqrt(dx * dx + dy * dy) < 0.001:
        return _div(x0, n0) * max_norm, _div(y0, n0) * max_norm
    n1 = math.sqrt(x1 * x1 + y1 * y1)
    ux, uy = _div(x1, n1), _div(y1, n1)
    if n0 < 0.001:
        return ux * max_norm, uy * max_norm
    m = ux * x0 + uy * y0
    c = (x0 * x0 + y0 * y0) - max_norm * max_norm
    s = -m + math.sqrt(m * m - c)
    return x0 + ux * s, y0 + uy * s


def _limit_tilt(body_unit: V3, world_unit: V3, max_angle_rad: float) -> V3:
    """PX4 ``ControlMath::limitTilt``: rotate ``body_unit`` towards ``world_unit`` until
    the angle between them is at most ``max_angle_rad``."""
    dot = _dot3(body_unit, world_unit)
    angle = min(math.acos(_clamp(dot, -1.0, 1.0)), max_angle_rad)
    (bx, by, bz), (wx, wy, wz) = body_unit, world_unit
    rejection = (bx - dot * wx, by - dot * wy, bz - dot * wz)
    if _dot3(rejection, rejection) < _FLT_EPSILON:
        rejection = (1.0, 0.0, 0.0)
    n = _norm3(rejection)
    c, s = math.cos(angle), math.sin(angle)
    rx, ry, rz = rejection
    return c * wx + s * rx / n, c * wy + s * ry / n, c * wz + s * rz / n


class PositionControlOutput(NamedTuple):
    """Attitude setpoint for the inner loop (SET_ATTITUDE_TARGET semantics)."""

    q_sp_wxyz: Vec  # FRD -> NED
    thrust_norm: float  # collective thrust, normalised (body -z)
    yaw_sp_rad: float  # heading used (the current yaw when the setpoint was NaN)


class PositionController:
    """PX4's PositionControl: position P -> velocity PID -> acceleration -> thrust.

    Setpoint semantics exactly as PX4: per axis, a NaN position means "not controlled"
    (velocity control from the velocity setpoint), a NaN velocity with a finite position
    means pure position control, and a finite value besides a controlled state is a
    feed-forward. Velocity gains are PX4 >= 1.13's ``*_ACC`` (acceleration units). Every
    axis needs a finite position, velocity or acceleration setpoint, and x and y come in
    pairs; otherwise ``update`` raises ValueError (PX4 reports the setpoint invalid).
    """

    def __init__(self, params: Px4Params) -> None:
        self._gain_pos = _vec3((params.mpc_xy_p, params.mpc_xy_p, params.mpc_z_p))
        self._gain_vel_p = _vec3(
            (params.mpc_xy_vel_p_acc, params.mpc_xy_vel_p_acc, params.mpc_z_vel_p_acc)
        )
        self._gain_vel_i = _vec3(
            (params.mpc_xy_vel_i_acc, params.mpc_xy_vel_i_acc, params.mpc_z_vel_i_acc)
        )
        self._gain_vel_d = _vec3(
            (params.mpc_xy_vel_d_acc, params.mpc_xy_vel_d_acc, params.mpc_z_vel_d_acc)
        )
        self._lim_vel_xy = params.mpc_xy_vel_max
        self._lim_vel_up = params.mpc_z_vel_max_up
        self._lim_vel_down = params.mpc_z_vel_max_dn
        # enough thrust vector length must remain to infer an attitude
        self._lim_thr_min = max(params.mpc_thr_min, 10e-4)
        self._lim_thr_max = params.mpc_thr_max
        self._lim_thr_xy_margin = params.mpc_thr_xy_marg
        self._lim_tilt = math.radians(params.mpc_tiltmax_air)
        self._veld_lp_hz = params.mpc_veld_lp
        self._hover_thrust = params.mpc_thr_hover
        self.reset()

    def reset(self) -> None:
        """Zero the velocity integrator and the velocity-derivative filter."""
        self._vel_int: V3 = (0.0, 0.0, 0.0)
        self._vel_deriv = _BlockDerivative(self._veld_lp_hz)
        self._vel_sp: V3 = _NAN3
        self._acc_sp: V3 = _NAN3
        self._thr_sp: V3 = _NAN3

    @property
    def vel_sp_ned_m_s(self) -> Vec:
        """Velocity setpoint (3,) of the last update (NED, m/s; NaN: not controlled)."""
        return np.array(self._vel_sp)

    @property
    def acc_sp_ned_m_s2(self) -> Vec:
        """Acceleration setpoint (3,) of the last update (NED, m/s^2)."""
        return np.array(self._acc_sp)

    @property
    def thrust_sp_ned(self) -> Vec:
        """Thrust vector (3,) of the last update (NED, normalised)."""
        return np.array(self._thr_sp)

    @property
    def hover_thrust(self) -> float:
        return self._hover_thrust

    @property
    def velocity_integral(self) -> Vec:
        """Velocity integrator state (3,), m/s^2."""
        return np.array(self._vel_int)

    def set_velocity_integral(self, values: ArrayLike) -> None:
        """Overwrite the velocity integrator (3,), e.g. to carry it over to new gains."""
        self._vel_int = _vec3(values)

    def update_hover_thrust(self, hover_thrust_new: float) -> None:
        """Change the hover thrust without a thrust jump (PX4 ``updateHoverThrust``: the
        vertical integrator absorbs the difference)."""
        if hover_thrust_new > _FLT_EPSILON:
            a_z = self._acc_sp[2] if math.isfinite(self._acc_sp[2]) else 0.0
            ix, iy, iz = self._vel_int
            iz += (a_z - G_M_S2) * self._hover_thrust / hover_thrust_new + G_M_S2 - a_z
            self._vel_int = (ix, iy, iz)
            self._hover_thrust = float(hover_thrust_new)

    def update(
        self,
        pos_sp_ned_m: ArrayLike,
        vel_sp_ned_m_s: ArrayLike,
        acc_sp_ned_m_s2: ArrayLike,
        yaw_sp_rad: float,
        pos_ned_m: ArrayLike,
        vel_ned_m_s: ArrayLike,
        dt_s: float,
        yaw_rad: float = math.nan,
    ) -> PositionControlOutput:
        """One control step (NED, SI). Setpoints (3,) each may hold NaN (see the class).

        ``yaw_sp_rad`` NaN holds the current heading ``yaw_rad`` (then required).
        ``dt_s`` is clamped to [2 ms, 40 ms] as PX4 does (PX4 runs this at 50-100 Hz).
        """
        q, thrust, yaw = self.update_floats(
            _vec3(pos_sp_ned_m), _vec3(vel_sp_ned_m_s), _vec3(acc_sp_ned_m_s2),
            float(yaw_sp_rad), _vec3(pos_ned_m), _vec3(vel_ned_m_s), dt_s, float(yaw_rad),
        )  # fmt: skip
        return PositionControlOutput(np.array(q), thrust, yaw)

    def update_floats(
        self,
        pos_sp: V3,
        vel_sp: V3,
        acc_sp: V3,
        yaw_sp_rad: float,
        pos: V3,
        vel: V3,
        dt_s: float,
        yaw_rad: float = math.nan,
    ) -> tuple[Quat, float, float]:
        """``update`` on float tuples: ``(q_sp_wxyz, thrust_norm, yaw_sp_rad)``."""
        self._check_setpoint(pos_sp, vel_sp, acc_sp, pos, vel)
        if not math.isfinite(yaw_sp_rad):
            if not math.isfinite(yaw_rad):
                raise ValueError("yaw_sp_rad is NaN: pass the current yaw_rad to hold it")
            yaw_sp_rad = yaw_rad
        # mc_pos_control's guard on the loop period
        dt = min(max(float(dt_s), 0.002), 0.04)
        vel_dot = self._vel_deriv.update(vel, dt)

        vel_sp = self._position_control(pos_sp, vel_sp, pos)
        acc_sp, thr_sp = self._velocity_control(vel_sp, acc_sp, vel, vel_dot, dt)

        self._vel_sp = vel_sp
        self._acc_sp = acc_sp
        self._thr_sp = thr_sp
        q_sp, thrust_norm = _thrust_to_attitude(thr_sp, yaw_sp_rad)
        return q_sp, thrust_norm, yaw_sp_rad

    @staticmethod
    def _check_setpoint(pos_sp: V3, vel_sp: V3, acc_sp: V3, pos: V3, vel: V3) -> None:
        isfinite = math.isfinite
        fp = [isfinite(v) for v in pos_sp]
        fv = [isfinite(v) for v in vel_sp]
        fa = [isfinite(v) for v in acc_sp]
        for i, name in enumerate("xyz"):
            if not (fp[i] or fv[i] or fa[i]):
                raise ValueError(f"axis {name}: no finite position, velocity or acceleration")
            if fp[i] and not isfinite(pos[i]):
                raise ValueError(f"axis {name}: position controlled but the position is NaN")
            if fv[i] and not isfinite(vel[i]):
                raise ValueError(f"axis {name}: velocity controlled but the velocity is NaN")
        for label, finite in (("position", fp), ("velocity", fv), ("acceleration", fa)):
            if finite[0] != finite[1]:
                raise ValueError(f"{label} setpoint: x and y must both be finite or both NaN")

    def _position_control(self, pos_sp: V3, vel_sp: V3, pos: V3) -> V3:
        gain = self._gain_pos
        from_pos = [(pos_sp[i] - pos[i]) * gain[i] for i in range(3)]
        vel = [_add_if_not_nan(vel_sp[i], from_pos[i]) for i in range(3)]
        from_pos = [_finite_or_zero(v) for v in from_pos]
        # horizontal limit: keep the part towards the position setpoint first
        vx, vy = _constrain_xy(
            (from_pos[0], from_pos[1]),
            (vel[0] - from_pos[0], vel[1] - from_pos[1]),
            self._lim_vel_xy,
        )
        # NaN (velocity not controlled) passes through the clamp
        return vx, vy, _clamp(vel[2], -self._lim_vel_up, self._lim_vel_down)

    def _velocity_control(
        self, vel_sp: V3, acc_sp: V3, vel: V3, vel_dot: V3, dt: float
    ) -> tuple[V3, V3]:
        gp, gi, gd = self._gain_vel_p, self._gain_vel_i, self._gain_vel_d
        vel_int = self._vel_int
        vel_error = [vel_sp[0] - vel[0], vel_sp[1] - vel[1], vel_sp[2] - vel[2]]
        from_vel = [vel_error[i] * gp[i] + vel_int[i] - vel_dot[i] * gd[i] for i in range(3)]
        acc: V3 = (
            _add_if_not_nan(acc_sp[0], from_vel[0]),
            _add_if_not_nan(acc_sp[1], from_vel[1]),
            _add_if_not_nan(acc_sp[2], from_vel[2]),
        )
        thr = list(self._acceleration_control(acc))

        # vertical anti-windup: stop integrating into a saturated thrust
        if (thr[2] >= -self._lim_thr_min and vel_error[2] >= 0.0) or (
            thr[2] <= -self._lim_thr_max and vel_error[2] <= 0.0
        ):
            vel_error[2] = 0.0

        # vertical priority, keeping a horizontal margin
        thr_x, thr_y = thr[0], thr[1]
        thr_xy_norm = math.sqrt(thr_x * thr_x + thr_y * thr_y)
        thr_max_sq = self._lim_thr_max**2
        allocated_xy = min(thr_xy_norm, self._lim_thr_xy_margin)
        thr[2] = max(thr[2], -math.sqrt(thr_max_sq - allocated_xy**2))
        thr_max_xy_sq = thr_max_sq - thr[2] ** 2
        thr_max_xy = math.sqrt(thr_max_xy_sq) if thr_max_xy_sq > 0.0 else 0.0
        if thr_xy_norm > thr_max_xy:
            thr[0] = thr_x / thr_xy_norm * thr_max_xy
            thr[1] = thr_y / thr_xy_norm * thr_max_xy

        # horizontal tracking anti-windup (Rundqwist 1990), only while saturated
        to_acc = G_M_S2 / self._hover_thrust
        produced_x, produced_y = thr[0] * to_acc, thr[1] * to_acc
        arw_gain = _div(2.0, gp[0])
        acc_x, acc_y = acc[0], acc[1]
        if acc_x * acc_x + acc_y * acc_y > produced_x * produced_x + produced_y * produced_y:
            limited_x, limited_y = produced_x, produced_y
        else:
            limited_x, limited_y = acc_x, acc_y
        vel_error[0] = vel_error[0] - arw_gain * (acc_x - limited_x)
        vel_error[1] = vel_error[1] - arw_gain * (acc_y - limited_y)

        ix, iy, iz = [vel_int[i] + _finite_or_zero(vel_error[i]) * gi[i] * dt for i in range(3)]
        self._vel_int = (ix, iy, math.copysign(min(abs(iz), G_M_S2), iz))
        return acc, (thr[0], thr[1], thr[2])

    def _acceleration_control(self, acc_sp: V3) -> V3:
        # attitude from the horizontal demand, assuming gravity vertically
        bx, by, bz = -acc_sp[0], -acc_sp[1], G_M_S2
        n = math.sqrt(bx * bx + by * by + bz * bz)
        body_z = _limit_tilt((bx / n, by / n, bz / n), (0.0, 0.0, 1.0), self._lim_tilt)
        # hover thrust produces 1 g
        collective = acc_sp[2] * (self._hover_thrust / G_M_S2) - self._hover_thrust
        collective = _div(collective, body_z[2])  # project onto the planned attitude
        collective = min(collective, -self._lim_thr_min)
        return body_z[0] * collective, body_z[1] * collective, body_z[2] * collective


# ---------------------------------------------------------------------------------------
# The inner loop as the SITL runs it
# ---------------------------------------------------------------------------------------


class VehicleState(Protocol):
    """What the inner loop reads (``sitl_plant.physics.PlantState`` has it)."""

    @property
    def q_wxyz(self) -> ArrayLike: ...  # FRD -> NED

    @property
    def rates_frd_rad_s(self) -> ArrayLike: ...


class _GyroFilter:
    """``vehicle_angular_velocity``: the rate the controller sees (``IMU_GYRO_CUTOFF``
    Butterworth) and its derivative (backward difference of the unfiltered rate through
    an ``IMU_DGYRO_CUTOFF`` Butterworth)."""

    def __init__(self, params: Px4Params) -> None:
        self._rate_lpf = _LowPass2p(params.imu_gyro_cutoff)
        self._accel_lpf = _LowPass2p(params.imu_dgyro_cutoff)
        self._prev: V3 | None = None

    def update(self, rates_frd_rad_s: V3, dt_s: float) -> tuple[V3, V3]:
        dt = _clamp(float(dt_s), 0.0002, 0.02)  # PX4's guard
        x, y, z = rates_frd_rad_s
        prev = self._prev
        if prev is None:
            accel_raw: V3 = (0.0, 0.0, 0.0)
        else:
            accel_raw = ((x - prev[0]) / dt, (y - prev[1]) / dt, (z - prev[2]) / dt)
        self._prev = rates_frd_rad_s
        return self._rate_lpf.apply(rates_frd_rad_s, dt), self._accel_lpf.apply(accel_raw, dt)


class InnerLoop:
    """Attitude -> rate -> allocation -> rotor speeds, one call per inner-loop tick.

    Call a ``step_*`` method every ``period_s`` (``rate_hz`` >= 250 Hz; PX4 runs its rate
    loop at the gyro rate, 250-1000 Hz) with the plant state, then advance the plant by
    the same period with the returned rotor speeds (rad/s, ``Plant.step``). The period
    must be a whole number of physics steps: ``Plant.step`` rounds durations (400 Hz on a
    1000 Hz plant would advance 2 ms per 2.5 ms tick). Thrust is normalised collective
    thrust in [0, 1] (``u * max_rotor_thrust`` per rotor). The ``*_floats`` forms take
    the state as float tuples and return a list, for a caller that runs every tick.

    On sih-quadx at 250-1000 Hz this reproduces PX4 SITL's measured steps within 10 %
    (10 deg roll/pitch: 90 % at 0.42 s, PX4 0.434 s; 60 deg/s rate: 90 % at 0.132 s,
    PX4 0.143-0.173 s), PX4's figures including about 12 ms of MAVLink latency.
    """

    def __init__(
        self, airframe: Airframe, params: Px4Params | None = None, rate_hz: float = 250.0
    ) -> None:
        if not rate_hz >= 250.0:
            raise ValueError(f"rate_hz {rate_hz!r}: the inner loop runs at 250 Hz or faster")
        self.params = params if params is not None else Px4Params.defaults()
        self.rate_hz = float(rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self.attitude = AttitudeController(self.params)
        self.rate = RateController(self.params)
        self.allocator = ControlAllocator(airframe, airmode=self.params.mc_airmode)
        self._gyro = _GyroFilter(self.params)
        self._last_rates_sp: V3 = (0.0, 0.0, 0.0)
        self._last_torque: V3 = (0.0, 0.0, 0.0)
        self._last_allocation: _Allocation | None = None

    @property
    def last_rates_sp_frd_rad_s(self) -> Vec:
        """Rate setpoint (3,) of the last tick (rad/s, FRD; as given to ``step_rates``)."""
        return np.array(self._last_rates_sp)

    @property
    def last_rates_sp_floats(self) -> V3:
        return self._last_rates_sp

    @property
    def last_torque_norm(self) -> Vec:
        """Normalised torque (3,) of the last tick."""
        return np.array(self._last_torque)

    @property
    def last_motor_commands(self) -> Vec:
        """Motor commands (n,) of the last tick, 0..1."""
        return np.array(self.last_motor_commands_floats)

    @property
    def last_motor_commands_floats(self) -> tuple[float, ...]:
        if self._last_allocation is None:
            return (0.0,) * self.allocator.effectiveness.shape[1]
        return self._last_allocation.motor_commands

    @property
    def last_saturation(self) -> AllocatorSaturation | None:
        """The allocator's saturation report of the last tick (None before the first)."""
        if self._last_allocation is None:
            return None
        return self._last_allocation.saturation()

    def reset(self) -> None:
        """Back to the initial state (PX4 on disarm)."""
        self.rate.reset()
        self._gyro = _GyroFilter(self.params)

    def step_attitude(
        self,
        q_sp_wxyz: ArrayLike,
        thrust_norm: float,
        yaw_rate_ff_rad_s: float,
        state: VehicleState,
        dt_s: float,
        landed: bool = False,
    ) -> Vec:
        """Attitude setpoint (FRD -> NED) + collective thrust -> rotor speeds (n,) rad/s."""
        return np.array(
            self.step_attitude_floats(
                _quat4(q_sp_wxyz), thrust_norm, yaw_rate_ff_rad_s,
                _quat4(state.q_wxyz), _vec3(state.rates_frd_rad_s), dt_s, landed,
            )
        )  # fmt: skip

    def step_attitude_floats(
        self,
        q_sp_wxyz: Quat,
        thrust_norm: float,
        yaw_rate_ff_rad_s: float,
        q_wxyz: Quat,
        rates_frd_rad_s: V3,
        dt_s: float,
        landed: bool = False,
    ) -> list[float]:
        """``step_attitude`` with the attitude and the body rates as float tuples."""
        rates_sp = self.attitude.rates_sp(q_sp_wxyz, q_wxyz, yaw_rate_ff_rad_s)
        return self.step_rates_floats(rates_sp, thrust_norm, rates_frd_rad_s, dt_s, landed)

    def step_rates(
        self,
        rates_sp_frd_rad_s: ArrayLike,
        thrust_norm: float,
        state: VehicleState,
        dt_s: float,
        landed: bool = False,
    ) -> Vec:
        """Body-rate setpoint (3,) rad/s FRD + collective thrust -> rotor speeds (n,)."""
        return np.array(
            self.step_rates_floats(
                _vec3(rates_sp_frd_rad_s), thrust_norm, _vec3(state.rates_frd_rad_s), dt_s,
                landed,
            )
        )  # fmt: skip

    def step_rates_floats(
        self,
        rates_sp_frd_rad_s: V3,
        thrust_norm: float,
        rates_frd_rad_s: V3,
        dt_s: float,
        landed: bool = False,
    ) -> list[float]:
        """``step_rates`` with the setpoint and the body rates as float tuples."""
        rates, accel = self._gyro.update(rates_frd_rad_s, dt_s)
        self._last_rates_sp = rates_sp_frd_rad_s
        torque = self.rate.torque(rates_sp_frd_rad_s, rates, accel, dt_s, landed)
        return self._allocate(torque, thrust_norm)

    def step_torque(
        self, torque_norm: ArrayLike, thrust_norm: float, state: VehicleState, dt_s: float
    ) -> Vec:
        """Normalised torque (3,) FRD + collective thrust -> rotor speeds (n,) rad/s."""
        return np.array(
            self.step_torque_floats(
                _vec3(torque_norm), thrust_norm, _vec3(state.rates_frd_rad_s), dt_s
            )
        )

    def step_torque_floats(
        self, torque_norm: V3, thrust_norm: float, rates_frd_rad_s: V3, dt_s: float
    ) -> list[float]:
        """``step_torque`` with the torque and the body rates as float tuples."""
        self._gyro.update(rates_frd_rad_s, dt_s)  # keep the filters warm
        return self._allocate(torque_norm, thrust_norm)

    def _allocate(self, torque: V3, thrust_norm: float) -> list[float]:
        result = self.allocator.allocate_floats(torque, (0.0, 0.0, -float(thrust_norm)))
        self.rate.set_saturation_flags(result.positive, result.negative)
        self._last_torque = torque
        self._last_allocation = result
        return self.allocator.rotor_speeds_floats(result.motor_commands)
