"""What both directions of the wire share: ids, masks and PX4 constants, the events the
server counts, and the messages pymavlink 2.4.50's common dialect lacks or packs lossily."""

from __future__ import annotations

import math
import struct
from enum import StrEnum

from pymavlink.dialects.v20 import common as ml
from pymavlink.dialects.v20.common import MAVLink_message as Message

Address = tuple[str, int]
Vec3 = tuple[float, float, float]

COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_NED = 8
# SET_POSITION_TARGET_LOCAL_NED / POSITION_TARGET_LOCAL_NED type_mask bits
POS_IGNORE_XYZ = (1, 2, 4)
POS_IGNORE_VXYZ = (8, 16, 32)
POS_IGNORE_AXYZ = (64, 128, 256)
POS_FORCE_SET = 512
POS_IGNORE_YAW = 1024
POS_IGNORE_YAW_RATE = 2048


class WireEvent(StrEnum):
    """What ``SitlServer.counters`` counts (keys compare equal to their string values)."""

    DATAGRAM = "datagram"  # UDP datagrams received
    MESSAGE = "message"  # MAVLink messages decoded
    BAD_CRC = "bad_crc"
    BAD_PREFIX = "bad_prefix"  # bytes that are not the start of a MAVLink frame
    BAD_DATA = "bad_data"  # other framing errors (length, flags, payload)
    TRUNCATED = "truncated"  # a datagram ending inside a frame
    UNKNOWN_MESSAGE = "unknown_message"  # valid frame of an id the dialect lacks
    PARSER_ERROR = "parser_error"  # pymavlink raised: datagram dropped
    HANDLER_ERROR = "handler_error"  # a message made a handler raise: message dropped
    ENCODE_ERROR = "encode_error"  # a telemetry message could not be built: not sent
    NOT_FOR_US = "not_for_us"  # addressed to another system / component
    IGNORED = "ignored"  # a valid message this autopilot does not act on
    INVALID_SETPOINT = "invalid_setpoint"
    COMMAND_UNSUPPORTED = "command_unsupported"
    PARAM_REFUSED = "param_refused"
    PARAM_UNKNOWN = "param_unknown"
    SEND_ERROR = "send_error"
    LOCKSTEP_TIMEOUT = "lockstep_timeout"
    LOCKSTEP_FUTURE_STAMP = "lockstep_future_stamp"  # stamped later than any tick sent
    REALTIME_OVERRUN = "realtime_overrun"  # real time could not be kept: clock reset
    # signing (only with a key): verdicts on frames that parsed
    SIGNED = "signed"  # signed with our key, timestamp fresh: accepted
    UNSIGNED_ALLOWED = "unsigned_allowed"  # unsigned HEARTBEAT / RADIO_STATUS: accepted
    UNSIGNED = "unsigned"  # unsigned (or MAVLink 1) anything else: dropped
    BAD_SIGNATURE = "bad_signature"  # signed, but not with our key (or altered): dropped
    REPLAYED = "replayed"  # validly signed, timestamp not newer than its stream's: dropped


SIGNING_DROPS = frozenset({WireEvent.UNSIGNED, WireEvent.BAD_SIGNATURE, WireEvent.REPLAYED})


class ParamValueBytewise(ml.MAVLink_param_value_message):
    """PARAM_VALUE whose value field carries 4 raw bytes (PX4's bytewise encoding of an
    INT32: the integer's bits, not its value as a float). Packing the bytes directly
    keeps every bit pattern, including those that are signalling NaNs as a float."""

    def __init__(self, param_id: bytes, raw: bytes, param_type: int, count: int, index: int):
        super().__init__(param_id, struct.unpack("<f", raw)[0], param_type, count, index)
        self._raw = raw

    def pack(self, mav: ml.MAVLink, force_mavlink1: bool = False) -> bytes:
        payload = self._raw + struct.pack(
            "<HH16sB", self.param_count, self.param_index, self._param_id_raw, self.param_type
        )
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


class ProtocolVersion(Message):
    """PROTOCOL_VERSION (300), absent from pymavlink 2.4.50's common dialect."""

    id = 300
    msgname = "PROTOCOL_VERSION"
    crc_extra = 217
    unpacker = struct.Struct("<HHH8s8s")

    def __init__(self) -> None:
        Message.__init__(self, self.id, self.msgname)
        self._fieldnames = ["version", "min_version", "max_version"]
        self.version, self.min_version, self.max_version = 200, 100, 200

    def pack(self, mav: ml.MAVLink, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(self.version, self.min_version, self.max_version, b"", b"")
        return self._pack(mav, self.crc_extra, payload)


def payload(msg: Message) -> bytes:
    """The received payload (MAVLink 2 trailing-zero truncation undone by the caller)."""
    buf = msg.get_msgbuf()
    header = 10 if buf[0] == ml.PROTOCOL_MARKER_V2 else 6
    return bytes(buf[header : header + buf[1]])


def finite_int(value: float) -> int | None:
    """``round(value)`` for a finite float, None for NaN / inf (unused command params)."""
    if not math.isfinite(value):
        return None
    return round(value)


def masked(mask: int, bits: tuple[int, int, int], values: Vec3) -> Vec3:
    """``values`` with NaN where ``mask`` has the component's ignore bit."""
    return (
        math.nan if mask & bits[0] else values[0],
        math.nan if mask & bits[1] else values[1],
        math.nan if mask & bits[2] else values[2],
    )
