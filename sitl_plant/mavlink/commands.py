"""COMMAND_LONG / COMMAND_INT and SET_MODE, answered as PX4 answers them (one
COMMAND_ACK each; two for DO_SET_MODE)."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as ml

from sitl_plant import nav_commands
from sitl_plant.mavlink.protocol import COMPONENT_ID, ProtocolVersion, WireEvent, finite_int
from sitl_plant.mavlink.telemetry import Telemetry
from sitl_plant.mavlink.wire import Link, Wire
from sitl_plant.modes import CommandOutcome, MavResult, px4_set_mode_acks

if TYPE_CHECKING:
    from sitl_plant.vehicle import Vehicle

FORCE_ARM_MAGIC = 21196  # COMPONENT_ARM_DISARM param2 that skips the arming checks
_INT32_MAX_AS_FLOAT = float(2**31)  # float32(INT32_MAX) rounds to 2^31
_INT32_MAX = 2**31 - 1


_NAVIGATOR_COMMANDS: dict[int, Callable[[Vehicle, tuple[float, ...]], CommandOutcome]] = {
    ml.MAV_CMD_MISSION_START: lambda v, p: nav_commands.mission_start(v, p[0]),
    ml.MAV_CMD_DO_SET_MISSION_CURRENT: lambda v, p: nav_commands.set_mission_current(v, p[0]),
    ml.MAV_CMD_DO_REPOSITION: nav_commands.reposition,
    ml.MAV_CMD_DO_ORBIT: nav_commands.orbit,
    ml.MAV_CMD_DO_CHANGE_SPEED: nav_commands.change_speed,
    ml.MAV_CMD_DO_SET_ROI_LOCATION: nav_commands.set_roi_location,
    ml.MAV_CMD_DO_SET_ROI_NONE: nav_commands.clear_roi,
    ml.MAV_CMD_DO_SET_ROI: nav_commands.set_roi,
    ml.MAV_CMD_DO_SET_HOME: nav_commands.set_home,
}


class Commands:
    """The command handlers of one vehicle: ``handlers`` maps message types to them.
    Replies go out on the asking link; the vehicle's statustexts go out through
    ``flush_statustexts`` in PX4's order relative to the ACK."""

    def __init__(
        self,
        vehicle: Vehicle,
        wire: Wire,
        telemetry: Telemetry,
        flush_statustexts: Callable[[], None],
    ) -> None:
        self._vehicle = vehicle
        self._wire = wire
        self._counters: Counter[str] = wire.counters
        self._telemetry = telemetry
        self._flush_statustexts = flush_statustexts
        self.handlers = {
            "COMMAND_LONG": self.on_command_long,
            "COMMAND_INT": self.on_command_int,
            "SET_MODE": self.on_set_mode,
        }

    def on_command_long(self, link: Link, msg: Any) -> None:
        p5, p6 = msg.param5, msg.param6
        params = (msg.param1, msg.param2, msg.param3, msg.param4, p5, p6, msg.param7)
        if not self._command_target_ok(msg):
            return
        near_int32_max = _INT32_MAX_AS_FLOAT * (1 - 1e-7)
        if (
            near_int32_max <= p5 <= _INT32_MAX_AS_FLOAT
            and near_int32_max <= p6 <= _INT32_MAX_AS_FLOAT
        ):
            # PX4: INT32_MAX in a COMMAND_LONG is a COMMAND_INT sent by mistake
            self._ack(link, msg, msg.command, MavResult.DENIED)
            return
        self._command(link, msg, msg.command, params)

    def on_command_int(self, link: Link, msg: Any) -> None:
        if not self._command_target_ok(msg):
            return
        if msg.x == 0x7FF80000 and msg.y == 0x7FF80000:
            self._ack(link, msg, msg.command, MavResult.DENIED)  # PX4: a NaN sent as int
            return
        if msg.x == 2**31 - 1 and msg.y == 2**31 - 1:
            lat, lon = math.nan, math.nan
        else:
            lat, lon = msg.x / 1e7, msg.y / 1e7
        params = (msg.param1, msg.param2, msg.param3, msg.param4, lat, lon, msg.z)
        self._command(link, msg, msg.command, params)

    def _command_target_ok(self, msg: Any) -> bool:
        if msg.command in (
            ml.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
            ml.MAV_CMD_REQUEST_PROTOCOL_VERSION,
        ):
            ok = msg.target_system in (0, self._wire.system_id)  # broadcast, any component
        else:
            ok = msg.target_system == self._wire.system_id and msg.target_component in (
                0,
                COMPONENT_ID,
            )
        if not ok:
            self._counters[WireEvent.NOT_FOR_US] += 1
        return ok

    def _ack(self, link: Link, msg: Any, command: int, result: MavResult | int) -> None:
        ack = link.mav.command_ack_encode(
            command, int(result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        self._wire.send(link, ack)

    def _command(self, link: Link, msg: Any, command: int, p: tuple[float, ...]) -> None:
        """MAV_CMD_* with params ``p`` (param5/6 in degrees for COMMAND_INT)."""
        v = self._vehicle
        self._telemetry.invalidate()  # a command may change the status the replies carry
        if command == ml.MAV_CMD_COMPONENT_ARM_DISARM:
            arm = finite_int(p[0])
            if arm not in (0, 1):
                self._ack(link, msg, command, MavResult.DENIED)
                return
            force = finite_int(p[1]) == FORCE_ARM_MAGIC
            outcome = v.command_arm(arm == 1, force=force)
            self._flush_statustexts()  # PX4: "Armed by external command", then the ACK
            self._ack(link, msg, command, outcome.result)
        elif command == ml.MAV_CMD_DO_SET_MODE:
            base, main, sub = (finite_int(x) for x in p[:3])
            outcome = v.command_set_mode(base or 0, main or 0, sub or 0)
            for result in px4_set_mode_acks(outcome):
                self._ack(link, msg, command, result)
            self._flush_statustexts()
        elif command == ml.MAV_CMD_NAV_TAKEOFF:
            self._ack_outcome(link, msg, command, v.command_takeoff(float(p[6])))
        elif command == ml.MAV_CMD_NAV_LAND:
            self._ack_outcome(link, msg, command, v.command_land())
        elif command == ml.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._ack_outcome(link, msg, command, v.command_return_to_launch())
        elif command in _NAVIGATOR_COMMANDS:
            self._ack_outcome(link, msg, command, _NAVIGATOR_COMMANDS[command](v, p))
        elif command == ml.MAV_CMD_INJECT_FAILURE:
            unit, ftype, instance = (finite_int(x) for x in p[:3])
            outcome = v.command_inject_failure(
                -1 if unit is None else unit, -1 if ftype is None else ftype, instance or 0
            )
            self._ack_outcome(link, msg, command, outcome)
        elif command == ml.MAV_CMD_DO_LAND_START:
            # PX4's navigator: no landing sequence in the mission (we fly none), nothing to start
            self._ack(link, msg, command, MavResult.CANCELLED)
        elif command == ml.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._ack(link, msg, command, self._set_message_interval(link, p[0], p[1]))
        elif command == ml.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = finite_int(p[0])
            stream = link.streams.get(msg_id) if msg_id is not None else None
            interval = 0 if stream is None else stream.interval_us
            interval = max(-1, min(_INT32_MAX, interval))  # int32 on the wire
            reply_id = msg_id if msg_id is not None and 0 <= msg_id <= 0xFFFF else 0
            self._wire.send(link, link.mav.message_interval_encode(reply_id, interval))
            self._ack(link, msg, command, MavResult.ACCEPTED)
        elif command == ml.MAV_CMD_REQUEST_MESSAGE:
            self._ack(link, msg, command, self._request_message(link, finite_int(p[0])))
        elif command == ml.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(link, msg, command, self._request_message(link, 148))
        elif command == ml.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            self._ack(link, msg, command, self._request_message(link, ProtocolVersion.id))
        elif command == ml.MAV_CMD_GET_HOME_POSITION:
            self._ack(link, msg, command, self._request_message(link, 242))
        else:
            self._counters[WireEvent.COMMAND_UNSUPPORTED] += 1
            self._ack(link, msg, command, MavResult.UNSUPPORTED)

    def _ack_outcome(self, link: Link, msg: Any, command: int, outcome: CommandOutcome) -> None:
        self._ack(link, msg, command, outcome.result)
        self._flush_statustexts()  # PX4: the ACK, then the statustext (reference capture)

    def _set_message_interval(self, link: Link, p1: float, p2: float) -> MavResult:
        msg_id, interval = finite_int(p1), finite_int(p2)
        stream = link.streams.get(msg_id) if msg_id is not None else None
        if stream is None or interval is None or not -1 <= interval <= _INT32_MAX:
            return MavResult.FAILED  # PX4: set_message_interval failed (int32 interval)
        if interval == 0:
            interval = stream.default_us
        link.set_interval(stream.msg_id, interval, self._telemetry.t_us)
        return MavResult.ACCEPTED

    def _request_message(self, link: Link, msg_id: int | None) -> MavResult:
        """Send message ``msg_id`` once on ``link`` (PX4: DENIED if it cannot)."""
        encoder = self._telemetry.encoders.get(msg_id) if msg_id is not None else None
        if encoder is None:
            return MavResult.DENIED
        msg = encoder()
        if msg is None:
            return MavResult.DENIED  # e.g. HOME_POSITION before there is a home
        self._wire.send(link, msg)
        return MavResult.ACCEPTED

    def on_set_mode(self, link: Link, msg: Any) -> None:
        """SET_MODE (deprecated): DO_SET_MODE without an ACK, as PX4."""
        if msg.target_system != self._wire.system_id:
            self._counters[WireEvent.NOT_FOR_US] += 1
            return
        main, sub = (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF
        self._vehicle.command_set_mode(msg.base_mode, main, sub)
        self._flush_statustexts()
