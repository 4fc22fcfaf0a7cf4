"""The navigator's commands, as PX4's commander and navigator answer them: MISSION_START,
DO_SET_MISSION_CURRENT, DO_REPOSITION, DO_ORBIT, DO_CHANGE_SPEED. Each returns the
COMMAND_ACK result (``modes.CommandOutcome``); params as ``mavlink.commands`` decodes
them (param5 / param6 in degrees, param7 m AMSL, NaN = not given)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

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
    it otherwise); landed, Hold idles (PX4's loiter)."""
    flags = int(p[1]) if math.isfinite(p[1]) else 0
    if flags & REPOSITION_CHANGE_MODE == 0 or flags & ~REPOSITION_CHANGE_MODE:
        return CommandOutcome(MavResult.UNSUPPORTED)
    if v.commander.armed:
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
