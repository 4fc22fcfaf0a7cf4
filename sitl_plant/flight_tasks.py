"""PX4 flight tasks as setpoint generators for ``px4.position.PositionController``.

Each task turns the vehicle state into a ``TrajectorySetpoint`` (PX4's
``trajectory_setpoint``: position, velocity, acceleration, yaw, yaw rate; NaN = not
controlled) once per outer-loop tick. All NED, SI, pure (time passed in):

- ``HoldTask``: AUTO.LOITER / Hold, and POSCTL with centred sticks: brake at constant
  deceleration (``MPC_ACC_HOR`` horizontally, ``MPC_ACC_UP_MAX`` / ``MPC_ACC_DOWN_MAX``
  vertically) from the entry velocity, then hold the stopping point (or a given target,
  e.g. the takeoff waypoint, as PX4's navigator does after a takeoff).
- ``AltitudeHoldTask``: ALTCTL with centred sticks: hold the altitude, level attitude
  (no horizontal position control; it drifts with the wind, as PX4's altitude mode).
- ``TakeoffTask``: AUTO.TAKEOFF: climb over the start position to the target altitude at
  ``MPC_TKO_SPEED`` (PX4's ``speed_up`` constraint); ``done`` once within
  ``NAV_MC_ALT_RAD`` of it (PX4 then switches to AUTO.LOITER, still holding the target).
- ``LandTask``: AUTO.LAND: hold the horizontal position, descend at ``MPC_Z_V_AUTO_DN``
  above ``MPC_LAND_ALT1``, blending to ``MPC_LAND_SPEED`` at ``MPC_LAND_ALT2``, and
  ``MPC_LAND_CRWL`` below ``MPC_LAND_ALT3`` (distance to ground, as PX4 with a distance
  sensor); the descent rate changes at most at ``MPC_ACC_DOWN_MAX`` / ``MPC_ACC_UP_MAX``.
- ``ReturnTask``: AUTO.RTL: fly to home at the current altitude (trapezoidal profile,
  ``MPC_XY_CRUISE``, ``MPC_ACC_HOR``), then land as ``LandTask``. PX4's return altitude
  and cone logic are not modelled.

``TakeoffHandling`` is PX4's ``TakeoffHandling`` of mc_pos_control (spool-up, ramp-up of
the climb-rate limit from the zero-thrust value over ``MPC_TKO_RAMP_T``, flight) and
applies to every position-controlled mode, OFFBOARD included.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sitl_plant.modes import NavState
from sitl_plant.params import ParamTable
from sitl_plant.px4.position import G_M_S2

Vec = NDArray[np.float64]
NAN3 = (math.nan, math.nan, math.nan)

TAKEOFF_TRIGGER_ALT_M = 0.2  # a position setpoint this far above asks for a takeoff (PX4)
TAKEOFF_TRIGGER_SPEED_M_S = 0.3  # ... or an upward velocity/acceleration setpoint above this
RETURN_ARRIVED_M = 1.0  # RTL: start descending within this of home (horizontally)


def _vec(value: ArrayLike) -> Vec:
    array = np.array(value, dtype=float).reshape(3)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class TrajectorySetpoint:
    """PX4 ``trajectory_setpoint``: NED, SI, NaN = not controlled.

    ``speed_up_max_m_s``: climb-rate limit the task imposes (PX4's
    ``vehicle_constraints.speed_up``); NaN = the controller's own ``MPC_Z_VEL_MAX_UP``.
    """

    pos_ned_m: Vec = field(default_factory=lambda: _vec(NAN3))
    vel_ned_m_s: Vec = field(default_factory=lambda: _vec(NAN3))
    acc_ned_m_s2: Vec = field(default_factory=lambda: _vec(NAN3))
    yaw_rad: float = math.nan
    yaw_rate_rad_s: float = math.nan
    speed_up_max_m_s: float = math.nan

    def __post_init__(self) -> None:
        object.__setattr__(self, "pos_ned_m", _vec(self.pos_ned_m))
        object.__setattr__(self, "vel_ned_m_s", _vec(self.vel_ned_m_s))
        object.__setattr__(self, "acc_ned_m_s2", _vec(self.acc_ned_m_s2))


@dataclass(frozen=True)
class TaskState:
    """What a task reads each tick (true state)."""

    t_s: float
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    yaw_rad: float
    height_above_ground_m: float


class FlightTask:
    """Base class: ``update`` once per tick; ``done`` when the task's goal is met;
    ``landing`` while it descends to land (EXTENDED_SYS_STATE LANDING)."""

    done: bool = False
    landing: bool = False

    def update(self, s: TaskState) -> TrajectorySetpoint:  # pragma: no cover - interface
        raise NotImplementedError


def _brake(speed: float, decel: float, tau_s: float) -> tuple[float, float]:
    """Distance and speed ``tau_s`` after starting to brake from ``speed`` at ``decel``."""
    if speed <= 0.0 or decel <= 0.0:
        return 0.0, 0.0
    t_stop = speed / decel
    if tau_s >= t_stop:
        return speed * speed / (2.0 * decel), 0.0
    return speed * tau_s - 0.5 * decel * tau_s * tau_s, speed - decel * tau_s


def _stop_time(speed: float, decel: float) -> float:
    """When ``_brake`` reaches its end state: ``-inf`` if it starts there."""
    return speed / decel if speed > 0.0 and decel > 0.0 else -math.inf


class HoldTask(FlightTask):
    """Brake to a stop, then hold that point (or hold ``target_ned_m`` when given)."""

    def __init__(
        self,
        s: TaskState,
        params: ParamTable,
        target_ned_m: ArrayLike | None = None,
        yaw_rad: float | None = None,
    ) -> None:
        self._t0 = s.t_s
        self._p0 = np.array(s.pos_ned_m, dtype=float)
        self._yaw = s.yaw_rad if yaw_rad is None else float(yaw_rad)
        self._target = None if target_ned_m is None else np.array(target_ned_m, dtype=float)
        v = np.array(s.vel_ned_m_s, dtype=float)
        speed_xy = math.hypot(v[0], v[1])
        self._dir_xy = v[:2] / speed_xy if speed_xy > 1e-6 else np.zeros(2)
        self._speed_xy = speed_xy
        self._vz = float(v[2])
        self._acc_xy = params.get_float("MPC_ACC_HOR")
        # moving down is stopped by accelerating up, and the other way round
        self._acc_z = params.get_float("MPC_ACC_UP_MAX" if v[2] > 0 else "MPC_ACC_DOWN_MAX")
        # from this time on (s) both brakes have stopped and the setpoint no longer changes
        self._t_stopped = max(
            _stop_time(self._speed_xy, self._acc_xy), _stop_time(abs(self._vz), self._acc_z)
        )
        self._held: TrajectorySetpoint | None = None

    @property
    def target_ned_m(self) -> Vec:
        """The point held once stopped."""
        if self._target is not None:
            return self._target.copy()
        d_xy, _ = _brake(self._speed_xy, self._acc_xy, math.inf)
        d_z, _ = _brake(abs(self._vz), self._acc_z, math.inf)
        p = self._p0.copy()
        p[:2] += self._dir_xy * d_xy
        p[2] += math.copysign(d_z, self._vz)
        return p

    def update(self, s: TaskState) -> TrajectorySetpoint:
        if self._held is not None:
            return self._held  # read-only, so it can be handed out again
        if self._target is not None:
            self._held = TrajectorySetpoint(pos_ned_m=self._target, yaw_rad=self._yaw)
            return self._held
        tau = s.t_s - self._t0
        d_xy, v_xy = _brake(self._speed_xy, self._acc_xy, tau)
        d_z, v_z = _brake(abs(self._vz), self._acc_z, tau)
        pos = self._p0.copy()
        pos[:2] += self._dir_xy * d_xy
        pos[2] += math.copysign(d_z, self._vz)
        vel = np.array([*(self._dir_xy * v_xy), math.copysign(v_z, self._vz)])
        # decelerate as feed-forward while braking, so that the stop is not overshot
        a_xy = self._acc_xy if v_xy > 0.0 else 0.0
        a_z = self._acc_z if v_z > 0.0 else 0.0
        acc = np.array([*(-self._dir_xy * a_xy), -math.copysign(a_z, self._vz)])
        sp = TrajectorySetpoint(pos_ned_m=pos, vel_ned_m_s=vel, acc_ned_m_s2=acc, yaw_rad=self._yaw)
        if tau >= self._t_stopped:
            self._held = sp
        return sp


class AltitudeHoldTask(FlightTask):
    """ALTCTL with centred sticks: hold altitude (braking vertically first), level."""

    def __init__(self, s: TaskState, params: ParamTable) -> None:
        self._hold = HoldTask(s, params)
        self._yaw = s.yaw_rad

    def update(self, s: TaskState) -> TrajectorySetpoint:
        held = self._hold.update(s)
        pos = np.array([math.nan, math.nan, held.pos_ned_m[2]])
        vel = np.array([math.nan, math.nan, held.vel_ned_m_s[2]])
        return TrajectorySetpoint(
            pos_ned_m=pos,
            vel_ned_m_s=vel,
            acc_ned_m_s2=np.array([0.0, 0.0, math.nan]),
            yaw_rad=self._yaw,
        )


class TakeoffTask(FlightTask):
    """Climb over the start position to ``target_z_ned_m`` at ``MPC_TKO_SPEED``."""

    def __init__(self, s: TaskState, params: ParamTable, target_z_ned_m: float) -> None:
        self._params = params
        self.target_ned_m = np.array([s.pos_ned_m[0], s.pos_ned_m[1], float(target_z_ned_m)])
        self._yaw = s.yaw_rad

    def update(self, s: TaskState) -> TrajectorySetpoint:
        p = self._params
        if s.pos_ned_m[2] - self.target_ned_m[2] < p.get_float("NAV_MC_ALT_RAD"):
            self.done = True
        return TrajectorySetpoint(
            pos_ned_m=self.target_ned_m,
            yaw_rad=self._yaw,
            speed_up_max_m_s=p.get_float("MPC_TKO_SPEED"),
        )


def land_speed_m_s(height_m: float, params: ParamTable) -> float:
    """PX4's automatic landing descent rate (m/s, down) at ``height_m`` above ground."""
    alt1 = params.get_float("MPC_LAND_ALT1")
    alt2 = params.get_float("MPC_LAND_ALT2")
    fast = params.get_float("MPC_Z_V_AUTO_DN")
    slow = params.get_float("MPC_LAND_SPEED")
    if height_m >= alt1 or alt1 <= alt2:
        speed = fast if height_m >= alt1 else slow
    elif height_m <= alt2:
        speed = slow
    else:
        speed = slow + (fast - slow) * (height_m - alt2) / (alt1 - alt2)
    if height_m < params.get_float("MPC_LAND_ALT3"):
        speed = min(speed, params.get_float("MPC_LAND_CRWL"))
    return speed


class _Descent:
    """The landing descent rate, slewed at the vertical acceleration limits."""

    def __init__(self, params: ParamTable, vz0_m_s: float, t0_s: float) -> None:
        self._params = params
        self._vz = float(vz0_m_s)
        self._t = t0_s

    def update(self, t_s: float, height_m: float) -> float:
        dt = max(t_s - self._t, 0.0)
        self._t = t_s
        goal = land_speed_m_s(height_m, self._params)
        faster = goal > self._vz
        limit = self._params.get_float("MPC_ACC_DOWN_MAX" if faster else "MPC_ACC_UP_MAX")
        step = limit * dt
        self._vz = min(goal, self._vz + step) if faster else max(goal, self._vz - step)
        return self._vz


class LandTask(FlightTask):
    """Hold the horizontal position (after braking) and descend to the ground."""

    landing = True

    def __init__(self, s: TaskState, params: ParamTable, xy_ned_m: ArrayLike | None = None):
        self._hold = HoldTask(s, params)
        self._xy = None if xy_ned_m is None else np.array(xy_ned_m, dtype=float).reshape(2)
        self._descent = _Descent(params, s.vel_ned_m_s[2], s.t_s)
        self._yaw = s.yaw_rad

    def update(self, s: TaskState) -> TrajectorySetpoint:
        held = self._hold.update(s)
        vz = self._descent.update(s.t_s, s.height_above_ground_m)
        if self._xy is not None:
            pos = np.array([self._xy[0], self._xy[1], math.nan])
            vel = np.array([math.nan, math.nan, vz])
        else:
            pos = np.array([held.pos_ned_m[0], held.pos_ned_m[1], math.nan])
            vel = np.array([held.vel_ned_m_s[0], held.vel_ned_m_s[1], vz])
        return TrajectorySetpoint(pos_ned_m=pos, vel_ned_m_s=vel, yaw_rad=self._yaw)


def leg_profile(
    dist_m: float, v_max_m_s: float, acc_m_s2: float, tau_s: float, v0_m_s: float = 0.0
) -> tuple[float, float, float]:
    """Distance, speed and acceleration along a straight leg of ``dist_m`` ``tau_s`` after
    its start: from ``v0_m_s`` to ``v_max_m_s`` (or as fast as the leg allows) and down to
    a stop at its end, at ``acc_m_s2`` (trapezoidal). A start too fast to stop in the leg
    brakes harder, so that the setpoint never passes the leg's end."""
    v0 = max(float(v0_m_s), 0.0)
    if dist_m <= 0.0 or acc_m_s2 <= 0.0 or v_max_m_s <= 0.0:
        return max(dist_m, 0.0), 0.0, 0.0
    acc = acc_m_s2
    if v0 * v0 / (2.0 * acc) >= dist_m:  # cannot stop in time at acc: brake at once
        dec = v0 * v0 / (2.0 * dist_m)
        t_stop = v0 / dec
        if tau_s >= t_stop:
            return dist_m, 0.0, 0.0
        return min(v0 * tau_s - 0.5 * dec * tau_s * tau_s, dist_m), v0 - dec * tau_s, -dec
    if v0 > v_max_m_s:
        v_peak = v_max_m_s  # slow down to the cruise speed first
    else:
        v_peak = min(v_max_m_s, math.sqrt(acc * dist_m + 0.5 * v0 * v0))
    a1 = acc if v_peak >= v0 else -acc
    t1 = abs(v_peak - v0) / acc
    d1 = (v0 + v_peak) * 0.5 * t1
    d3 = v_peak * v_peak / (2.0 * acc)
    t2 = max(dist_m - d1 - d3, 0.0) / v_peak
    if tau_s <= t1:
        return v0 * tau_s + 0.5 * a1 * tau_s * tau_s, v0 + a1 * tau_s, a1
    if tau_s <= t1 + t2:
        return d1 + v_peak * (tau_s - t1), v_peak, 0.0
    tau_dec = tau_s - t1 - t2
    if tau_dec >= v_peak / acc:
        return dist_m, 0.0, 0.0
    d = d1 + v_peak * t2 + v_peak * tau_dec - 0.5 * acc * tau_dec * tau_dec
    return min(d, dist_m), v_peak - acc * tau_dec, -acc


class ReturnTask(FlightTask):
    """Return home at the current altitude, then land there."""

    def __init__(self, s: TaskState, params: ParamTable, home_ned_m: ArrayLike) -> None:
        self._params = params
        self._t0 = s.t_s
        home = np.array(home_ned_m, dtype=float).reshape(3)
        self._home_xy = home[:2]
        self._start = np.array(s.pos_ned_m, dtype=float)
        delta = self._home_xy - self._start[:2]
        self._dist = float(np.linalg.norm(delta))
        self._dir = delta / self._dist if self._dist > 1e-6 else np.zeros(2)
        self._yaw = s.yaw_rad
        self._land: LandTask | None = None
        if self._dist < RETURN_ARRIVED_M:
            self._start_landing(s)

    def _start_landing(self, s: TaskState) -> None:
        self._land = LandTask(s, self._params, xy_ned_m=self._home_xy)
        self.landing = True

    def update(self, s: TaskState) -> TrajectorySetpoint:
        if self._land is None:
            p = self._params
            d, v, a = leg_profile(
                self._dist, p.get_float("MPC_XY_CRUISE"), p.get_float("MPC_ACC_HOR"),
                s.t_s - self._t0,
            )  # fmt: skip
            near = math.hypot(s.pos_ned_m[0] - self._home_xy[0], s.pos_ned_m[1] - self._home_xy[1])
            if d >= self._dist and near < RETURN_ARRIVED_M:
                self._start_landing(s)
            else:
                pos = np.array([*(self._start[:2] + self._dir * d), self._start[2]])
                vel = np.array([*(self._dir * v), 0.0])
                acc = np.array([*(self._dir * a), math.nan])
                return TrajectorySetpoint(
                    pos_ned_m=pos, vel_ned_m_s=vel, acc_ned_m_s2=acc, yaw_rad=self._yaw
                )
        assert self._land is not None
        return self._land.update(s)


# ---------------------------------------------------------------------------------------
# Takeoff handling (mc_pos_control TakeoffHandling)
# ---------------------------------------------------------------------------------------


def task_for_nav_state(
    nav: NavState,
    ts: TaskState,
    params: ParamTable,
    previous: FlightTask | None,
    takeoff_target_ned_z_m: float | None,
    home_ned_m: tuple[float, float, float],
) -> FlightTask | None:
    """The flight task a new mode starts (PX4's FlightModeManager), from the state ``ts``;
    None in OFFBOARD and TERMINATION. After a finished takeoff, Hold keeps the takeoff
    waypoint; a takeoff without a commanded target climbs MIS_TAKEOFF_ALT above home."""
    if nav is NavState.AUTO_LOITER or nav is NavState.POSCTL:
        if isinstance(previous, TakeoffTask) and previous.done and nav is NavState.AUTO_LOITER:
            return HoldTask(ts, params, target_ned_m=previous.target_ned_m)
        return HoldTask(ts, params)
    if nav is NavState.ALTCTL:
        return AltitudeHoldTask(ts, params)
    if nav is NavState.AUTO_TAKEOFF:
        target = takeoff_target_ned_z_m
        if target is None:
            target = home_ned_m[2] - params.get_float("MIS_TAKEOFF_ALT")
        return TakeoffTask(ts, params, target)
    if nav is NavState.AUTO_LAND:
        return LandTask(ts, params)
    if nav is NavState.AUTO_RTL:
        return ReturnTask(ts, params, home_ned_m)
    return None


class TakeoffState(IntEnum):
    """PX4 ``takeoff_status`` states."""

    DISARMED = 1
    SPOOLUP = 2
    READY_FOR_TAKEOFF = 3
    RAMPUP = 4
    FLIGHT = 5


def wants_takeoff(sp: TrajectorySetpoint, pos_ned_m: ArrayLike) -> bool:
    """PX4 ``FlightTask::_checkTakeoff``: a setpoint asks to leave the ground."""
    if isinstance(pos_ned_m, tuple):  # the vehicle's own float tuple
        z = float(pos_ned_m[2])
    else:
        z = float(np.asarray(pos_ned_m, dtype=float)[2])
    pz, vz, az = float(sp.pos_ned_m[2]), float(sp.vel_ned_m_s[2]), float(sp.acc_ned_m_s2[2])
    return (
        (math.isfinite(pz) and pz < z - TAKEOFF_TRIGGER_ALT_M)
        or (math.isfinite(vz) and vz < -TAKEOFF_TRIGGER_SPEED_M_S)
        or (math.isfinite(az) and az < -TAKEOFF_TRIGGER_SPEED_M_S)
    )


class TakeoffHandling:
    """Spool-up after arming (``COM_SPOOLUP_TIME``), then, on a takeoff request, ramp the
    climb-rate limit from ``-g / MPC_Z_VEL_P_ACC`` (zero thrust) to the desired climb
    rate over ``MPC_TKO_RAMP_T``; ``FLIGHT`` until landed again. Before ``RAMPUP`` and
    while flying with ground contact the vehicle must idle (``idle``)."""

    def __init__(self, params: ParamTable) -> None:
        self._params = params
        self.state = TakeoffState.DISARMED
        self._armed_t_s = 0.0
        self._progress = 0.0
        self._t_s = 0.0

    def update(self, t_s: float, armed: bool, landed: bool, want_takeoff: bool) -> TakeoffState:
        dt = max(t_s - self._t_s, 0.0)
        self._t_s = t_s
        p = self._params
        if not armed:
            self.state = TakeoffState.DISARMED
            return self.state
        if self.state is TakeoffState.DISARMED:
            self.state = TakeoffState.SPOOLUP
            self._armed_t_s = t_s
        if self.state in (TakeoffState.SPOOLUP, TakeoffState.READY_FOR_TAKEOFF) and not landed:
            self.state = TakeoffState.FLIGHT  # armed in the air (forced): no takeoff to do
        spooled = t_s - self._armed_t_s >= p.get_float("COM_SPOOLUP_TIME") - 1e-9
        if self.state is TakeoffState.SPOOLUP and spooled:
            self.state = TakeoffState.READY_FOR_TAKEOFF
        if self.state is TakeoffState.READY_FOR_TAKEOFF and want_takeoff:
            self.state = TakeoffState.RAMPUP
            self._progress = 0.0
            return self.state
        if self.state is TakeoffState.RAMPUP:
            ramp_t = p.get_float("MPC_TKO_RAMP_T")
            self._progress = 1.0 if ramp_t <= dt else self._progress + dt / ramp_t
            if self._progress >= 1.0:
                self.state = TakeoffState.FLIGHT
        elif self.state is TakeoffState.FLIGHT and landed:
            self.state = TakeoffState.READY_FOR_TAKEOFF
        return self.state

    def speed_up_limit(self, desired_m_s: float) -> float:
        """Climb-rate limit (m/s, up > 0) now: the ramp during RAMPUP, else ``desired``."""
        if self.state is not TakeoffState.RAMPUP:
            return desired_m_s
        vz_init = -G_M_S2 / self._params.get_float("MPC_Z_VEL_P_ACC")
        return vz_init + min(self._progress, 1.0) * (desired_m_s - vz_init)

    @property
    def not_taken_off(self) -> bool:
        return self.state < TakeoffState.RAMPUP


def limit_climb(
    sp: TrajectorySetpoint,
    pos_ned_m: ArrayLike,
    speed_up_m_s: float,
    z_p_gain: float,
    rampup: bool,
) -> tuple[Vec, Vec, Vec]:
    """Position, velocity, acceleration setpoints with the vertical climb rate limited
    to ``speed_up_m_s`` (m/s up). A vertical position setpoint becomes the velocity the
    position P loop (``z_p_gain``, PX4 ``MPC_Z_P``) would command, then clamped; the
    controller then runs velocity control vertically. During the ramp-up the vertical
    acceleration feed-forward is dropped (PX4)."""
    pos = np.array(sp.pos_ned_m, dtype=float)
    vel = np.array(sp.vel_ned_m_s, dtype=float)
    acc = np.array(sp.acc_ned_m_s2, dtype=float)
    z = float(np.asarray(pos_ned_m, dtype=float)[2])
    if math.isfinite(pos[2]):
        ff = vel[2] if math.isfinite(vel[2]) else 0.0
        vel[2] = z_p_gain * (pos[2] - z) + ff
        pos[2] = math.nan
    if math.isfinite(vel[2]):
        vel[2] = max(vel[2], -speed_up_m_s)
        if rampup:
            acc[2] = math.nan
    return pos, vel, acc
