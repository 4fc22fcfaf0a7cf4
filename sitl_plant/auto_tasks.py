"""The flight tasks of the navigator's modes (``sitl_plant.navigator``), as setpoint
generators for ``px4.position.PositionController`` like ``sitl_plant.flight_tasks``':

- ``GotoTask``: fly a straight 3-D leg to a target and hold it (a mission waypoint, a
  DO_REPOSITION). Along the leg a trapezoidal speed profile (``flight_tasks.leg_profile``)
  limited by the cruise speed horizontally (``MPC_XY_CRUISE`` or DO_CHANGE_SPEED's) and
  ``MPC_Z_V_AUTO_UP`` / ``MPC_Z_V_AUTO_DN`` vertically, at ``MPC_ACC_HOR``; a leg that
  starts while moving (the next waypoint taken inside the acceptance radius) starts at
  the setpoint's speed along it, so that the vehicle turns without stopping, as PX4's
  auto task cuts a corner. PX4's jerk-limited smoothing is not modelled.
  Heading (``MPC_YAW_MODE`` 0): towards the target while it is more than
  ``YAW_TOWARDS_MIN_M`` away horizontally, or a given yaw, or towards a region of
  interest; slewed at ``MPC_YAWRAUTO_MAX``.
- ``OrbitTask``: MAV_CMD_DO_ORBIT (PX4's FlightTaskOrbit): approach the circle, then
  circle its centre at the tangential speed (clockwise for a positive radius), the
  speed limited so that the centripetal acceleration stays within 2 m/s^2, the nose to
  the centre.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike

from sitl_plant.flight_tasks import FlightTask, TaskState, TrajectorySetpoint, Vec, leg_profile
from sitl_plant.params import ParamTable

YAW_TOWARDS_MIN_M = 2.0  # closer than this the heading stays (PX4 does not spin at a point)
ROI_MIN_M = 0.1  # a region of interest closer than this horizontally keeps the heading
ORBIT_ACC_MAX_M_S2 = 2.0  # FlightTaskOrbit's centripetal acceleration limit
ORBIT_RADIUS_MIN_M = 1.0
ORBIT_ON_CIRCLE_M = 2.0  # FlightTaskOrbit's horizontal acceptance radius
ORBIT_DEFAULT_SPEED_M_S = 1.0

YawGoal = Callable[[TaskState], float]  # the heading wanted now (NaN: keep)


def wrap_pi(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


class _YawSlew:
    """The heading setpoint, moving to the goal at ``MPC_YAWRAUTO_MAX``."""

    def __init__(self, params: ParamTable, yaw0_rad: float, t0_s: float) -> None:
        self._rate = math.radians(params.get_float("MPC_YAWRAUTO_MAX"))
        self.yaw_rad = yaw0_rad
        self._t = t0_s

    def update(self, t_s: float, goal_rad: float) -> float:
        dt = max(t_s - self._t, 0.0)
        self._t = t_s
        if math.isfinite(goal_rad):
            err = wrap_pi(goal_rad - self.yaw_rad)
            step = self._rate * dt
            self.yaw_rad = wrap_pi(self.yaw_rad + max(-step, min(step, err)))
        return self.yaw_rad


class GotoTask(FlightTask):
    """Fly from ``start_ned_m`` (default: where the vehicle is) to ``target_ned_m`` and
    hold it. ``v0_ned_m_s``: the setpoint's velocity at the start (its part along the
    leg is kept); ``cruise_m_s``: the horizontal speed (<= 0: ``MPC_XY_CRUISE``);
    ``yaw_goal``: the heading wanted (None: towards the target)."""

    def __init__(
        self,
        s: TaskState,
        params: ParamTable,
        target_ned_m: ArrayLike,
        *,
        start_ned_m: ArrayLike | None = None,
        v0_ned_m_s: ArrayLike | None = None,
        cruise_m_s: float = -1.0,
        yaw_goal: YawGoal | None = None,
    ) -> None:
        self.target_ned_m = np.array(target_ned_m, dtype=float).reshape(3)
        self._start = np.array(s.pos_ned_m if start_ned_m is None else start_ned_m, dtype=float)
        self._t0 = s.t_s
        delta = self.target_ned_m - self._start
        self._dist = float(np.linalg.norm(delta))
        self._dir = delta / self._dist if self._dist > 1e-6 else np.zeros(3)
        cruise = cruise_m_s if cruise_m_s > 0.0 else params.get_float("MPC_XY_CRUISE")
        cruise = min(cruise, params.get_float("MPC_XY_VEL_MAX"))
        up = self._dir[2] < 0.0
        vz_max = params.get_float("MPC_Z_V_AUTO_UP" if up else "MPC_Z_V_AUTO_DN")
        acc_z = params.get_float("MPC_ACC_UP_MAX" if up else "MPC_ACC_DOWN_MAX")
        xy, z = math.hypot(self._dir[0], self._dir[1]), abs(self._dir[2])
        self._v_max = min(
            cruise / xy if xy > 1e-6 else math.inf, vz_max / z if z > 1e-6 else math.inf
        )
        acc_hor = params.get_float("MPC_ACC_HOR")
        self._acc = min(
            acc_hor / xy if xy > 1e-6 else math.inf, acc_z / z if z > 1e-6 else math.inf
        )
        v0 = 0.0 if v0_ned_m_s is None else float(np.dot(np.asarray(v0_ned_m_s, float), self._dir))
        self._v0 = v0 if math.isfinite(v0) else 0.0
        self._yaw_goal = yaw_goal
        self._yaw = _YawSlew(params, s.yaw_rad, s.t_s)
        self._last = TrajectorySetpoint(pos_ned_m=self._start, yaw_rad=s.yaw_rad)

    @property
    def setpoint(self) -> TrajectorySetpoint:
        """The last setpoint handed out (where the next leg starts)."""
        return self._last

    def _heading_goal(self, s: TaskState) -> float:
        if self._yaw_goal is not None:
            return self._yaw_goal(s)
        return heading_to(self.target_ned_m, s, YAW_TOWARDS_MIN_M)

    def update(self, s: TaskState) -> TrajectorySetpoint:
        d, v, a = leg_profile(self._dist, self._v_max, self._acc, s.t_s - self._t0, self._v0)
        self.done = d >= self._dist
        yaw = self._yaw.update(s.t_s, self._heading_goal(s))
        if self.done:
            sp = TrajectorySetpoint(pos_ned_m=self.target_ned_m, yaw_rad=yaw)
        else:
            sp = TrajectorySetpoint(
                pos_ned_m=self._start + self._dir * d,
                vel_ned_m_s=self._dir * v,
                acc_ned_m_s2=self._dir * a,
                yaw_rad=yaw,
            )
        self._last = sp
        return sp


def heading_to(point_ned_m: ArrayLike, s: TaskState, min_m: float) -> float:
    """The heading from the vehicle to ``point_ned_m``; NaN (keep) within ``min_m``."""
    p = np.asarray(point_ned_m, dtype=float)
    dn, de = p[0] - s.pos_ned_m[0], p[1] - s.pos_ned_m[1]
    return math.atan2(de, dn) if math.hypot(dn, de) > min_m else math.nan


def toward_point(point_ned_m: ArrayLike) -> YawGoal:
    """A heading goal: the nose towards ``point_ned_m``."""
    p = np.array(point_ned_m, dtype=float).reshape(3)
    return lambda s: heading_to(p, s, ROI_MIN_M)


def fixed_heading(yaw_rad: float) -> YawGoal:
    return lambda s: yaw_rad


class OrbitTask(FlightTask):
    """Circle ``centre_ned_m`` (its altitude is the orbit's) at ``radius_m`` (> 0:
    clockwise seen from above) and ``speed_m_s`` tangential."""

    def __init__(
        self,
        s: TaskState,
        params: ParamTable,
        centre_ned_m: ArrayLike,
        radius_m: float,
        speed_m_s: float,
    ) -> None:
        self._params = params
        self.centre_ned_m = np.array(centre_ned_m, dtype=float).reshape(3)
        r_max = params.get_float("MC_ORBIT_RAD_MAX")
        self.radius_m = min(max(abs(radius_m), ORBIT_RADIUS_MIN_M), r_max)
        self.clockwise = radius_m > 0.0
        speed = abs(speed_m_s) if math.isfinite(speed_m_s) else ORBIT_DEFAULT_SPEED_M_S
        speed = min(speed, params.get_float("MPC_XY_VEL_MAX"))
        self.speed_m_s = min(speed, math.sqrt(ORBIT_ACC_MAX_M_S2 * self.radius_m))
        self._approach: GotoTask | None = None
        self._circle_t0 = s.t_s
        self._angle0 = 0.0
        self._start_approach(s)

    def _angle_of(self, pos: ArrayLike) -> float:
        p = np.asarray(pos, dtype=float)
        return math.atan2(p[1] - self.centre_ned_m[1], p[0] - self.centre_ned_m[0])

    def _start_approach(self, s: TaskState) -> None:
        angle = self._angle_of(s.pos_ned_m)
        on_circle = self.centre_ned_m + self.radius_m * np.array(
            [math.cos(angle), math.sin(angle), 0.0]
        )
        away = math.hypot(s.pos_ned_m[0] - on_circle[0], s.pos_ned_m[1] - on_circle[1])
        if away > ORBIT_ON_CIRCLE_M or abs(s.pos_ned_m[2] - self.centre_ned_m[2]) > 1.0:
            self._approach = GotoTask(
                s, self._params, on_circle, yaw_goal=toward_point(self.centre_ned_m)
            )
        else:
            self._begin_circle(s)

    def _begin_circle(self, s: TaskState) -> None:
        self._approach = None
        self._circle_t0 = s.t_s
        self._angle0 = self._angle_of(s.pos_ned_m)

    def update(self, s: TaskState) -> TrajectorySetpoint:
        if self._approach is not None:
            sp = self._approach.update(s)
            if not self._approach.done:
                return sp
            self._begin_circle(s)
        sign = 1.0 if self.clockwise else -1.0
        omega = sign * self.speed_m_s / self.radius_m
        angle = self._angle0 + omega * (s.t_s - self._circle_t0)
        radial = np.array([math.cos(angle), math.sin(angle), 0.0])
        tangent = np.array([-math.sin(angle), math.cos(angle), 0.0]) * sign
        pos: Vec = self.centre_ned_m + self.radius_m * radial
        return TrajectorySetpoint(
            pos_ned_m=pos,
            vel_ned_m_s=tangent * self.speed_m_s,
            acc_ned_m_s2=-radial * self.speed_m_s**2 / self.radius_m,
            yaw_rad=wrap_pi(angle + math.pi),  # nose to the centre
            yaw_rate_rad_s=omega,
        )
