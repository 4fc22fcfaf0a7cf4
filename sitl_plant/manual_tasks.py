"""PX4's stick-driven modes: the flight tasks of POSCTL and ALTCTL, and the attitude / rate
setpoints of STABILIZED (and MANUAL, which a multicopter flies as STABILIZED) and ACRO.

Sticks come from ``sitl_plant.pilot`` (PX4's zero-centred ranges). What each mode does,
after PX4 v1.18's sources (``flight_mode_manager/tasks/ManualAltitude*``,
``ManualAcceleration``, ``ManualPosition``, ``Utility/StickAccelerationXY``,
``StickTiltXY``, ``lib/stick_yaw``, ``mc_att_control``'s ``generate_attitude_setpoint``,
``mc_rate_control``'s acro branch):

- yaw (every mode but ACRO): the stick (expo 0.6, ``MAN_DEADZONE``) asks a yaw rate of up
  to ``MPC_MAN_Y_MAX``, low-passed with ``MPC_MAN_Y_TAU``; the heading is locked when the
  rate has died away.
- vertical (ALTCTL, POSCTL): the throttle (expo, deadzone) asks a climb rate of up to
  ``MPC_Z_VEL_MAX_UP`` / a descent of ``MPC_Z_VEL_MAX_DN``, limited near the ground between
  ``MPC_LAND_ALT2`` and ``MPC_LAND_ALT1`` (``MPC_LAND_SPEED`` down, ``MPC_TKO_SPEED`` up);
  centred, the altitude is locked once slower than ``MPC_HOLD_MAX_Z``. With
  ``MPC_POS_MODE`` 4 (PX4's default, ``ManualAltitudeSmoothVel``) the climb-rate setpoint
  moves at ``MPC_ACC_UP_MAX`` / ``MPC_ACC_DOWN_MAX`` (PX4 also limits its jerk).
  A throttle above 0.3 (65 % stick) asks for a takeoff.
- horizontal, ALTCTL: the raw stick is a tilt, an acceleration of up to
  ``tan(MPC_MAN_TILT_MAX) g`` in the heading frame (``StickTiltXY``), no position control.
- horizontal, POSCTL: ``MPC_POS_MODE`` 4 (default, ``StickAccelerationXY``): the stick
  is an acceleration (2 ``MPC_ACC_HOR`` at full stick) against a drag that makes the
  steady speed stick x ``MPC_VEL_MANUAL``, with PX4's brake boost, jerk limit
  ``MPC_JERK_MAX`` and tilt limit; the position is locked when the velocity setpoint is
  zero. ``MPC_POS_MODE`` 0 (``ManualPosition``): the stick is a velocity setpoint
  (stick x ``MPC_VEL_MANUAL``), the position locked when centred and slower than
  ``MPC_HOLD_MAX_XY``.
- STABILIZED / MANUAL: roll and pitch sticks tilt the vehicle up to ``MPC_MAN_TILT_MAX``
  (the tilt vector's direction is the stick's), the throttle is the collective thrust
  through ``MPC_THR_CURVE`` (``MPC_MANTHR_MIN`` / ``MPC_THR_HOVER`` / ``MPC_THR_MAX``).
- ACRO: the sticks are body rates (``MC_ACRO_R_MAX``, ``MC_ACRO_P_MAX``, ``MC_ACRO_Y_MAX``;
  PX4's expo parameters default to 0, linear), thrust (throttle + 1) / 2.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from sitl_plant.flight_tasks import FlightTask, TaskState, TrajectorySetpoint
from sitl_plant.modes import NavState
from sitl_plant.offboard_setpoints import InnerCommand
from sitl_plant.params import ParamTable
from sitl_plant.pilot import STICK_EXPO, Sticks, expo_deadzone
from sitl_plant.px4.position import G_M_S2
from sitl_plant.quat import Quat, qexp, qmul, qyaw

V2 = tuple[float, float]
SticksAt = Callable[[float], Sticks]  # the pilot's sticks at a vehicle time
TAKEOFF_THROTTLE = 0.3  # PX4 FlightTaskManualAltitude::_checkTakeoff
_EPS = 1.1920929e-07  # FLT_EPSILON, PX4's test for "zero"


def _alpha(dt_s: float, tau_s: float) -> float:
    """PX4 ``AlphaFilter::setParameters(dt, tau)``: the weight of a new sample."""
    return 1.0 if tau_s <= 0.0 else dt_s / (dt_s + tau_s)


def _interpolate(x: float, x_lo: float, x_hi: float, y_lo: float, y_hi: float) -> float:
    """PX4 ``math::interpolate``: linear between the two points, held outside."""
    if x <= x_lo:
        return y_lo
    if x >= x_hi:
        return y_hi
    return y_lo + (x - x_lo) * (y_hi - y_lo) / (x_hi - x_lo)


def _heading_frame(v: V2, yaw_rad: float) -> V2:
    """A (forward, right) stick vector into NED north / east at the heading ``yaw_rad``."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return c * v[0] - s * v[1], s * v[0] + c * v[1]


def _unit_limited(v: V2) -> V2:
    """PX4 ``Sticks::limitStickUnitLengthXY``: a square gimbal's corners onto the circle."""
    n = math.hypot(*v)
    return (v[0] / n, v[1] / n) if n > 1.0 else v


def _setpoint(
    pos: tuple[float, float, float],
    vel: tuple[float, float, float],
    acc: tuple[float, float, float],
    yaw: tuple[float, float],
) -> TrajectorySetpoint:
    """A trajectory setpoint of NED triples and (yaw, yaw rate)."""
    return TrajectorySetpoint(
        pos_ned_m=np.array(pos), vel_ned_m_s=np.array(vel), acc_ned_m_s2=np.array(acc),
        yaw_rad=yaw[0], yaw_rate_rad_s=yaw[1],
    )  # fmt: skip


def _shaped(value: float, params: ParamTable) -> float:
    return expo_deadzone(value, STICK_EXPO, params.get_float("MAN_DEADZONE"))


class StickYaw:
    """PX4 ``StickYaw``: the stick's yaw rate, filtered, and the heading lock."""

    def __init__(self, params: ParamTable) -> None:
        self._params = params
        self.rate_rad_s = 0.0
        self.yaw_sp_rad = math.nan  # NaN: not locked (turning)

    def update(self, stick: float, yaw_rad: float, dt_s: float) -> tuple[float, float]:
        """(yaw setpoint or NaN, yaw-rate setpoint) for the shaped ``stick``."""
        p = self._params
        target = stick * math.radians(p.get_float("MPC_MAN_Y_MAX"))
        self.rate_rad_s += _alpha(dt_s, p.get_float("MPC_MAN_Y_TAU")) * (target - self.rate_rad_s)
        if abs(self.rate_rad_s) > _EPS:
            self.yaw_sp_rad = math.nan
        elif not math.isfinite(self.yaw_sp_rad):
            self.yaw_sp_rad = yaw_rad
        return self.yaw_sp_rad, self.rate_rad_s


class _Vertical:
    """The throttle's climb rate and altitude lock (ALTCTL and POSCTL alike)."""

    def __init__(self, params: ParamTable, s: TaskState) -> None:
        self._params = params
        self.z_lock_m = s.pos_ned_m[2]  # PX4 activate(): locked at the entry altitude
        self.vz_m_s = 0.0
        self._smooth = params.get_int("MPC_POS_MODE") != 0

    def update(self, throttle: float, s: TaskState, dt_s: float) -> tuple[float, float]:
        """(z setpoint or NaN, vz setpoint), NED (m, m/s)."""
        p = self._params
        shaped = _shaped(throttle, p)
        up, down = p.get_float("MPC_Z_VEL_MAX_UP"), p.get_float("MPC_Z_VEL_MAX_DN")
        goal = -shaped * (down if throttle < 0.0 else up)
        h = s.height_above_ground_m
        if math.isfinite(h):  # PX4 _respectGroundSlowdown
            alt2, alt1 = p.get_float("MPC_LAND_ALT2"), p.get_float("MPC_LAND_ALT1")
            limit_dn = _interpolate(h, alt2, alt1, p.get_float("MPC_LAND_SPEED"), down)
            limit_up = _interpolate(h, alt2, alt1, p.get_float("MPC_TKO_SPEED"), up)
            goal = min(max(goal, -limit_up), limit_dn)
        if self._smooth:
            faster_down = goal > self.vz_m_s
            step = p.get_float("MPC_ACC_DOWN_MAX" if faster_down else "MPC_ACC_UP_MAX") * dt_s
            self.vz_m_s = (
                min(goal, self.vz_m_s + step) if faster_down else max(goal, self.vz_m_s - step)
            )
        else:
            self.vz_m_s = goal
        brake = abs(shaped) <= _EPS and abs(self.vz_m_s) <= _EPS
        hold_max = p.get_float("MPC_HOLD_MAX_Z")
        stopped = hold_max < _EPS or abs(s.vel_ned_m_s[2]) < hold_max
        if not brake:
            self.z_lock_m = math.nan
        elif stopped and not math.isfinite(self.z_lock_m):
            self.z_lock_m = s.pos_ned_m[2]
        return self.z_lock_m, self.vz_m_s


class _StickAccelerationXY:
    """PX4 ``StickAccelerationXY`` (MPC_POS_MODE 4): stick -> acceleration with drag."""

    def __init__(self, params: ParamTable, s: TaskState) -> None:
        self._params = params
        self.vel: V2 = (s.vel_ned_m_s[0], s.vel_ned_m_s[1])
        self.acc: V2 = (0.0, 0.0)
        self.pos: V2 | None = None  # the locked position (None: open loop)
        self._boost = 1.0  # the brake boost filter's state

    def _drag(self, coeff: float, stick: V2, dt_s: float) -> V2:
        """Drag on the velocity setpoint, boosted (and square-rooted below 1 m/s) when
        the stick is centred, so that the vehicle stops as briskly as PX4's."""
        v_manual = self._params.get_float("MPC_VEL_MANUAL")
        centred = stick[0] * stick[0] + stick[1] * stick[1] < _EPS
        target = max(2.0, math.sqrt(v_manual)) if centred else 1.0
        self._boost += _alpha(dt_s, 0.8) * (target - self._boost)
        speed = math.hypot(*self.vel)
        root = math.sqrt(speed) if speed < 1.0 else speed  # PX4 math::sqrt_linear
        scale = _interpolate(self._boost, 1.0, 2.0, 0.0, 1.0)
        unit = (self.vel[0] / speed, self.vel[1] / speed) if speed > 0.0 else (0.0, 0.0)
        mixed = [scale * u * root + (1.0 - scale) * v for u, v in zip(unit, self.vel, strict=True)]
        return coeff * self._boost * mixed[0], coeff * self._boost * mixed[1]

    def _jerk_limited(self, acc: V2, dt_s: float) -> V2:
        dx, dy = acc[0] - self.acc[0], acc[1] - self.acc[1]
        n = math.hypot(dx, dy)
        if n <= 0.0:
            return acc
        step = self._params.get_float("MPC_JERK_MAX") * dt_s
        return (
            self.acc[0] + max(-abs(dx / n) * step, min(abs(dx / n) * step, dx)),
            self.acc[1] + max(-abs(dy / n) * step, min(abs(dy / n) * step, dy)),
        )

    def update(self, stick: V2, heading_rad: float, s: TaskState, dt_s: float) -> None:
        p = self._params
        v_sc = p.get_float("MPC_VEL_MANUAL")
        acc_scale = 2.0 * p.get_float("MPC_ACC_HOR")  # drag halves the mean acceleration
        stick_ne = _heading_frame(_unit_limited(stick), heading_rad)
        acc = (stick_ne[0] * acc_scale, stick_ne[1] * acc_scale)
        drag = self._drag(acc_scale / v_sc, stick_ne, dt_s)
        sign_change = any(
            math.copysign(1, a) != math.copysign(1, b) for a, b in zip(self.acc, acc, strict=True)
        )
        slow = self.vel[0] ** 2 + self.vel[1] ** 2 < (drag[0] ** 2 + drag[1] ** 2) * dt_s * dt_s
        if (acc[0] ** 2 + acc[1] ** 2 < _EPS or sign_change) and slow:
            drag, self.vel = (0.0, 0.0), (0.0, 0.0)  # no oscillation about zero
        acc = self._jerk_limited((acc[0] - drag[0], acc[1] - drag[1]), dt_s)
        a_max = math.tan(math.radians(p.get_float("MPC_TILTMAX_AIR"))) * G_M_S2
        n = math.hypot(*acc)
        if n > a_max:
            acc = (acc[0] * a_max / n, acc[1] * a_max / n)
        self.acc = acc
        self.vel = (self.vel[0] + acc[0] * dt_s, self.vel[1] + acc[1] * dt_s)
        moving = self.vel[0] ** 2 + self.vel[1] ** 2 > _EPS
        if not moving and self.pos is None:
            self.pos = (s.pos_ned_m[0], s.pos_ned_m[1])
        elif moving:
            self.pos = None


class ManualAltitudeTask(FlightTask):
    """ALTCTL: throttle -> climb rate (altitude lock when centred), stick -> tilt."""

    def __init__(self, s: TaskState, params: ParamTable, sticks: SticksAt) -> None:
        self._params = params
        self._sticks = sticks
        self._t = s.t_s
        self._vertical = _Vertical(params, s)
        self._yaw = StickYaw(params)
        self.want_takeoff = False

    def _begin(self, s: TaskState) -> tuple[Sticks, float, float, float]:
        """The sticks, the tick's dt, the yaw setpoint (or NaN) and yaw-rate setpoint."""
        dt = max(s.t_s - self._t, 0.0)
        self._t = s.t_s
        sticks = self._sticks(s.t_s)
        self.want_takeoff = sticks.throttle > TAKEOFF_THROTTLE
        yaw_sp, yaw_rate = self._yaw.update(_shaped(sticks.yaw, self._params), s.yaw_rad, dt)
        return sticks, dt, yaw_sp, yaw_rate

    def update(self, s: TaskState) -> TrajectorySetpoint:
        sticks, dt, yaw_sp, yaw_rate = self._begin(s)
        z, vz = self._vertical.update(sticks.throttle, s, dt)
        tilt_max = math.radians(min(max(self._params.get_float("MPC_MAN_TILT_MAX"), 0.0), 89.0))
        a_max = min(max(math.tan(tilt_max), 0.02), 3.0) * G_M_S2
        heading = yaw_sp if math.isfinite(yaw_sp) else s.yaw_rad
        stick = _heading_frame(_unit_limited((sticks.pitch, sticks.roll)), heading)
        return _setpoint(
            (math.nan, math.nan, z),
            (math.nan, math.nan, vz),
            (stick[0] * a_max, stick[1] * a_max, math.nan),
            (yaw_sp, yaw_rate),
        )


class ManualPositionTask(ManualAltitudeTask):
    """POSCTL: as ALTCTL vertically; horizontally by ``MPC_POS_MODE`` (module docstring)."""

    def __init__(self, s: TaskState, params: ParamTable, sticks: SticksAt) -> None:
        super().__init__(s, params, sticks)
        self._accel = _StickAccelerationXY(params, s) if params.get_int("MPC_POS_MODE") else None
        self._pos_lock: V2 | None = (s.pos_ned_m[0], s.pos_ned_m[1])

    def _direct_velocity(self, stick: V2, heading: float, s: TaskState) -> tuple[V2 | None, V2]:
        """MPC_POS_MODE 0: the stick is the velocity setpoint."""
        v = self._params.get_float("MPC_VEL_MANUAL")
        vel = _heading_frame(_unit_limited(stick), heading)
        vel = (vel[0] * v, vel[1] * v)
        hold_max = self._params.get_float("MPC_HOLD_MAX_XY")
        stopped = hold_max < _EPS or math.hypot(s.vel_ned_m_s[0], s.vel_ned_m_s[1]) < hold_max
        if math.hypot(*vel) >= _EPS:
            self._pos_lock = None
        elif stopped and self._pos_lock is None:
            self._pos_lock = (s.pos_ned_m[0], s.pos_ned_m[1])
        return self._pos_lock, vel

    def update(self, s: TaskState) -> TrajectorySetpoint:
        sticks, dt, yaw_sp, yaw_rate = self._begin(s)
        z, vz = self._vertical.update(sticks.throttle, s, dt)
        p = self._params
        stick = (_shaped(sticks.pitch, p), _shaped(sticks.roll, p))
        heading = yaw_sp if math.isfinite(yaw_sp) else s.yaw_rad
        acc: V2 = (math.nan, math.nan)
        if self._accel is None:
            pos, vel = self._direct_velocity(stick, heading, s)
        else:
            self._accel.update(stick, heading, s, dt)
            pos, vel, acc = self._accel.pos, self._accel.vel, self._accel.acc
        px, py = pos if pos is not None else (math.nan, math.nan)
        return _setpoint((px, py, z), (*vel, vz), (*acc, math.nan), (yaw_sp, yaw_rate))


def throttle_curve(throttle: float, params: ParamTable) -> float:
    """PX4 ``MulticopterAttitudeControl::throttle_curve``: stick (-1..1) -> thrust 0..1
    (``MPC_THR_CURVE`` 1: linear; else the hover thrust at centre stick)."""
    lo, hover = params.get_float("MPC_MANTHR_MIN"), params.get_float("MPC_THR_HOVER")
    hi = params.get_float("MPC_THR_MAX")
    if params.get_int("MPC_THR_CURVE") == 1:
        return _interpolate(throttle, -1.0, 1.0, lo, hi)
    if throttle < 0.0:
        return _interpolate(throttle, -1.0, 0.0, lo, hover)
    return _interpolate(throttle, 0.0, 1.0, hover, hi)


class StabilizedControl:
    """STABILIZED / MANUAL: sticks -> attitude and thrust; ACRO: sticks -> body rates."""

    def __init__(self, params: ParamTable, nav: NavState) -> None:
        self._params = params
        self._acro = nav is NavState.ACRO
        self._yaw = StickYaw(params)
        self._tilt: V2 = (0.0, 0.0)  # the filtered (roll, pitch) tilt (rad)

    def command(self, sticks: Sticks, q_wxyz: Quat, dt_s: float) -> InnerCommand:
        p = self._params
        if self._acro:
            rates = (
                sticks.roll * math.radians(p.get_float("MC_ACRO_R_MAX")),
                -sticks.pitch * math.radians(p.get_float("MC_ACRO_P_MAX")),
                sticks.yaw * math.radians(p.get_float("MC_ACRO_Y_MAX")),
            )
            return InnerCommand(
                "rates", rates_frd_rad_s=rates, thrust_norm=(sticks.throttle + 1) / 2
            )
        yaw = qyaw(q_wxyz)
        if sticks.throttle < -0.9 and p.get_int("MC_AIRMODE") != 2:
            self._yaw.yaw_sp_rad = math.nan  # PX4: no yaw error piled up on the ground
        yaw_sp, yaw_rate = self._yaw.update(_shaped(sticks.yaw, p), yaw, dt_s)
        tilt_max = math.radians(p.get_float("MPC_MAN_TILT_MAX"))
        a = _alpha(dt_s, p.get_float("MC_MAN_TILT_TAU"))
        want = (sticks.roll * tilt_max, -sticks.pitch * tilt_max)
        self._tilt = (
            self._tilt[0] + a * (want[0] - self._tilt[0]),
            self._tilt[1] + a * (want[1] - self._tilt[1]),
        )
        n = math.hypot(*self._tilt)
        rx, ry = (
            self._tilt
            if n <= tilt_max
            else (self._tilt[0] * tilt_max / n, self._tilt[1] * tilt_max / n)
        )
        heading = yaw_sp if math.isfinite(yaw_sp) else yaw
        q_sp = qmul((math.cos(heading / 2), 0.0, 0.0, math.sin(heading / 2)), qexp(rx, ry, 0.0))
        thrust = throttle_curve(sticks.throttle, p)
        return InnerCommand("attitude", q_wxyz=q_sp, thrust_norm=thrust, yaw_rate_ff_rad_s=yaw_rate)


def manual_task(
    nav: NavState, ts: TaskState, params: ParamTable, sticks: SticksAt
) -> FlightTask | None:
    """The flight task of a stick-driven, position-controller mode (None for others)."""
    if nav is NavState.POSCTL:
        return ManualPositionTask(ts, params, sticks)
    if nav is NavState.ALTCTL:
        return ManualAltitudeTask(ts, params, sticks)
    return None
