"""The commander's failsafe vocabulary: why arming is refused, what caused a failsafe,
which action it takes (PX4's parameter numbering of ``COM_OBL_RC_ACT``, ``NAV_RCL_ACT``,
``GF_ACTION``) and the mode it flies while active. ``sitl_plant.commander`` runs them.

PX4 (``commander/failsafe/framework.cpp``) enters a delayable action (Return, Land) by
holding for ``COM_FAIL_ACT_T`` first ("Failsafe activated: entering Hold for N seconds");
``Failsafe.delay_s`` is that hold, 0 for an action taken at once.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum, IntEnum

from sitl_plant.modes import NavState


class ArmDenial(Enum):
    """Why arming was refused; the value is the statustext (without the tab)."""

    NOT_READY = "Arming denied: preflight checks not finished (no home position yet)"
    NOT_LANDED = "Arming denied: vehicle not landed"
    TILTED = "Arming denied: vehicle tilted"
    BATTERY = "Arming denied: battery critically low"
    GEOFENCE = "Arming denied: vehicle outside geofence"
    MODE = "Arming denied: current mode cannot run (no offboard signal)"
    NO_PILOT = "Arming denied: no manual control input"
    THROTTLE_CENTER = "Arming denied: throttle above center"
    THROTTLE_HIGH = "Arming denied: high throttle"


class FailsafeCause(Enum):
    OFFBOARD_LOSS = "offboard_loss"
    MANUAL_CONTROL_LOSS = "manual_control_loss"
    POSITION_LOSS = "position_loss"
    CRITICAL_FAILURE = "critical_failure"
    GEOFENCE = "geofence"


class FailsafeAction(IntEnum):
    """PX4's failsafe actions, in increasing severity."""

    HOLD = 5
    RTL = 7
    LAND = 8
    DISARM = 9
    TERMINATE = 10


@dataclass
class Failsafe:
    """An active failsafe: Hold for ``delay_s`` after ``start_t_s``, then ``action``."""

    cause: FailsafeCause
    action: FailsafeAction
    start_t_s: float
    delay_s: float = 0.0
    acting: bool = True  # the delay (if any) is over

    def nav_state(self) -> NavState:
        if not self.acting or self.action is FailsafeAction.HOLD:
            return NavState.AUTO_LOITER
        if self.action is FailsafeAction.RTL:
            return NavState.AUTO_RTL
        if self.action is FailsafeAction.LAND:
            return NavState.AUTO_LAND
        return NavState.TERMINATION


# COM_OBL_RC_ACT -> (action, delayed). The manual fallbacks (0-2) hold, then land
# (sitl_plant.params.OFFBOARD_LOSS_ACTIONS says why).
OBL_ACTIONS: dict[int, tuple[FailsafeAction, bool]] = {
    0: (FailsafeAction.LAND, True),
    1: (FailsafeAction.LAND, True),
    2: (FailsafeAction.LAND, True),
    3: (FailsafeAction.RTL, False),
    4: (FailsafeAction.LAND, False),
    5: (FailsafeAction.HOLD, False),
    6: (FailsafeAction.TERMINATE, False),
    7: (FailsafeAction.DISARM, False),
}

# NAV_RCL_ACT (PX4 gcs_connection_loss_failsafe_mode) -> (action, delayed); 0 disables.
RCL_ACTIONS: dict[int, tuple[FailsafeAction, bool]] = {
    1: (FailsafeAction.HOLD, False),
    2: (FailsafeAction.RTL, True),
    3: (FailsafeAction.LAND, True),
    5: (FailsafeAction.TERMINATE, False),
    6: (FailsafeAction.DISARM, False),
}

GF_ACTIONS: dict[int, FailsafeAction] = {
    2: FailsafeAction.HOLD,
    3: FailsafeAction.RTL,
    4: FailsafeAction.TERMINATE,
    5: FailsafeAction.LAND,
}

# COM_RCL_EXCEPT bits: the modes in which a lost pilot is no failsafe (PX4)
RCL_EXCEPT_MISSION = 1
RCL_EXCEPT_AUTO = 2
RCL_EXCEPT_OFFBOARD = 4
_AUTO_MODES = {
    NavState.AUTO_LOITER,
    NavState.AUTO_TAKEOFF,
    NavState.AUTO_LAND,
    NavState.AUTO_RTL,
    NavState.ORBIT,
}


def rc_loss_ignored(mode: NavState, except_bits: int) -> bool:
    """PX4 ``isFailsafeIgnored`` for ``COM_RCL_EXCEPT``."""
    if mode is NavState.AUTO_MISSION:
        return bool(except_bits & RCL_EXCEPT_MISSION)
    if mode in _AUTO_MODES:
        return bool(except_bits & RCL_EXCEPT_AUTO)
    if mode is NavState.OFFBOARD:
        return bool(except_bits & RCL_EXCEPT_OFFBOARD)
    return False
