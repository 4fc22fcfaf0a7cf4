"""The navigator's commands, as PX4's commander and navigator answer them: MISSION_START,
DO_SET_MISSION_CURRENT, DO_REPOSITION, DO_ORBIT, DO_CHANGE_SPEED, the region of interest
(DO_SET_ROI_LOCATION, DO_SET_ROI_NONE, DO_SET_ROI) and DO_SET_HOME. Each returns the
COMMAND_ACK result (``modes.CommandOutcome``); params as ``mavlink.commands`` decodes
them (param5 / param6 in degrees, param7 m AMSL, NaN = not given)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from sitl_plant.commander import HomePosition
from sitl_plant.modes import CommandOutcome, MavResult, NavState
from sitl_plant.navigator import Orbit, reposition_from_command

if TYPE_CHECKING:
    from sitl_plant.vehicle import Vehicle

REPOSITION_CHANGE_MODE = 1  # MAV_DO_REPOSITION_FLAGS_CHANGE_MODE


def mission_start(v: Vehicle, first: float) -> CommandOutcome:
    """MAV_CMD_MISSION_START param1: the first item (-1 / NaN: the current one); AUTO.MISSION
    and arm. DENIED without a mission or for an item outside it (PX4)."""
    nav = v.navigator
    if not nav.has_mission():
        return v.commander.mission_start(v.commander_input())  # denied, with PX4's text
    if not (math.isfinite(first) and -1 <= first < len(nav.items)):
        return CommandOutcome(MavResult.DENIED)
    if first >= 0:
        nav.set_current(int(first))
    return v.commander.mission_start(v.commander_input())


def set_mission_current(v: Vehicle, seq: float) -> CommandOutcome:
    """MAV_CMD_DO_SET_MISSION_CURRENT param1 (a running mission flies to it)."""
    if not (math.isfinite(seq) and v.navigator.set_current(int(seq))):
        return CommandOutcome(MavResult.DENIED)
    if v.commander.nav_state is NavState.AUTO_MISSION:
        v.commander.navigator_task(NavState.AUTO_MISSION, v.commander_input())
    return CommandOutcome(MavResult.ACCEPTED)


def _here(v: Vehicle) -> tuple[np.ndarray, float]:
    s = v.navigation_state
    pos = np.array(s.pos_ned_m, dtype=float)
    return pos, v.lat_lon_alt(pos)[2]


def reposition(v: Vehicle, p: tuple[float, ...]) -> CommandOutcome:
    """MAV_CMD_DO_REPOSITION: Hold at the point given (param1 speed, param2 flags: only
    CHANGE_MODE is supported, as PX4; param4 yaw deg). Armed only (PX4's navigator drops
    it otherwise). Yaw and position all NaN is QGroundControl's pause: Hold, braking to
    the stopping point, as PX4's navigator pre-projects it."""
    flags = int(p[1]) if math.isfinite(p[1]) else 0
    if flags & REPOSITION_CHANGE_MODE == 0 or flags & ~REPOSITION_CHANGE_MODE:
        return CommandOutcome(MavResult.UNSUPPORTED)
    pause = not any(math.isfinite(x) for x in (p[3], p[4], p[5], p[6]))
    if v.commander.armed and not pause:  # (all NaN: PX4 pauses at the stopping point)
        here, alt = _here(v)
        v.navigator.reposition = reposition_from_command(
            v.ned_from_lat_lon_alt, here, alt, p[0], p[3], p[4], p[5], p[6]
        )
    return v.commander.navigator_task(NavState.AUTO_LOITER, v.commander_input())


def orbit(v: Vehicle, p: tuple[float, ...]) -> CommandOutcome:
    """MAV_CMD_DO_ORBIT: param1 radius (m, > 0 clockwise), param2 tangential speed (m/s,
    NaN: 1), param5-7 the centre (NaN: where the vehicle is, at its altitude)."""
    here, alt = _here(v)
    radius = p[0] if math.isfinite(p[0]) and p[0] != 0.0 else 1.0
    target = reposition_from_command(v.ned_from_lat_lon_alt, here, alt, -1.0, math.nan, *p[4:7])
    v.navigator.orbit = Orbit(target.target_ned_m, radius, p[1])
    return v.commander.navigator_task(NavState.ORBIT, v.commander_input())


def change_speed(v: Vehicle, p: tuple[float, ...]) -> CommandOutcome:
    """MAV_CMD_DO_CHANGE_SPEED param2 (m/s; <= 0: no change): the cruise speed of the
    legs that follow."""
    if math.isfinite(p[1]) and p[1] > 0.0:
        v.navigator.cruise_m_s = float(p[1])
    return CommandOutcome(MavResult.ACCEPTED)


ROI_LOCATION = 3  # MAV_ROI_LOCATION (DO_SET_ROI's param1)


def set_roi_location(v: Vehicle, p: tuple[float, ...]) -> CommandOutcome:
    """MAV_CMD_DO_SET_ROI_LOCATION (param5-7 the location, altitude AMSL): the mission's
    legs face it (PX4's navigator; no gimbal here). Always ACCEPTED, as PX4."""
    lat, lon, alt = p[4], p[5], p[6]
    if math.isfinite(lat) and math.isfinite(lon):
        v.navigator.roi_ned_m = v.ned_from_lat_lon_alt(lat, lon, alt if math.isfinite(alt) else 0.0)
    else:
        v.navigator.roi_ned_m = None
    return CommandOutcome(MavResult.ACCEPTED)


def set_roi(v: Vehicle, p: tuple[float, ...]) -> CommandOutcome:
    """MAV_CMD_DO_SET_ROI (deprecated): param1 ROI_LOCATION is DO_SET_ROI_LOCATION, any
    other mode ends the region of interest (this vehicle has no next-waypoint ROI)."""
    if math.isfinite(p[0]) and round(p[0]) == ROI_LOCATION:
        return set_roi_location(v, p)
    return clear_roi(v, p)


def clear_roi(v: Vehicle, p: tuple[float, ...]) -> CommandOutcome:
    """MAV_CMD_DO_SET_ROI_NONE."""
    v.navigator.roi_ned_m = None
    return CommandOutcome(MavResult.ACCEPTED)


def set_home(v: Vehicle, p: tuple[float, ...]) -> CommandOutcome:
    """MAV_CMD_DO_SET_HOME: param1 1 the current position, else param5-7 (lat, lon, alt
    AMSL; DENIED unless all finite, as PX4's commander)."""
    if math.isfinite(p[0]) and p[0] > 0.5:
        return v.commander.set_home(v.commander_input(), None)
    lat, lon, alt = p[4], p[5], p[6]
    if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(alt)):
        return CommandOutcome(MavResult.DENIED)
    ned = v.ned_from_lat_lon_alt(lat, lon, alt)
    home = HomePosition(True, (float(ned[0]), float(ned[1]), float(ned[2])), lat, lon, alt)
    return v.commander.set_home(v.commander_input(), home)
