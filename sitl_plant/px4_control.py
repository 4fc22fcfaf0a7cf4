"""PX4's multicopter control cascade, ported to numpy: the SITL vehicle's autopilot.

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
from sitl_plant.quat import quat_conjugate, quat_multiply, quat_normalize

Vec = NDArray[np.float64]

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
# Filters (PX4 mathlib)
# ---------------------------------------------------------------------------------------


class _LowPass2p:
    """2nd-order Butterworth low-pass (bilinear transform, direct form II), PX4's
    ``LowPassFilter2p``; vector-valued. Passes through when the cutoff is 0 or not below
    Nyquist. Coefficients follow the sample period ``dt_s`` of each call."""

    def __init__(self, cutoff_hz: float) -> None:
        self._cutoff_hz = float(cutoff_hz)
        self._dt_s = math.nan
        self._enabled = False
        self._b = (1.0, 0.0, 0.0)
        self._a = (0.0, 0.0)
        self._d1: Vec | None = None
        self._d2: Vec | None = None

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

    def reset(self, sample: ArrayLike | None = None) -> None:
        """Forget the history; with ``sample``, start in steady state at that value."""
        if sample is None or not self._enabled:
            self._d1 = self._d2 = None
            return
        x = np.asarray(sample, dtype=float)
        d = x / sum(self._b)
        self._d1, self._d2 = d.copy(), d.copy()

    def apply(self, sample: ArrayLike, dt_s: float) -> Vec:
        x = np.asarray(sample, dtype=float)
        if dt_s != self._dt_s:
            self._set_sample_period(dt_s)
        if not self._enabled:
            return x.copy()
        if self._d1 is None or self._d2 is None:
            self.reset(x)
        assert self._d1 is not None and self._d2 is not None
        d0 = x - self._d1 * self._a[0] - self._d2 * self._a[1]
        out = d0 * self._b[0] + self._d1 * self._b[1] + self._d2 * self._b[2]
        self._d2 = self._d1
        self._d1 = d0
        return out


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
    """PX4's ``BlockDerivative``: backward difference through a first-order low-pass
    (``BlockLowPass``: ``a = b / (1 + b)``, ``b = 2 pi fc dt``); 0 on the first call."""

    def __init__(self, cutoff_hz: float, size: int = 3) -> None:
        self._cutoff_hz = float(cutoff_hz)
        self._size = size
        self._u: Vec | None = None
        self._state = np.zeros(size)

    def reset(self) -> None:
        self._u = None
        self._state = np.zeros(self._size)

    def update(self, value: ArrayLike, dt_s: float) -> Vec:
        x = np.asarray(value, dtype=float)
        raw = np.zeros(self._size) if self._u is None else (x - self._u) / dt_s
        self._u = x.copy()
        if self._cutoff_hz > 0.0:
            b = 2.0 * math.pi * self._cutoff_hz * dt_s
            a = b / (1.0 + b)
            self._state = a * raw + (1.0 - a) * self._state
        else:
            self._state = raw
        return self._state.copy()


# ---------------------------------------------------------------------------------------
# Quaternion helpers PX4's matrix library has and sitl_plant.quat does not
# ---------------------------------------------------------------------------------------


def _canonical(q: Vec) -> Vec:
    """PX4 ``Quaternion::canonical``: sign such that the first non-zero component is > 0."""
    for c in q:
        if abs(c) > _FLT_EPSILON:
            return q if c > 0.0 else -q
    return q


def _dcm_z(q: Vec) -> Vec:
    """Third column of R(q): body z axis in world coordinates."""
    w, x, y, z = q
    return np.array([2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)])


def _quat_between(src: Vec, dst: Vec) -> Vec:
    """Shortest rotation taking ``src`` to ``dst`` (PX4 ``Quaternion(src, dst)``)."""
    cr = np.cross(src, dst)
    dt = float(np.dot(src, dst))
    if np.linalg.norm(cr) < 1e-5 and dt < 0.0:
        # antiparallel: rotate by pi about an axis perpendicular to src
        a = np.abs(src)
        if a[0] < a[1]:
            if a[0] < a[2]:
                cr = np.array([0.0, src[2], -src[1]])
            else:
                cr = np.array([src[1], -src[0], 0.0])
        elif a[1] < a[2]:
            cr = np.array([-src[2], 0.0, src[0]])
        else:
            cr = np.array([src[1], -src[0], 0.0])
        cr = cr / np.linalg.norm(cr)
        q = np.array([0.0, *cr])
    else:
        w = dt + math.sqrt(float(np.dot(src, src)) * float(np.dot(dst, dst)))
        q = np.array([w, *cr])
    return q / np.linalg.norm(q)


def _quat_from_dcm(r: Vec) -> Vec:
    """Unit quaternion (w >= 0 branch choice as PX4 ``Quaternion(Dcm)``) of rotation ``r``."""
    tr = float(np.trace(r))
    if tr > 0.0:
        t = math.sqrt(1.0 + tr)
        s = 0.5 / t
        q = [0.5 * t, (r[2, 1] - r[1, 2]) * s, (r[0, 2] - r[2, 0]) * s, (r[1, 0] - r[0, 1]) * s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        t = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        s = 0.5 / t
        q = [(r[2, 1] - r[1, 2]) * s, 0.5 * t, (r[1, 0] + r[0, 1]) * s, (r[0, 2] + r[2, 0]) * s]
    elif r[1, 1] > r[2, 2]:
        t = math.sqrt(1.0 - r[0, 0] + r[1, 1] - r[2, 2])
        s = 0.5 / t
        q = [(r[0, 2] - r[2, 0]) * s, (r[1, 0] + r[0, 1]) * s, 0.5 * t, (r[2, 1] + r[1, 2]) * s]
    else:
        t = math.sqrt(1.0 - r[0, 0] - r[1, 1] + r[2, 2])
        s = 0.5 / t
        q = [(r[1, 0] - r[0, 1]) * s, (r[0, 2] + r[2, 0]) * s, (r[2, 1] + r[1, 2]) * s, 0.5 * t]
    qa = np.array(q, dtype=float)
    return qa / np.linalg.norm(qa)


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
        gain = np.array([params.mc_roll_p, params.mc_pitch_p, params.mc_yaw_p], dtype=float)
        if self._yaw_w > 1e-4:
            gain[2] /= self._yaw_w
        self._gain = gain
        self._rate_limit = np.radians(
            [params.mc_rollrate_max, params.mc_pitchrate_max, params.mc_yawrate_max]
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
        q = quat_normalize(q_wxyz)
        qd = quat_normalize(q_sp_wxyz)

        # reduced desired attitude: the shortest rotation of the thrust axis, yaw ignored
        e_z = _dcm_z(q)
        e_z_d = _dcm_z(qd)
        qd_red = _quat_between(e_z, e_z_d)
        if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
            # thrust axes opposite: full attitude control gives no yaw input anyway
            qd_red = qd
        else:
            qd_red = quat_multiply(qd_red, q)

        # qd = qd_red * q_dyaw: scale the remaining yaw rotation by the yaw weight
        q_mix = _canonical(quat_multiply(quat_conjugate(qd_red), qd))
        w_mix = min(max(float(q_mix[0]), -1.0), 1.0)
        z_mix = min(max(float(q_mix[3]), -1.0), 1.0)
        q_dyaw = np.array(
            [
                math.cos(self._yaw_w * math.acos(w_mix)),
                0.0,
                0.0,
                math.sin(self._yaw_w * math.asin(z_mix)),
            ]
        )
        qd = quat_multiply(qd_red, q_dyaw)

        # error quaternion, sin(alpha/2)-scaled axis as the error vector
        qe = _canonical(quat_multiply(quat_conjugate(q), qd))
        rate_sp = 2.0 * qe[1:] * self._gain

        if math.isfinite(yaw_rate_ff_rad_s):
            # world z axis expressed in the body frame: third row of R(q)
            w, x, y, z = q
            z_world_in_body = np.array(
                [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)]
            )
            rate_sp = rate_sp + z_world_in_body * yaw_rate_ff_rad_s

        return np.clip(rate_sp, -self._rate_limit, self._rate_limit)


# ---------------------------------------------------------------------------------------
# Rate control (lib/rate_control RateControl + mc_rate_control's yaw torque filter)
# ---------------------------------------------------------------------------------------


class RateController:
    """Body-rate PID -> normalised torque (3,), PX4's RateControl.

    ``torque = P e + I_state - D d(rate)/dt + FF rate_sp`` per axis, with ``P, I, D``
    multiplied by ``MC_*RATE_K`` (the ideal-form gain) and FF not. The integrator is
    clamped to ``MC_*_INT_LIM``, attenuated for large errors (PX4's ``i_factor``), frozen
    when landed and stopped from growing in the direction the allocator reports
    saturated (``set_saturation``). The yaw torque goes through ``MC_YAW_TQ_CUTOFF``.
    """

    def __init__(self, params: Px4Params) -> None:
        k = np.array([params.mc_rollrate_k, params.mc_pitchrate_k, params.mc_yawrate_k])
        self._p = k * np.array([params.mc_rollrate_p, params.mc_pitchrate_p, params.mc_yawrate_p])
        self._i = k * np.array([params.mc_rollrate_i, params.mc_pitchrate_i, params.mc_yawrate_i])
        self._d = k * np.array([params.mc_rollrate_d, params.mc_pitchrate_d, params.mc_yawrate_d])
        self._ff = np.array([params.mc_rollrate_ff, params.mc_pitchrate_ff, params.mc_yawrate_ff])
        self._int_lim = np.array([params.mc_rr_int_lim, params.mc_pr_int_lim, params.mc_yr_int_lim])
        self._yaw_tq_cutoff_hz = params.mc_yaw_tq_cutoff
        self._dgyro_cutoff_hz = params.imu_dgyro_cutoff
        self.reset()

    def reset(self) -> None:
        """Zero the integrator and the filters (PX4 does this on disarm)."""
        self._int = np.zeros(3)
        self._sat_pos = np.zeros(3, dtype=bool)
        self._sat_neg = np.zeros(3, dtype=bool)
        self._yaw_lpf = _AlphaFilter(self._yaw_tq_cutoff_hz)
        self._accel_lpf = _LowPass2p(self._dgyro_cutoff_hz)
        self._rates_prev: Vec | None = None

    @property
    def integral(self) -> Vec:
        """Integrator state (3,), normalised torque."""
        return self._int.copy()

    def set_saturation(self, positive: ArrayLike, negative: ArrayLike) -> None:
        """Allocator feedback per axis (3,) bool: torque could not be increased
        (``positive``) or decreased (``negative``)."""
        self._sat_pos = np.asarray(positive, dtype=bool).reshape(3)
        self._sat_neg = np.asarray(negative, dtype=bool).reshape(3)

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
        dt = min(max(float(dt_s), 0.000125), 0.02)
        rates = np.asarray(rates_frd_rad_s, dtype=float)
        rates_sp = np.asarray(rates_sp_frd_rad_s, dtype=float)
        # NaN setpoint axes: hold the current rate (PX4's vehicle_rates_setpoint handling)
        rates_sp = np.where(np.isfinite(rates_sp), rates_sp, rates)

        if angular_accel_frd_rad_s2 is None:
            raw = np.zeros(3) if self._rates_prev is None else (rates - self._rates_prev) / dt
            self._rates_prev = rates.copy()
            accel = self._accel_lpf.apply(raw, dt)
        else:
            accel = np.asarray(angular_accel_frd_rad_s2, dtype=float)

        error = rates_sp - rates
        torque = self._p * error + self._int - self._d * accel + self._ff * rates_sp

        if not landed:
            self._update_integral(error, dt)

        # mc_rate_control: yaw torque low-pass, against rotor-acceleration torque spikes
        torque[2] = self._yaw_lpf.update(float(torque[2]), dt)
        return np.where(np.isfinite(torque), torque, 0.0)

    def _update_integral(self, error: Vec, dt: float) -> None:
        e = error.copy()
        e = np.where(self._sat_pos, np.minimum(e, 0.0), e)
        e = np.where(self._sat_neg, np.maximum(e, 0.0), e)
        # reduce the I gain for large errors (no bounce-back after flips)
        i_factor = np.maximum(0.0, 1.0 - (e / math.radians(400.0)) ** 2)
        candidate = self._int + i_factor * self._i * e * dt
        ok = np.isfinite(candidate)
        self._int = np.where(ok, np.clip(candidate, -self._int_lim, self._int_lim), self._int)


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
        self._u_min = np.zeros(self._n)
        self._u_max = np.ones(self._n)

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
        c = np.concatenate(
            (np.asarray(torque_norm_frd, dtype=float), np.asarray(thrust_norm_frd, dtype=float))
        )
        c = np.where(np.isfinite(c), c, 0.0)
        mix = self.mix
        if self._airmode == 0:
            u = mix[:, [0, 1, 3, 4, 5]] @ c[[0, 1, 3, 4, 5]]
            self._desaturate(u, mix[:, 5], increase_only=True)  # only reduce thrust
            self._desaturate(u, mix[:, 0])
            self._desaturate(u, mix[:, 1])
            self._mix_yaw(u, c[2])
        elif self._airmode == 1:
            u = mix[:, [0, 1, 3, 4, 5]] @ c[[0, 1, 3, 4, 5]]
            self._desaturate(u, mix[:, 5])
            self._mix_yaw(u, c[2])
        else:
            u = mix @ c
            self._desaturate(u, mix[:, 5])
            self._desaturate(u, mix[:, 2])  # roll/pitch before yaw
        u = np.clip(u, self._u_min, self._u_max)

        achieved = (self.effectiveness @ u) * self.scale
        unallocated = c[:3] - achieved[:3]
        achieved_all = float(np.dot(unallocated, unallocated)) < 1e-6
        positive = np.zeros(3, dtype=bool)
        negative = np.zeros(3, dtype=bool)
        if not achieved_all:
            positive = unallocated > _FLT_EPSILON
            negative = unallocated < -_FLT_EPSILON
        return u, AllocatorSaturation(unallocated, positive, negative)

    def rotor_speeds(self, motor_commands: ArrayLike) -> Vec:
        """Rotor speed commands (n,) in rad/s for the motor commands (see
        ``rotor_speeds_from_commands``)."""
        return rotor_speeds_from_commands(motor_commands, self._rotor_speed_max_rad_s)

    def _mix_yaw(self, u: Vec, yaw: float) -> None:
        u += self.mix[:, 2] * yaw
        # cut yaw (not roll/pitch) to unsaturate, allowing some yaw at full throttle
        u_max = self._u_max
        self._u_max = u_max + 0.15 * (u_max - self._u_min)
        try:
            self._desaturate(u, self.mix[:, 2])
        finally:
            self._u_max = u_max
        self._desaturate(u, self.mix[:, 5], increase_only=True)

    def _desaturate(self, u: Vec, direction: Vec, increase_only: bool = False) -> None:
        """Move ``u`` along ``direction`` to reduce saturation (in place): one full step,
        then a half step, as PX4 (which balances over- and under-shoot)."""
        gain = self._desaturation_gain(direction, u)
        if increase_only and gain < 0.0:
            return
        u += gain * direction
        u += 0.5 * self._desaturation_gain(direction, u) * direction

    def _desaturation_gain(self, direction: Vec, u: Vec) -> float:
        k_min = 0.0
        k_max = 0.0
        for i in range(self._n):
            d = direction[i]
            # weak actuators would need large gains: PX4 skips them
            if abs(d) < 0.2:
                continue
            if u[i] < self._u_min[i]:
                k = (self._u_min[i] - u[i]) / d
                k_min = min(k_min, k)
                k_max = max(k_max, k)
            if u[i] > self._u_max[i]:
                k = (self._u_max[i] - u[i]) / d
                k_min = min(k_min, k)
                k_max = max(k_max, k)
        return k_min + k_max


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


def thrust_to_attitude(thrust_ned: ArrayLike, yaw_sp_rad: float) -> tuple[Vec, float]:
    """Attitude (FRD -> NED quaternion, wxyz) whose body ``-z`` points along the thrust
    vector ``thrust_ned`` (3,) with heading ``yaw_sp_rad``, and the collective thrust
    ``|thrust_ned|`` (normalised): PX4's ``ControlMath::bodyzToAttitude``."""
    thr = np.asarray(thrust_ned, dtype=float)
    body_z = -thr
    if float(np.dot(body_z, body_z)) < _FLT_EPSILON:
        body_z = np.array([0.0, 0.0, 1.0])  # no direction: level
    body_z = body_z / np.linalg.norm(body_z)
    # desired yaw direction in the horizontal plane, rotated by pi/2
    y_c = np.array([-math.sin(yaw_sp_rad), math.cos(yaw_sp_rad), 0.0])
    body_x = np.cross(y_c, body_z)
    if body_z[2] < 0.0:
        body_x = -body_x  # keep the nose forward when inverted
    if abs(body_z[2]) < 1e-6:
        body_x = np.array([0.0, 0.0, 1.0])  # thrust horizontal: yaw undefined
    body_x = body_x / np.linalg.norm(body_x)
    body_y = np.cross(body_z, body_x)
    r = np.column_stack((body_x, body_y, body_z))
    return _quat_from_dcm(r), float(np.linalg.norm(thr))


def _add_if_not_nan(setpoint: Vec, addition: Vec) -> Vec:
    """PX4 ``ControlMath::addIfNotNan`` per element: NaN setpoint takes the addition, NaN
    addition leaves the setpoint."""
    out = setpoint.copy()
    both = np.isfinite(setpoint) & np.isfinite(addition)
    out[both] += addition[both]
    sp_nan = ~np.isfinite(setpoint)
    out[sp_nan] = addition[sp_nan]
    return out


def _constrain_xy(v0: Vec, v1: Vec, max_norm: float) -> Vec:
    """PX4 ``ControlMath::constrainXY``: ``v0 + v1`` limited to ``max_norm``, keeping as
    much of ``v0`` (the priority part) as possible."""
    with np.errstate(invalid="ignore", divide="ignore"):
        total = v0 + v1
        n0 = float(np.linalg.norm(v0))
        if float(np.linalg.norm(total)) <= max_norm:
            return total
        if n0 >= max_norm:
            return v0 / n0 * max_norm
        if float(np.linalg.norm(v1 - v0)) < 0.001:
            return v0 / n0 * max_norm
        if n0 < 0.001:
            return v1 / np.linalg.norm(v1) * max_norm
        u1 = v1 / np.linalg.norm(v1)
        m = float(np.dot(u1, v0))
        c = float(np.dot(v0, v0)) - max_norm * max_norm
        s = -m + math.sqrt(m * m - c)
        return v0 + u1 * s


def _limit_tilt(body_unit: Vec, world_unit: Vec, max_angle_rad: float) -> Vec:
    """PX4 ``ControlMath::limitTilt``: rotate ``body_unit`` towards ``world_unit`` until
    the angle between them is at most ``max_angle_rad``."""
    dot = float(np.dot(body_unit, world_unit))
    angle = min(math.acos(min(max(dot, -1.0), 1.0)), max_angle_rad)
    rejection = body_unit - dot * world_unit
    if float(np.dot(rejection, rejection)) < _FLT_EPSILON:
        rejection = np.array([1.0, 0.0, 0.0])
    return math.cos(angle) * world_unit + math.sin(angle) * rejection / np.linalg.norm(rejection)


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
        self._gain_pos = np.array([params.mpc_xy_p, params.mpc_xy_p, params.mpc_z_p])
        self._gain_vel_p = np.array(
            [params.mpc_xy_vel_p_acc, params.mpc_xy_vel_p_acc, params.mpc_z_vel_p_acc]
        )
        self._gain_vel_i = np.array(
            [params.mpc_xy_vel_i_acc, params.mpc_xy_vel_i_acc, params.mpc_z_vel_i_acc]
        )
        self._gain_vel_d = np.array(
            [params.mpc_xy_vel_d_acc, params.mpc_xy_vel_d_acc, params.mpc_z_vel_d_acc]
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
        self._vel_int = np.zeros(3)
        self._vel_deriv = _BlockDerivative(self._veld_lp_hz)
        self.vel_sp_ned_m_s = np.full(3, math.nan)
        self.acc_sp_ned_m_s2 = np.full(3, math.nan)
        self.thrust_sp_ned = np.full(3, math.nan)

    @property
    def hover_thrust(self) -> float:
        return self._hover_thrust

    def update_hover_thrust(self, hover_thrust_new: float) -> None:
        """Change the hover thrust without a thrust jump (PX4 ``updateHoverThrust``: the
        vertical integrator absorbs the difference)."""
        if hover_thrust_new > _FLT_EPSILON:
            a_z = float(self.acc_sp_ned_m_s2[2]) if math.isfinite(self.acc_sp_ned_m_s2[2]) else 0.0
            self._vel_int[2] += (
                (a_z - G_M_S2) * self._hover_thrust / hover_thrust_new + G_M_S2 - a_z
            )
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
        pos_sp = np.asarray(pos_sp_ned_m, dtype=float).copy()
        vel_sp = np.asarray(vel_sp_ned_m_s, dtype=float).copy()
        acc_sp = np.asarray(acc_sp_ned_m_s2, dtype=float).copy()
        pos = np.asarray(pos_ned_m, dtype=float)
        vel = np.asarray(vel_ned_m_s, dtype=float)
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

        self.vel_sp_ned_m_s = vel_sp
        self.acc_sp_ned_m_s2 = acc_sp
        self.thrust_sp_ned = thr_sp
        q_sp, thrust_norm = thrust_to_attitude(thr_sp, yaw_sp_rad)
        return PositionControlOutput(q_sp, thrust_norm, float(yaw_sp_rad))

    @staticmethod
    def _check_setpoint(pos_sp: Vec, vel_sp: Vec, acc_sp: Vec, pos: Vec, vel: Vec) -> None:
        fp, fv, fa = np.isfinite(pos_sp), np.isfinite(vel_sp), np.isfinite(acc_sp)
        for i, name in enumerate("xyz"):
            if not (fp[i] or fv[i] or fa[i]):
                raise ValueError(f"axis {name}: no finite position, velocity or acceleration")
            if fp[i] and not math.isfinite(pos[i]):
                raise ValueError(f"axis {name}: position controlled but the position is NaN")
            if fv[i] and not math.isfinite(vel[i]):
                raise ValueError(f"axis {name}: velocity controlled but the velocity is NaN")
        for label, finite in (("position", fp), ("velocity", fv), ("acceleration", fa)):
            if finite[0] != finite[1]:
                raise ValueError(f"{label} setpoint: x and y must both be finite or both NaN")

    def _position_control(self, pos_sp: Vec, vel_sp: Vec, pos: Vec) -> Vec:
        vel_sp_position = (pos_sp - pos) * self._gain_pos
        vel_sp = _add_if_not_nan(vel_sp, vel_sp_position)
        vel_sp_position = np.where(np.isfinite(vel_sp_position), vel_sp_position, 0.0)
        # horizontal limit: keep the part towards the position setpoint first
        vel_sp[:2] = _constrain_xy(
            vel_sp_position[:2], (vel_sp - vel_sp_position)[:2], self._lim_vel_xy
        )
        # NaN (velocity not controlled) passes through np.clip
        vel_sp[2] = np.clip(vel_sp[2], -self._lim_vel_up, self._lim_vel_down)
        return vel_sp

    def _velocity_control(
        self, vel_sp: Vec, acc_sp: Vec, vel: Vec, vel_dot: Vec, dt: float
    ) -> tuple[Vec, Vec]:
        vel_error = vel_sp - vel
        acc_sp_velocity = vel_error * self._gain_vel_p + self._vel_int - vel_dot * self._gain_vel_d
        acc_sp = _add_if_not_nan(acc_sp, acc_sp_velocity)
        thr_sp = self._acceleration_control(acc_sp)

        # vertical anti-windup: stop integrating into a saturated thrust
        if (thr_sp[2] >= -self._lim_thr_min and vel_error[2] >= 0.0) or (
            thr_sp[2] <= -self._lim_thr_max and vel_error[2] <= 0.0
        ):
            vel_error[2] = 0.0

        # vertical priority, keeping a horizontal margin
        thr_xy = thr_sp[:2].copy()
        thr_xy_norm = float(np.linalg.norm(thr_xy))
        thr_max_sq = self._lim_thr_max**2
        allocated_xy = min(thr_xy_norm, self._lim_thr_xy_margin)
        thr_sp[2] = max(thr_sp[2], -math.sqrt(thr_max_sq - allocated_xy**2))
        thr_max_xy_sq = thr_max_sq - thr_sp[2] ** 2
        thr_max_xy = math.sqrt(thr_max_xy_sq) if thr_max_xy_sq > 0.0 else 0.0
        if thr_xy_norm > thr_max_xy:
            thr_sp[:2] = thr_xy / thr_xy_norm * thr_max_xy

        # horizontal tracking anti-windup (Rundqwist 1990), only while saturated
        acc_xy_produced = thr_sp[:2] * (G_M_S2 / self._hover_thrust)
        arw_gain = 2.0 / self._gain_vel_p[0]
        acc_xy = acc_sp[:2]
        acc_limited_xy = (
            acc_xy_produced
            if float(np.dot(acc_xy, acc_xy)) > float(np.dot(acc_xy_produced, acc_xy_produced))
            else acc_xy
        )
        vel_error[:2] = vel_error[:2] - arw_gain * (acc_xy - acc_limited_xy)

        vel_error = np.where(np.isfinite(vel_error), vel_error, 0.0)
        self._vel_int = self._vel_int + vel_error * self._gain_vel_i * dt
        self._vel_int[2] = math.copysign(min(abs(self._vel_int[2]), G_M_S2), self._vel_int[2])
        return acc_sp, thr_sp

    def _acceleration_control(self, acc_sp: Vec) -> Vec:
        # attitude from the horizontal demand, assuming gravity vertically
        body_z = np.array([-acc_sp[0], -acc_sp[1], G_M_S2])
        body_z = _limit_tilt(
            body_z / np.linalg.norm(body_z), np.array([0.0, 0.0, 1.0]), self._lim_tilt
        )
        # hover thrust produces 1 g
        collective = acc_sp[2] * (self._hover_thrust / G_M_S2) - self._hover_thrust
        collective /= body_z[2]  # project onto the planned attitude
        collective = min(collective, -self._lim_thr_min)
        return body_z * collective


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
        self._prev: Vec | None = None

    def update(self, rates_frd_rad_s: ArrayLike, dt_s: float) -> tuple[Vec, Vec]:
        dt = min(max(float(dt_s), 0.0002), 0.02)  # PX4's guard
        raw = np.asarray(rates_frd_rad_s, dtype=float)
        accel_raw = np.zeros(3) if self._prev is None else (raw - self._prev) / dt
        self._prev = raw.copy()
        return self._rate_lpf.apply(raw, dt), self._accel_lpf.apply(accel_raw, dt)


class InnerLoop:
    """Attitude -> rate -> allocation -> rotor speeds, one call per inner-loop tick.

    Call a ``step_*`` method every ``period_s`` (``rate_hz`` >= 250 Hz; PX4 runs its rate
    loop at the gyro rate, 250-1000 Hz) with the plant state, then advance the plant by
    the same period with the returned rotor speeds (rad/s, ``Plant.step``). The period
    must be a whole number of physics steps: ``Plant.step`` rounds durations (400 Hz on a
    1000 Hz plant would advance 2 ms per 2.5 ms tick). Thrust is normalised collective
    thrust in [0, 1] (``u * max_rotor_thrust`` per rotor).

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
        self.last_rates_sp_frd_rad_s = np.zeros(3)
        self.last_torque_norm = np.zeros(3)
        self.last_motor_commands = np.zeros(self.allocator.effectiveness.shape[1])
        self.last_saturation: AllocatorSaturation | None = None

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
        rates_sp = self.attitude.update(q_sp_wxyz, state.q_wxyz, yaw_rate_ff_rad_s)
        return self.step_rates(rates_sp, thrust_norm, state, dt_s, landed)

    def step_rates(
        self,
        rates_sp_frd_rad_s: ArrayLike,
        thrust_norm: float,
        state: VehicleState,
        dt_s: float,
        landed: bool = False,
    ) -> Vec:
        """Body-rate setpoint (3,) rad/s FRD + collective thrust -> rotor speeds (n,)."""
        rates, accel = self._gyro.update(state.rates_frd_rad_s, dt_s)
        self.last_rates_sp_frd_rad_s = np.asarray(rates_sp_frd_rad_s, dtype=float).copy()
        torque = self.rate.update(rates_sp_frd_rad_s, rates, accel, dt_s, landed)
        return self._allocate(torque, thrust_norm)

    def step_torque(
        self, torque_norm: ArrayLike, thrust_norm: float, state: VehicleState, dt_s: float
    ) -> Vec:
        """Normalised torque (3,) FRD + collective thrust -> rotor speeds (n,) rad/s."""
        self._gyro.update(state.rates_frd_rad_s, dt_s)  # keep the filters warm
        return self._allocate(np.asarray(torque_norm, dtype=float), thrust_norm)

    def _allocate(self, torque: Vec, thrust_norm: float) -> Vec:
        u, saturation = self.allocator.allocate(torque, (0.0, 0.0, -float(thrust_norm)))
        self.rate.set_saturation(saturation.positive, saturation.negative)
        self.last_torque_norm = torque.copy()
        self.last_motor_commands = u
        self.last_saturation = saturation
        return self.allocator.rotor_speeds(u)
