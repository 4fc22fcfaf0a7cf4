"""What crosses the link, on our side of pymavlink: the dialect (MAVLink 2, common), the
constants the services use, and the plain events :meth:`~offboard.link.MavLink.poll`
returns, so that no pymavlink object leaves this package."""

from __future__ import annotations

import enum
import os
from dataclasses import dataclass
from typing import Any

# pymavlink picks MAVLink 1 or 2 dialect modules from this variable when a dialect is set;
# ODOMETRY (id 331) exists only in MAVLink 2.
os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

from offboard.state import VehicleState

mavutil.set_dialect("common")
ml: Any = mavutil.mavlink

MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_COMP_ID_AUTOPILOT1 = 1
DEFAULT_SYSTEM_ID = 245  # MAVSDK's choice for a companion/ground system
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_IN_PROGRESS = 5
# SET_ATTITUDE_TARGET type_mask
ATT_IGNORE_ROLL_RATE = 1
ATT_IGNORE_PITCH_RATE = 2
ATT_IGNORE_YAW_RATE = 4
ATT_IGNORE_BODY_RATES = ATT_IGNORE_ROLL_RATE | ATT_IGNORE_PITCH_RATE | ATT_IGNORE_YAW_RATE
ATT_IGNORE_ATTITUDE = 128
# SET_POSITION_TARGET_LOCAL_NED type_mask: use position + yaw only; or everything
POS_USE_POSITION_YAW = 0b100111111000
POS_USE_ALL = 0
MAV_FRAME_LOCAL_NED = 1


class VehicleCommand(enum.IntEnum):
    """The MAV_CMD a mission sends (COMMAND_LONG), named for the layers above the link."""

    ARM_DISARM = ml.MAV_CMD_COMPONENT_ARM_DISARM
    TAKEOFF = ml.MAV_CMD_NAV_TAKEOFF
    LAND = ml.MAV_CMD_NAV_LAND
    SET_MODE = ml.MAV_CMD_DO_SET_MODE


def result_name(result: int | None) -> str:
    """``MAV_RESULT_TEMPORARILY_REJECTED`` for 1; "no answer" for None (a timeout)."""
    if result is None:
        return "no answer"
    entry = ml.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT {result}"


class LinkEvent(enum.Enum):
    MESSAGE = "message"
    BAD_DATA = "bad_data"  # CRC, prefix or length errors reported by the parser
    PARSER_ERROR = "parser_error"  # the parser raised (garbage it could not skip)
    DECODE_ERROR = "decode_error"  # a message whose fields we could not use
    NOT_FROM_VEHICLE = "not_from_vehicle"  # telemetry from another system
    FOREIGN_ADDRESS = "foreign_address"  # a datagram from another address than the vehicle's
    SEND_ERROR = "send_error"
    COMMAND_RETRY = "command_retry"
    COMMAND_TIMEOUT = "command_timeout"
    # signing (only with a key): verdicts on frames that parsed
    SIGNED = "signed"  # signed with our key, fresh timestamp: used
    UNSIGNED_ALLOWED = "unsigned_allowed"  # unsigned, used (require_signed off)
    UNSIGNED = "unsigned"  # unsigned (or MAVLink 1): dropped (require_signed)
    BAD_SIGNATURE = "bad_signature"  # signed, not with our key: dropped
    REPLAYED = "replayed"  # validly signed, not newer than its stream's last: dropped


@dataclass(frozen=True)
class Heartbeat:
    system_id: int
    component_id: int
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)


@dataclass(frozen=True)
class StateUpdate:
    """A new state from telemetry; ``time_boot_ms`` of its sample (the lockstep stamp)."""

    state: VehicleState
    time_boot_ms: int


@dataclass(frozen=True)
class StatusText:
    severity: int
    text: str


@dataclass(frozen=True)
class CommandAck:
    command: int
    result: int


@dataclass(frozen=True)
class LandedState:
    landed_state: int  # MAV_LANDED_STATE


@dataclass(frozen=True)
class GlobalPosition:
    alt_amsl_m: float
    relative_alt_m: float


@dataclass(frozen=True)
class ParamValue:
    """PARAM_VALUE. ``value`` as sent: ArduPilot casts integers to the float (GUID_OPTIONS
    8 arrives as 8.0); PX4 copies their bytes, so read only floats from PX4 this way."""

    name: str
    value: float
    param_type: int


Event = (
    Heartbeat | StateUpdate | StatusText | CommandAck | LandedState | GlobalPosition | ParamValue
)
