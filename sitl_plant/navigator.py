"""PX4's navigator for the SITL vehicle: AUTO.MISSION, DO_REPOSITION, DO_ORBIT and the
fence list's geofence. Pure (the time comes in the task state); the vehicle builds the
tasks through ``Navigator.task_for`` and the wire talks to ``Navigator.store``.

What it mirrors (PX4 v1.18's navigator, ``mission_block.cpp``, ``mission.cpp``):

- an item is reached within its acceptance radius horizontally (a waypoint's param2 when
  > 0, else ``NAV_ACC_RAD``, 10 m) and ``NAV_MC_ALT_RAD`` vertically, then after its
  hold time (waypoint param1, LOITER_TIME param1); the next leg starts at once, so a
  quadcopter cuts the corner inside the radius. LOITER_UNLIM is never left;
- started on the ground, the mission first climbs vertically over the current position
  (PX4's "Climb to ... above home") to the first item's altitude (at least
  ``MIS_TAKEOFF_ALT``); a NAV_TAKEOFF item climbs to its own altitude, and in the air it
  is a waypoint;
- NAV_LAND flies to the item's position at the current altitude, then lands there; it
  is reached when landed ("Mission finished, landed"; the land detector disarms);
  NAV_RETURN_TO_LAUNCH switches to AUTO.RTL; DO_CHANGE_SPEED (param2 > 0) sets the
  cruise speed; DO_SET_ROI_LOCATION / DO_SET_ROI_NONE set / end the region of
  interest; the other DO_* items are done at once (no camera, no gimbal). DO_JUMP is
  not flown (done at once);
- the end of the mission holds the last setpoint ("Mission finished, loitering");
- a mission paused (another mode) resumes at its current item when AUTO.MISSION comes
  back, from where the vehicle is. A finished mission stays finished (holding), but
  starts again from its first item when it comes back after a disarm in another mode
  (PX4's ``checkMissionRestart``: e.g. after its RTL item landed), after an item is set
  current (MISSION_SET_CURRENT, MISSION_START's param1), or after a new upload;
- a region of interest (the DO_SET_ROI_LOCATION item or command) turns the nose
  towards it on the legs (not on take-off or landing), as PX4 (``MIS_MNT_YAW_CTL`` 0);
  reset by a new mission or a restart;
- MISSION_ITEM_REACHED for each item done (``pop_reached``), MISSION_CURRENT's state.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numpy.typing import ArrayLike
from pymavlink.dialects.v20 import common as ml

from sitl_plant.auto_tasks import (
    ROI_MIN_M,
    YAW_TOWARDS_MIN_M,
    GotoTask,
    OrbitTask,
    YawGoal,
    fixed_heading,
    heading_to,
)
from sitl_plant.flight_tasks import (
    RETURN_ARRIVED_M,
    TAKEOFF_TRIGGER_ALT_M,
    FlightTask,
    HoldTask,
    LandTask,
    TakeoffTask,
    TaskState,
    TrajectorySetpoint,
)
from sitl_plant.mission_items import (
    MissionItem,
    MissionStore,
    MissionType,
    fence_shapes,
    inside_fence,
)
from sitl_plant.modes import NavState, Severity
from sitl_plant.params import ParamTable

Vec = np.ndarray


class MissionState(IntEnum):
    """MISSION_STATE (MISSION_CURRENT.mission_state)."""

    UNKNOWN = 0
    NO_MISSION = 1
    NOT_STARTED = 2
    ACTIVE = 3
    PAUSED = 4
    COMPLETE = 5


class MissionMode(IntEnum):
    """MISSION_CURRENT.mission_mode."""

    UNKNOWN = 0
    ACTIVE = 1
    SUSPENDED = 2


FLOWN = frozenset(
    {
        ml.MAV_CMD_NAV_WAYPOINT,
        ml.MAV_CMD_NAV_LOITER_UNLIM,
        ml.MAV_CMD_NAV_LOITER_TIME,
        ml.MAV_CMD_NAV_TAKEOFF,
        ml.MAV_CMD_NAV_LAND,
        ml.MAV_CMD_NAV_LOITER_TO_ALT,
    }
)
ACTIVE_NAV = frozenset({NavState.AUTO_MISSION, NavState.AUTO_TAKEOFF, NavState.AUTO_LAND})


@dataclass(frozen=True)
class VehicleSide:
    """What the navigator needs of the vehicle: ``to_ned(lat, lon, alt AMSL)``, home's
    NED position and altitude AMSL, whether it is landed / armed, a mode switch of its
    own (the RTL item), and announcements."""

    to_ned: Callable[[float, float, float], Vec]
    home_ned_m: Callable[[], tuple[float, float, float]]
    home_alt_m: Callable[[], float]
    landed: Callable[[], bool]
    armed: Callable[[], bool]
    switch_mode: Callable[[NavState], None]
    announce: Callable[[Severity, str], None]


@dataclass(frozen=True)
class Reposition:
    """A DO_REPOSITION target (NED m), its yaw (NaN: towards it) and speed (<= 0: cruise)."""

    target_ned_m: tuple[float, float, float]
    yaw_rad: float
    speed_m_s: float


@dataclass(frozen=True)
class Orbit:
    centre_ned_m: tuple[float, float, float]
    radius_m: float
    speed_m_s: float


class Navigator:
    """The vehicle's navigator (see the module docstring)."""

    def __init__(self, params: ParamTable, side: VehicleSide) -> None:
        self.params = params
        self.side = side
        self.store = MissionStore()
        self.finished = False
        self.seq_reached = -1
        self.cruise_m_s = -1.0  # DO_CHANGE_SPEED's; <= 0: MPC_XY_CRUISE
        self.reposition: Reposition | None = None
        self.orbit: Orbit | None = None
        self.roi_ned_m: Vec | None = None  # region of interest (mission headings)
        self._activated = False  # the mission has run (PX4's _mission_has_been_activated)
        self._disarmed_while_inactive = False
        self._reached: deque[int] = deque()
        self._version = self.store.version
        self._fence_crc = -1
        self._fence: tuple = ()
        self.active = False  # AUTO.MISSION (or its takeoff / land) is running

    # -- the mission list ----------------------------------------------------------

    @property
    def items(self) -> tuple[MissionItem, ...]:
        return self.store.items(MissionType.MISSION)

    def has_mission(self) -> bool:
        """A mission that can be flown (PX4's ``auto_mission_missing`` is False)."""
        return any(
            it.command in FLOWN or it.command == ml.MAV_CMD_NAV_RETURN_TO_LAUNCH
            for it in self.items
        )

    def _sync(self) -> None:
        if self.store.version != self._version:  # a new upload: start afresh
            self._version = self.store.version
            self._restart()
            self.seq_reached = -1
            self._reached.clear()
            self._activated = False

    def _restart(self) -> None:
        self.finished = False
        self.cruise_m_s = -1.0
        self.roi_ned_m = None

    def set_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT / MISSION_START param1."""
        self._sync()
        if not 0 <= seq < len(self.items):
            return False
        self.store.current_seq = seq
        self.finished = False
        return True

    def item_reached(self, seq: int) -> None:
        self.seq_reached = seq
        self._reached.append(seq)

    def pop_reached(self) -> list[int]:
        """Items reached since the last call (MISSION_ITEM_REACHED)."""
        out = list(self._reached)
        self._reached.clear()
        return out

    def mission_current(self, nav: NavState) -> tuple[int, int, MissionState, MissionMode]:
        """MISSION_CURRENT's seq, total (UINT16_MAX without a mission), state, mode."""
        self._sync()
        total = len(self.items)
        mode = MissionMode.ACTIVE if nav in ACTIVE_NAV else MissionMode.SUSPENDED
        if total == 0:
            state = MissionState.NO_MISSION
        elif self.finished:
            state = MissionState.COMPLETE
        elif mode is MissionMode.ACTIVE and nav is NavState.AUTO_MISSION:
            state = MissionState.ACTIVE
        elif self.seq_reached >= 0:
            state = MissionState.PAUSED
        else:
            state = MissionState.NOT_STARTED
        return self.store.current_seq, total if total else 65535, state, mode

    # -- geofence ------------------------------------------------------------------

    def inside_fence(self, lat_deg: float, lon_deg: float) -> bool:
        """Whether a position is inside the fence list's geofence (True without one)."""
        fence = self.store.lists[MissionType.FENCE]
        if fence.crc32 != self._fence_crc:
            self._fence_crc = fence.crc32
            to_ne = self.side.to_ned

            def to_xy(lat: float, lon: float) -> tuple[float, float]:
                p = to_ne(lat, lon, 0.0)
                return float(p[0]), float(p[1])

            self._fence = fence_shapes(fence.items, to_xy)
        if not self._fence:
            return True
        p = self.side.to_ned(lat_deg, lon_deg, 0.0)
        return inside_fence(self._fence, float(p[0]), float(p[1]))

    # -- tasks ---------------------------------------------------------------------

    def task_for(self, nav: NavState, ts: TaskState) -> FlightTask | None:
        """The task of a mode the navigator flies (None: not one of them)."""
        self.active = nav is NavState.AUTO_MISSION
        if not self.side.armed() and not self.active:
            self._disarmed_while_inactive = True
        if nav is NavState.AUTO_MISSION:
            self._sync()
            last = len(self.items) - 1
            if self._activated and self._disarmed_while_inactive and self.store.current_seq >= last:
                self.store.current_seq = 0  # PX4's checkMissionRestart
                self._restart()
            self._activated, self._disarmed_while_inactive = True, False
            return MissionTask(self, ts)
        if nav is NavState.ORBIT and self.orbit is not None:
            o = self.orbit
            return OrbitTask(ts, self.params, o.centre_ned_m, o.radius_m, o.speed_m_s)
        if nav is not NavState.AUTO_LOITER:
            return None
        rep, self.reposition = self.reposition, None
        self.cruise_m_s = -1.0  # PX4's loiter resets the cruise speed
        if rep is None:
            if ts.height_above_ground_m < TAKEOFF_TRIGGER_ALT_M:
                return ground_hold(ts, self.params)
            return None  # the flight tasks' Hold
        # armed (nav_commands keeps none otherwise): PX4 flies it, from the ground too
        yaw = fixed_heading(rep.yaw_rad) if math.isfinite(rep.yaw_rad) else None
        return GotoTask(ts, self.params, rep.target_ned_m, cruise_m_s=rep.speed_m_s, yaw_goal=yaw)


def ground_hold(ts: TaskState, params: ParamTable) -> FlightTask:
    """Hold on the ground (entered within ``TAKEOFF_TRIGGER_ALT_M`` of it, e.g. right
    after a takeoff command, before the climb): settle onto the ground at the landing
    crawl speed, so that the land detector sees the touch-down and the vehicle idles and
    auto-disarms (``COM_DISARM_LAND``, or ``COM_DISARM_PRFLT`` before any takeoff), as a
    landed PX4 in Hold does (its loiter sets an idle setpoint when landed)."""
    task = LandTask(ts, params)
    task.landing = False  # holding, not landing (EXTENDED_SYS_STATE stays ON_GROUND)
    return task


class MissionTask(FlightTask):
    """AUTO.MISSION: the current item's task, item after item."""

    def __init__(self, nav: Navigator, ts: TaskState) -> None:
        self._nav = nav
        self._params = nav.params
        self._sub: FlightTask | None = None
        self._seq = -1
        self._reached_t_s: float | None = None
        self._climb_is_item = False
        if nav.finished:
            self._finish(ts, None)  # again (until MISSION_START or an item is set)
        elif nav.side.landed():
            self._start_climb(ts)
        else:
            self._start_item(nav.store.current_seq, ts, None)

    # -- item sequencing ------------------------------------------------------------

    def _item(self, seq: int) -> MissionItem | None:
        items = self._nav.items
        return items[seq] if 0 <= seq < len(items) else None

    def _target(self, it: MissionItem, ts: TaskState) -> Vec:
        """The item's position (NED); lat/lon 0 or NaN: where the vehicle is; NaN altitude:
        the current one."""
        side = self._nav.side
        lat, lon = it.lat_deg, it.lon_deg
        alt = it.altitude_amsl_m(side.home_alt_m())
        p = side.to_ned(lat, lon, alt if math.isfinite(alt) else 0.0)
        if (it.x == 0 and it.y == 0) or not (math.isfinite(lat) and math.isfinite(lon)):
            p[0], p[1] = ts.pos_ned_m[0], ts.pos_ned_m[1]
        if not math.isfinite(alt):
            p[2] = ts.pos_ned_m[2]
        return p

    def _start_climb(self, ts: TaskState) -> None:
        """On the ground: a vertical climb first (to a NAV_TAKEOFF item's altitude, else to
        the first item's, at least MIS_TAKEOFF_ALT above home)."""
        nav = self._nav
        seq = nav.store.current_seq
        home_z = nav.side.home_ned_m()[2]
        floor_z = home_z - self._params.get_float("MIS_TAKEOFF_ALT")
        target_z = floor_z
        for it in nav.items[seq:]:
            if it.command in FLOWN:
                target_z = min(float(self._target(it, ts)[2]), floor_z)
                break
        above = home_z - target_z
        nav.side.announce(Severity.INFO, f"Climb to {above:.1f} meters above home")
        self._seq = seq
        self._sub = TakeoffTask(ts, self._params, target_z)
        first = self._item(seq)
        # a takeoff item is flown by this climb; another item is flown after it
        self._climb_is_item = first is not None and first.command == ml.MAV_CMD_NAV_TAKEOFF

    def _start_item(self, seq: int, ts: TaskState, previous: TrajectorySetpoint | None) -> None:
        """Start item ``seq``, doing the items that need no flying at once."""
        nav = self._nav
        self._climb_is_item = False
        while True:
            it = self._item(seq)
            if it is None:
                self._finish(ts, previous)
                return
            nav.store.current_seq = seq
            if it.command in FLOWN:
                break
            if not self._do(it):
                return  # the item left the mission (RTL)
            nav.item_reached(seq)
            seq += 1
        self._seq = seq
        self._reached_t_s = None
        target = self._target(it, ts)
        if it.command == ml.MAV_CMD_NAV_LAND:
            target[2] = ts.pos_ned_m[2]  # over the landing point first, then down
        heading = math.nan
        if it.command == ml.MAV_CMD_NAV_WAYPOINT and math.isfinite(it.param4):
            heading = math.radians(it.param4)
        yaw = self._yaw_goal(target, heading, roi=it.command != ml.MAV_CMD_NAV_LAND)
        start = None if previous is None else previous.pos_ned_m
        v0 = None if previous is None else previous.vel_ned_m_s
        if start is not None and not np.all(np.isfinite(start)):
            start, v0 = None, None
        self._sub = GotoTask(
            ts, self._params, target, start_ned_m=start, v0_ned_m_s=v0,
            cruise_m_s=nav.cruise_m_s, yaw_goal=yaw,
        )  # fmt: skip

    def _do(self, it: MissionItem) -> bool:
        """An item done at once; False when it ends the mission's control (RTL)."""
        nav = self._nav
        cmd = it.command
        if cmd == ml.MAV_CMD_DO_CHANGE_SPEED and it.param2 > 0.0:
            nav.cruise_m_s = float(it.param2)
        elif cmd == ml.MAV_CMD_DO_SET_ROI_LOCATION or (
            cmd == ml.MAV_CMD_DO_SET_ROI and round(it.param1) == ml.MAV_ROI_LOCATION
        ):
            side = nav.side
            alt = it.altitude_amsl_m(side.home_alt_m())
            nav.roi_ned_m = side.to_ned(it.lat_deg, it.lon_deg, alt)
        elif cmd == ml.MAV_CMD_DO_SET_ROI_NONE or cmd == ml.MAV_CMD_DO_SET_ROI:
            nav.roi_ned_m = None
        elif cmd == ml.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            nav.item_reached(it.seq)
            nav.store.current_seq = it.seq + 1 if it.seq + 1 < len(nav.items) else it.seq
            nav.side.switch_mode(NavState.AUTO_RTL)
            return False
        return True

    def _finish(self, ts: TaskState, previous: TrajectorySetpoint | None) -> None:
        nav = self._nav
        nav.finished = True
        nav.store.current_seq = max(len(nav.items) - 1, 0)
        self._seq = -1
        if nav.side.landed():
            nav.side.announce(Severity.INFO, "Mission finished, landed")
            self._sub = HoldTask(ts, self._params)
        else:
            nav.side.announce(Severity.INFO, "Mission finished, loitering")
            held = None if previous is None else previous.pos_ned_m
            if held is not None and not np.all(np.isfinite(held)):
                held = None
            self._sub = HoldTask(ts, self._params, target_ned_m=held)

    def _yaw_goal(self, target: Vec, heading_rad: float, roi: bool) -> YawGoal:
        """A leg's heading now: towards the region of interest while there is one (not on a
        take-off or landing, as PX4), else the item's heading, else towards its target."""
        nav = self._nav

        def goal(s: TaskState) -> float:
            if roi and nav.roi_ned_m is not None:
                return heading_to(nav.roi_ned_m, s, ROI_MIN_M)
            if math.isfinite(heading_rad):
                return heading_rad
            return heading_to(target, s, YAW_TOWARDS_MIN_M)

        return goal

    # -- flying ---------------------------------------------------------------------

    def _acceptance_m(self, it: MissionItem) -> float:
        if it.command == ml.MAV_CMD_NAV_WAYPOINT and math.isfinite(it.param2) and it.param2 > 1e-6:
            return float(it.param2)
        return self._params.get_float("NAV_ACC_RAD")

    def _hold_s(self, it: MissionItem) -> float:
        if it.command in (ml.MAV_CMD_NAV_WAYPOINT, ml.MAV_CMD_NAV_LOITER_TIME):
            return max(float(it.param1), 0.0) if math.isfinite(it.param1) else 0.0
        return 0.0

    def _position_reached(self, it: MissionItem, sub: GotoTask, ts: TaskState) -> bool:
        t = sub.target_ned_m
        dxy = math.hypot(ts.pos_ned_m[0] - t[0], ts.pos_ned_m[1] - t[1])
        dz = abs(ts.pos_ned_m[2] - t[2])
        return dxy <= self._acceptance_m(it) and dz <= self._params.get_float("NAV_MC_ALT_RAD")

    def update(self, s: TaskState) -> TrajectorySetpoint:
        sub = self._sub
        assert sub is not None
        sp = sub.update(s)
        it = self._item(self._seq)
        if it is None:
            return sp  # finished (or left for RTL): hold
        if isinstance(sub, TakeoffTask):
            if sub.done:
                if self._climb_is_item:
                    self._nav.item_reached(self._seq)
                    self._start_item(self._seq + 1, s, sp)
                else:
                    self._start_item(self._seq, s, sp)
            return sp
        if isinstance(sub, LandTask):
            if self._nav.side.landed():
                self._nav.item_reached(self._seq)
                self._start_item(self._seq + 1, s, None)
            return sp
        assert isinstance(sub, GotoTask)
        if it.command == ml.MAV_CMD_NAV_LAND:
            t = sub.target_ned_m
            if (
                sub.done
                and math.hypot(s.pos_ned_m[0] - t[0], s.pos_ned_m[1] - t[1]) < RETURN_ARRIVED_M
            ):
                self._sub = LandTask(s, self._params, xy_ned_m=t[:2])
                self.landing = True
            return sp
        if self._reached_t_s is None and self._position_reached(it, sub, s):
            self._reached_t_s = s.t_s
        if it.command == ml.MAV_CMD_NAV_LOITER_UNLIM or self._reached_t_s is None:
            return sp
        if s.t_s - self._reached_t_s >= self._hold_s(it) - 1e-9:
            self._nav.item_reached(self._seq)
            self._start_item(self._seq + 1, s, sp)
        return sp


def reposition_from_command(
    to_ned: Callable[[float, float, float], Vec],
    here_ned_m: ArrayLike,
    here_alt_m: float,
    speed_m_s: float,
    yaw_deg: float,
    lat_deg: float,
    lon_deg: float,
    alt_amsl_m: float,
) -> Reposition:
    """DO_REPOSITION's target: NaN lat/lon keep the current position, NaN altitude the
    current altitude (PX4's navigator)."""
    here = np.asarray(here_ned_m, dtype=float)
    alt = alt_amsl_m if math.isfinite(alt_amsl_m) else here_alt_m
    if math.isfinite(lat_deg) and math.isfinite(lon_deg):
        p = to_ned(lat_deg, lon_deg, alt)
    else:
        p = np.array([here[0], here[1], to_ned(0.0, 0.0, alt)[2]])
    yaw = math.radians(yaw_deg) if math.isfinite(yaw_deg) else math.nan
    speed = speed_m_s if math.isfinite(speed_m_s) else -1.0
    return Reposition((float(p[0]), float(p[1]), float(p[2])), yaw, speed)
