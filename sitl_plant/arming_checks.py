"""PX4's arming checks and the geofence's limits, as pure functions of what the
commander knows (``sitl_plant.commander``).

Arming is refused (``ArmDenial``, the "Arming denied: ..." text) during the first
``PREARM_READY_S`` (no home yet; PX4 measured 2.04 s), when not on the ground or moving,
tilted, with the battery at ``BAT_CRIT_THR``, outside the geofence, in OFFBOARD without
a setpoint stream, or in a stick mode without a pilot or with the throttle up. The
geofence: ``GF_MAX_HOR_DIST`` / ``GF_MAX_VER_DIST`` from home and the navigator's fence
list.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol

from sitl_plant.failsafes import ArmDenial
from sitl_plant.modes import CLIMB_RATE_PILOT_MODES, PILOT_MODES, NavState
from sitl_plant.params import ParamTable
from sitl_plant.pilot import ManualControl

PREARM_READY_S = 2.0  # home / position valid, arming possible (PX4 measured 2.04 s)
ARM_TILT_MAX_DEG = 30.0  # arming refused above this tilt
ARM_HEIGHT_MAX_M = 0.3  # arming refused this far above the ground ...
ARM_SPEED_MAX_M_S = 0.5  # ... or moving faster than this

V3 = tuple[float, float, float]


class ArmingView(Protocol):
    """What the arming checks read of the vehicle (``CommanderInput`` has it)."""

    @property
    def t_s(self) -> float: ...
    @property
    def vel_ned_m_s(self) -> V3: ...
    @property
    def height_above_ground_m(self) -> float: ...
    @property
    def tilt_rad(self) -> float: ...
    @property
    def battery_remaining(self) -> float: ...


def pilot_available(params: ParamTable, pilot: ManualControl, t_s: float) -> bool:
    """MANUAL_CONTROL arrives and is not disabled (``COM_RC_IN_MODE`` 4)."""
    return params.get_int("COM_RC_IN_MODE") != 4 and pilot.signal_ok(t_s)


def pilot_arm_denial(
    params: ParamTable, pilot: ManualControl, mode: NavState, t_s: float
) -> ArmDenial | None:
    """PX4's checks of a stick mode: a pilot, and the throttle centred or below
    (climb-rate modes) or low (thrust modes)."""
    if mode not in PILOT_MODES:
        return None
    if not pilot_available(params, pilot, t_s):
        return ArmDenial.NO_PILOT
    if mode in CLIMB_RATE_PILOT_MODES:
        return ArmDenial.THROTTLE_CENTER if pilot.throttle_above_center(t_s) else None
    return ArmDenial.THROTTLE_HIGH if pilot.throttle_not_low(t_s) else None


def arm_denial(
    inp: ArmingView,
    params: ParamTable,
    pilot: ManualControl,
    *,
    mode: NavState,
    offboard_ok: bool,
    geofence_breached: bool,
) -> ArmDenial | None:
    """The first arming check that fails in ``mode`` (the mode the user intends), or
    None. ``offboard_ok``: a setpoint stream is alive; ``geofence_breached``: the
    vehicle is outside the geofence."""
    if inp.t_s < PREARM_READY_S:
        return ArmDenial.NOT_READY
    speed = math.sqrt(sum(v * v for v in inp.vel_ned_m_s))
    if inp.height_above_ground_m > ARM_HEIGHT_MAX_M or speed > ARM_SPEED_MAX_M_S:
        return ArmDenial.NOT_LANDED
    if inp.tilt_rad > math.radians(ARM_TILT_MAX_DEG):
        return ArmDenial.TILTED
    if inp.battery_remaining <= params.get_float("BAT_CRIT_THR"):
        return ArmDenial.BATTERY
    if geofence_breached:
        return ArmDenial.GEOFENCE
    if mode is NavState.OFFBOARD and not offboard_ok:
        return ArmDenial.MODE
    return pilot_arm_denial(params, pilot, mode, inp.t_s)


def geofence_breach_text(
    params: ParamTable,
    home_ned_m: V3,
    pos_ned_m: V3,
    lat_lon_deg: tuple[float, float],
    inside_fence: Callable[[float, float], bool],
) -> str | None:
    """PX4's text for the geofence limit ``pos_ned_m`` breaks (None: inside): the
    horizontal and vertical distance from home, then the fence list's polygons and
    circles (``inside_fence(lat, lon)``, deg)."""
    hor_max = params.get_float("GF_MAX_HOR_DIST")
    ver_max = params.get_float("GF_MAX_VER_DIST")
    hx, hy, hz = home_ned_m
    x, y, z = pos_ned_m
    hor = math.hypot(x - hx, y - hy)
    ver = hz - z
    if hor_max > 0.0 and hor > hor_max:
        return f"Geofence exceeded max horizontal distance by {hor - hor_max:.1f} m"
    if ver_max > 0.0 and ver > ver_max:
        return f"Geofence exceeded max vertical distance by {ver - ver_max:.1f} m"
    if not inside_fence(*lat_lon_deg):
        return "Geofence: approaching or outside geofence"
    return None
