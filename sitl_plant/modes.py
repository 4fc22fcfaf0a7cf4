"""PX4's modes as they appear on the wire: the MAVLink / PX4 enums the commander and the
wire share (``MavResult``, ``NavState``, ``MainMode``, ``ModeFlag``, ...), and the
mapping between a nav state and HEARTBEAT's ``base_mode`` / ``custom_mode`` (PX4's custom
mode is ``main << 16 | sub << 24``)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum, IntFlag


class MavResult(IntEnum):
    """MAV_RESULT."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5
    CANCELLED = 6


@dataclass(frozen=True)
class CommandOutcome:
    """What a command did: the COMMAND_ACK result and, when refused, the reason (the
    statustext that was also queued, without PX4's trailing tab)."""

    result: MavResult
    text: str | None = None

    @property
    def accepted(self) -> bool:
        return self.result is MavResult.ACCEPTED


class Severity(IntEnum):
    """MAV_SEVERITY."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


class MainMode(IntEnum):
    """PX4_CUSTOM_MAIN_MODE."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class AutoSubMode(IntEnum):
    """PX4_CUSTOM_SUB_MODE_AUTO."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3  # "Hold"
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9


class NavState(IntEnum):
    """PX4 vehicle_status NAVIGATION_STATE_* (what the vehicle is doing)."""

    MANUAL = 0
    ALTCTL = 1
    POSCTL = 2
    AUTO_MISSION = 3
    AUTO_LOITER = 4
    AUTO_RTL = 5
    ACRO = 10
    TERMINATION = 13
    OFFBOARD = 14
    STAB = 15
    AUTO_TAKEOFF = 17
    AUTO_LAND = 18
    ORBIT = 21


class MavState(IntEnum):
    """MAV_STATE (HEARTBEAT.system_status)."""

    UNINIT = 0
    BOOT = 1
    CALIBRATING = 2
    STANDBY = 3
    ACTIVE = 4
    CRITICAL = 5
    EMERGENCY = 6
    POWEROFF = 7
    FLIGHT_TERMINATION = 8


class LandedState(IntEnum):
    """MAV_LANDED_STATE (EXTENDED_SYS_STATE.landed_state)."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class ModeFlag(IntFlag):
    """MAV_MODE_FLAG (HEARTBEAT.base_mode)."""

    CUSTOM_MODE_ENABLED = 1
    TEST_ENABLED = 2
    AUTO_ENABLED = 4
    GUIDED_ENABLED = 8
    STABILIZE_ENABLED = 16
    HIL_ENABLED = 32
    MANUAL_INPUT_ENABLED = 64
    SAFETY_ARMED = 128


_AUTO = ModeFlag.AUTO_ENABLED | ModeFlag.GUIDED_ENABLED | ModeFlag.STABILIZE_ENABLED
_MAN = ModeFlag.MANUAL_INPUT_ENABLED

# nav state -> (main, sub, base_mode flags besides CUSTOM/ARMED, PX4 display name)
NAV_MODES: dict[NavState, tuple[MainMode, int, ModeFlag, str]] = {
    NavState.MANUAL: (MainMode.MANUAL, 0, _MAN | ModeFlag.STABILIZE_ENABLED, "Manual"),
    NavState.ALTCTL: (MainMode.ALTCTL, 0, _MAN | ModeFlag.STABILIZE_ENABLED, "Altitude"),
    NavState.POSCTL: (
        MainMode.POSCTL,
        0,
        _MAN | ModeFlag.STABILIZE_ENABLED | ModeFlag.GUIDED_ENABLED,
        "Position",
    ),
    NavState.AUTO_MISSION: (MainMode.AUTO, AutoSubMode.MISSION, _AUTO, "Mission"),
    NavState.AUTO_LOITER: (MainMode.AUTO, AutoSubMode.LOITER, _AUTO, "Hold"),
    NavState.AUTO_RTL: (MainMode.AUTO, AutoSubMode.RTL, _AUTO, "Return"),
    NavState.AUTO_TAKEOFF: (MainMode.AUTO, AutoSubMode.TAKEOFF, _AUTO, "Takeoff"),
    NavState.AUTO_LAND: (MainMode.AUTO, AutoSubMode.LAND, _AUTO, "Land"),
    NavState.ACRO: (MainMode.ACRO, 0, _MAN, "Acro"),
    NavState.STAB: (MainMode.STABILIZED, 0, _MAN | ModeFlag.STABILIZE_ENABLED, "Stabilized"),
    # measured on PX4 v1.18 SIH: OFFBOARD heartbeats carry base_mode 145 armed / 17 disarmed
    NavState.OFFBOARD: (MainMode.OFFBOARD, 0, ModeFlag.STABILIZE_ENABLED, "Offboard"),
    NavState.TERMINATION: (MainMode.MANUAL, 0, _MAN, "Termination"),
    # PX4: POSCTL main mode, sub mode PX4_CUSTOM_SUB_MODE_POSCTL_ORBIT (1)
    NavState.ORBIT: (MainMode.POSCTL, 1, _AUTO, "Orbit"),
}

# The stick-driven modes: they run only while MANUAL_CONTROL arrives (PX4's
# mode_req_manual_control); in the first two the throttle is a climb rate.
CLIMB_RATE_PILOT_MODES = frozenset({NavState.POSCTL, NavState.ALTCTL})
PILOT_MODES = CLIMB_RATE_PILOT_MODES | {NavState.MANUAL, NavState.STAB, NavState.ACRO}


def custom_mode(main: int, sub: int = 0) -> int:
    """PX4 HEARTBEAT.custom_mode of a main / sub mode."""
    return (int(main) << 16) | (int(sub) << 24)


def split_custom_mode(custom: int) -> tuple[int, int]:
    """(main, sub) of a PX4 custom_mode."""
    return (custom >> 16) & 0xFF, (custom >> 24) & 0xFF


def nav_custom_mode(nav: NavState) -> int:
    main, sub, _, _ = NAV_MODES[nav]
    return custom_mode(main, sub)


def nav_base_mode(nav: NavState, armed: bool) -> int:
    """HEARTBEAT.base_mode PX4 sends in ``nav`` (CUSTOM_MODE_ENABLED always)."""
    flags = ModeFlag.CUSTOM_MODE_ENABLED | NAV_MODES[nav][2]
    if armed:
        flags |= ModeFlag.SAFETY_ARMED
    return int(flags)


def mode_name(nav: NavState) -> str:
    """PX4's display name ("Hold", "Offboard", ...)."""
    return NAV_MODES[nav][3]


def px4_mode_string(nav: NavState) -> str:
    """Name in the "AUTO.LOITER" style, as MAVSDK and the reference capture print it."""
    main, sub, _, _ = NAV_MODES[nav]
    if main is MainMode.AUTO:
        return f"AUTO.{AutoSubMode(sub).name}"
    if nav is NavState.ORBIT:
        return "POSCTL.ORBIT"
    return main.name


def desired_nav_state(base_mode: int, main: int, sub: int) -> NavState | None:
    """The nav state a MAV_CMD_DO_SET_MODE asks for (PX4's decoding), None if the
    request names no supported mode. With CUSTOM_MODE_ENABLED the custom main/sub
    modes decide (AUTO with sub 0 means MISSION); otherwise the base_mode flags."""
    base = int(base_mode)
    if base & ModeFlag.CUSTOM_MODE_ENABLED:
        by_main = {
            MainMode.MANUAL: NavState.MANUAL,
            MainMode.ALTCTL: NavState.ALTCTL,
            MainMode.POSCTL: NavState.POSCTL,
            MainMode.ACRO: NavState.ACRO,
            MainMode.OFFBOARD: NavState.OFFBOARD,
            MainMode.STABILIZED: NavState.STAB,
        }
        if main == MainMode.AUTO:
            by_sub = {
                0: NavState.AUTO_MISSION,
                AutoSubMode.TAKEOFF: NavState.AUTO_TAKEOFF,
                AutoSubMode.LOITER: NavState.AUTO_LOITER,
                AutoSubMode.MISSION: NavState.AUTO_MISSION,
                AutoSubMode.RTL: NavState.AUTO_RTL,
                AutoSubMode.LAND: NavState.AUTO_LAND,
            }
            return by_sub.get(int(sub))
        return by_main.get(int(main))  # type: ignore[call-overload]
    if base & ModeFlag.AUTO_ENABLED:
        return NavState.AUTO_MISSION
    if base & ModeFlag.MANUAL_INPUT_ENABLED:
        if base & ModeFlag.GUIDED_ENABLED:
            return NavState.POSCTL
        if base & ModeFlag.STABILIZE_ENABLED:
            return NavState.STAB
        return NavState.MANUAL
    return None


def px4_set_mode_acks(outcome: CommandOutcome) -> tuple[MavResult, ...]:
    """COMMAND_ACKs PX4 v1.18 sends for one MAV_CMD_DO_SET_MODE: ACCEPTED at once, then
    the final result (measured: ACCEPTED + TEMPORARILY_REJECTED without an offboard
    stream, ACCEPTED + ACCEPTED with one). Other commands get one ACK."""
    return (MavResult.ACCEPTED, outcome.result)
