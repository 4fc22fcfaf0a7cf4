"""The offboard side's MAVLink link: the only ``offboard`` module that imports pymavlink.

``MavLink(url, estimator)`` opens the transport (mavutil), sends our HEARTBEAT at 1 Hz as
an onboard controller, learns the vehicle's ids from its heartbeat, and turns what it
receives into plain events (:class:`Heartbeat`, :class:`StateUpdate`, ...) so that no
pymavlink object leaves this module. Telemetry fields go to the injected
:class:`~offboard.telemetry.StateEstimator`. Malformed input never raises out of
:meth:`MavLink.poll`: it is counted in ``counters`` (:class:`LinkEvent`).

URLs: ``udpin://host:port`` (listen), ``udpout://host:port`` (send first), ``udp://``
(as MAVSDK: listen; empty host = all interfaces), ``tcp://host:port``,
``serial:///dev/ttyX:baud``.

MAVLink 2 signing (:class:`LinkSigning`, ``docs/signing.md``): everything we send is
signed; every frame received is checked before it is used, in the MAVLink C library's
order (signature, then the stream's timestamp). Wrongly signed and replayed frames are
always dropped; unsigned ones too unless ``require_signed`` is off. Drops are counted by
reason (``unsigned``, ``bad_signature``, ``replayed``). The check is this module's own,
not pymavlink's (which records a frame's timestamp before it verifies the signature)
nor the SITL's (the SITL shares no code with the controller side).
"""

from __future__ import annotations

import contextlib
import enum
import hashlib
import hmac
import math
import os
import socket
import struct
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, TypeVar

# pymavlink picks MAVLink 1 or 2 dialect modules from this variable when a dialect is set;
# ODOMETRY (id 331) exists only in MAVLink 2.
os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

from offboard.setpoints import (
    AttitudeSetpoint,
    PositionSetpoint,
    RatesSetpoint,
    Setpoint,
    TorqueSetpoint,
)
from offboard.state import VehicleState
from offboard.telemetry import StateEstimator

mavutil.set_dialect("common")
ml: Any = mavutil.mavlink

_T = TypeVar("_T")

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


_SIGNING_DROPS = frozenset({LinkEvent.UNSIGNED, LinkEvent.BAD_SIGNATURE, LinkEvent.REPLAYED})
SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01 UTC; signing timestamps count 10 us from it
_NEW_STREAM_MAX_AGE = 6_000_000  # 60 s in 10 us units (MAVLink signing spec)


@dataclass(frozen=True)
class LinkSigning:
    """MAVLink 2 signing of one link. ``secret_key``: the 32-byte key (never in repr);
    ``require_signed``: drop unsigned frames from the vehicle; ``link_id``: ours in the
    signature; ``initial_timestamp``: where our timestamps start at the earliest (10 us
    since 2015-01-01; the wall clock if later)."""

    secret_key: bytes = field(repr=False)
    require_signed: bool = True
    link_id: int = 0
    initial_timestamp: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.secret_key, bytes) or len(self.secret_key) != 32:
            raise ValueError("secret_key must be 32 bytes")  # its content stays out
        if not 0 <= self.link_id <= 255:
            raise ValueError(f"link_id must be in [0, 255], got {self.link_id}")
        if not 0 <= self.initial_timestamp < 1 << 48:
            raise ValueError("initial_timestamp must be in [0, 2^48)")


def _signing_now() -> int:
    return max(0, int((time.time() - SIGNING_EPOCH_UNIX_S) * 100_000))


class _SignatureCheck:
    """Verifies received frames (MAVLink C library order): signature, then the
    timestamp against the last accepted of the stream (link id, system, component); a
    new stream's first frame at most 60 s behind our time. Only accepted frames update
    the table and raise ``floor`` (our next timestamp is at least the newest seen)."""

    def __init__(self, key: bytes, require_signed: bool, initial_timestamp: int) -> None:
        self._key = key
        self._require_signed = require_signed
        self.floor_ts = initial_timestamp
        self.streams: dict[tuple[int, int, int], int] = {}

    def floor(self) -> int:
        return max(self.floor_ts, _signing_now())

    def check(self, frame: bytes | bytearray) -> LinkEvent:
        signed = (
            len(frame) >= 25 and frame[0] == 0xFD and bool(frame[2] & 0x01)
        )  # MAVLink 2 with the signed flag (MAVLink 1 cannot be signed)
        if not signed:
            return LinkEvent.UNSIGNED if self._require_signed else LinkEvent.UNSIGNED_ALLOWED
        data = bytes(frame)
        if not hmac.compare_digest(hashlib.sha256(self._key + data[:-6]).digest()[:6], data[-6:]):
            return LinkEvent.BAD_SIGNATURE
        timestamp = int.from_bytes(data[-12:-6], "little")
        stream = (data[-13], data[5], data[6])
        last = self.streams.get(stream)
        if last is None:
            if timestamp + _NEW_STREAM_MAX_AGE < self.floor():
                return LinkEvent.REPLAYED
        elif timestamp <= last:
            return LinkEvent.REPLAYED
        self.streams[stream] = timestamp
        self.floor_ts = max(self.floor_ts, timestamp)
        return LinkEvent.SIGNED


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


def mavutil_address(url: str) -> tuple[str, int | None]:
    """``(device, baud)`` for mavutil from one of our URL forms; ValueError otherwise."""
    forms = "udpin://, udpout://, udp://, tcp:// or serial://"
    scheme, sep, rest = url.partition("://")
    if not sep:
        raise ValueError(f"link URL {url!r}: expected {forms}")
    if scheme == "serial":
        device, _, baud = rest.rpartition(":")
        if not device or not baud.isdigit():
            raise ValueError(f"link URL {url!r}: expected serial:///dev/ttyX:baud")
        return device, int(baud)
    host, _, port = rest.rpartition(":")
    # a listening end may take port 0: the kernel picks a free one (MavLink.local_port)
    lowest = 0 if scheme in ("udpin", "udp") else 1
    if not port.isdigit() or not lowest <= int(port) < 65536:
        raise ValueError(f"link URL {url!r}: expected {scheme}://host:port")
    if scheme in ("udpin", "udp"):
        return f"udpin:{host or '0.0.0.0'}:{port}", None
    if scheme in ("udpout", "tcp"):
        return f"{scheme}:{host or '127.0.0.1'}:{port}", None
    raise ValueError(f"link URL {url!r}: unknown scheme {scheme!r}, expected {forms}")


STATUSTEXT_CHUNK = 50  # characters of text per STATUSTEXT
STATUSTEXT_MAX_CHUNKS = 20
STATUSTEXT_PENDING = 8  # chunked texts being put together at once
# SET_MESSAGE_INTERVAL's "disable this stream" (PX4 and ArduPilot).
STREAM_OFF_US = -1
# Streams PX4 sends on an onboard link by default that the offboard process never reads.
UNUSED_STREAMS = (
    ml.MAVLINK_MSG_ID_HIGHRES_IMU, ml.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
    ml.MAVLINK_MSG_ID_ATTITUDE_TARGET, ml.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    ml.MAVLINK_MSG_ID_VFR_HUD, ml.MAVLINK_MSG_ID_ALTITUDE, ml.MAVLINK_MSG_ID_GPS_RAW_INT,
    ml.MAVLINK_MSG_ID_SYSTEM_TIME, ml.MAVLINK_MSG_ID_MISSION_CURRENT,
    ml.MAVLINK_MSG_ID_SCALED_PRESSURE, ml.MAVLINK_MSG_ID_VIBRATION,
    ml.MAVLINK_MSG_ID_ESTIMATOR_STATUS, ml.MAVLINK_MSG_ID_DISTANCE_SENSOR,
)  # fmt: skip
# What carries the state without ODOMETRY: attitude (either form) and local position.
STATE_PAIR_STREAMS = (
    ml.MAVLINK_MSG_ID_ATTITUDE, ml.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
)  # fmt: skip
# the messages that carry the state, by name (what _decode_known reads)
STATE_MESSAGES = frozenset({"ODOMETRY", "ATTITUDE_QUATERNION", "ATTITUDE", "LOCAL_POSITION_NED"})
# request_telemetry's answers and their streams (the attitude one first)
TELEMETRY_STREAMS = {
    "odometry": (ml.MAVLINK_MSG_ID_ODOMETRY,),
    "local_position+attitude_quaternion": STATE_PAIR_STREAMS[1:],
    "local_position+attitude": (ml.MAVLINK_MSG_ID_ATTITUDE, ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
}


class MavLink:
    """One MAVLink connection to one vehicle. ``clock`` is wall monotonic seconds."""

    def __init__(
        self,
        url: str,
        estimator: StateEstimator,
        *,
        system_id: int = DEFAULT_SYSTEM_ID,
        tlog_path: Path | None = None,
        clock: Callable[[], float] = time.monotonic,
        signing: LinkSigning | None = None,
    ) -> None:
        device, baud = mavutil_address(url)
        self.url = url
        self.system_id = system_id  # ours: what the vehicle's GCS failsafe may watch
        self.estimator = estimator
        self.clock = clock
        self.counters: Counter[LinkEvent] = Counter()
        kwargs: dict[str, Any] = {
            "source_system": system_id,
            "source_component": MAV_COMP_ID_ONBOARD_COMPUTER,
            "dialect": "common",
            "autoreconnect": True,
        }
        if baud is not None:
            kwargs["baud"] = baud
        self.conn: Any = mavutil.mavlink_connection(device, **kwargs)
        self.conn.mav.robust_parsing = True
        # What we send goes through ``self.mav``. With signing it is a second MAVLink
        # instance that signs; ``conn.mav`` then only parses, without a key, so that
        # pymavlink's own check never runs and ours sees every frame.
        self.mav: Any = self.conn.mav
        self.signing = signing
        self._check: _SignatureCheck | None = None
        self._trusted_address: Any = None  # source of the last frame that passed the check
        if signing is not None:
            self._check = _SignatureCheck(
                signing.secret_key, signing.require_signed, signing.initial_timestamp
            )
            self.mav = ml.MAVLink(
                self.conn, srcSystem=system_id, srcComponent=MAV_COMP_ID_ONBOARD_COMPUTER
            )
            self.mav.signing.secret_key = signing.secret_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = signing.link_id
            self.mav.signing.timestamp = self._check.floor()
        # A UDP server link (udpin): we read its datagrams ourselves (see _recv_udp).
        self._udp_server = bool(getattr(self.conn, "udp_server", False)) and hasattr(
            self.conn, "port"
        )
        if self._udp_server:
            # a burst (telemetry after a stall, a flood) must queue, not drop in the kernel
            self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self._rx: Any = ml.MAVLink(
            None, srcSystem=system_id, srcComponent=MAV_COMP_ID_ONBOARD_COMPUTER
        )
        self._rx.robust_parsing = True  # parses only, without a key: _SignatureCheck checks
        self._rx_address: Any = None  # source of the datagram being decoded (UDP server)
        # received frames whose bookkeeping (tlog, mavutil's state) waits until our answer
        # has left: (wall time of arrival in us, message)
        self._unsettled: list[tuple[int, Any]] = []
        self.spin_missed = False  # the last poll spun, then had to sleep
        self._tlog: BinaryIO | None = None
        if tlog_path is not None:
            # mavutil logs what it receives on stream links; on a UDP server link we read
            # the datagrams ourselves and log them (_recv_udp). What we send: _log_sent.
            self.conn.setup_logfile(str(tlog_path), mode="wb")
            self._tlog = self.conn.logfile
            self.mav.set_send_callback(self._log_sent)
        self.target_system = 0
        self.target_component = 0
        self.vehicle: Heartbeat | None = None
        self._vehicle_address: Any = None  # pinned at the vehicle's first heartbeat
        self.statustexts: list[StatusText] = []
        self._text_chunks: dict[int, dict[int, str]] = {}  # STATUSTEXT id -> chunks so far
        self._next_heartbeat_s = -math.inf
        self.sent_setpoints = 0
        # SET_ATTITUDE_TARGET with an attitude carries its body rates (type_mask 0), or
        # ignores them (7): the autopilot profile's choice (``AutopilotProfile``)
        self.attitude_body_rates = True
        # which messages carry the state: all of them until request_telemetry chooses
        self.state_messages: frozenset[str] = STATE_MESSAGES
        self.timesync_rtt_s: list[float] = []
        self.timesync_offset_ns: float | None = None  # vehicle clock - our clock
        self._timesync_pending: dict[int, float] = {}

    # -- lifecycle ------------------------------------------------------------------------

    @property
    def local_port(self) -> int | None:
        """The UDP port a listening link (udpin) is bound to; None on other links."""
        return int(self.conn.port.getsockname()[1]) if self._udp_server else None

    def close(self) -> None:
        self._settle_received()
        with contextlib.suppress(OSError):
            self.conn.close()
        if self._tlog is not None and not self._tlog.closed:
            self._tlog.close()

    def _log_sent(self, msg: Any, *_: Any) -> None:
        self._settle_received()  # the tlog keeps the order: what we answered, then the answer
        if self._tlog is not None and not self._tlog.closed:
            usec = int(time.time() * 1.0e6)
            self._tlog.write(struct.pack(">Q", usec) + msg.get_msgbuf())

    # -- receiving ------------------------------------------------------------------------

    def poll(self, timeout_s: float = 0.0, spin_s: float = 0.0) -> list[Event]:
        """Everything that arrived (waiting up to ``timeout_s`` for the first), as events.
        Sends our heartbeat when due. Never raises on bad input. ``spin_s``: look without
        sleeping this long first (lockstep: an answer due within a fraction of a
        millisecond then costs its sender no wake-up of a sleeping process)."""
        self._settle_received()
        self.heartbeat_if_due()
        events: list[Event] = []
        start = self.clock()
        deadline = start + timeout_s
        spin_until = start + min(spin_s, timeout_s)
        self.spin_missed = False
        while True:
            if self._udp_server:
                got = self._recv_udp()
                if got is not None:
                    events += got
                    continue
                msg = None
            else:
                try:
                    msg = self.conn.recv_msg()
                except Exception:  # pymavlink raises on some garbage even with robust parsing
                    self.counters[LinkEvent.PARSER_ERROR] += 1
                    msg = None
            if msg is None:
                now = self.clock()
                if events:
                    return events
                if now >= spin_until:
                    # the wait outlasted the spin, whether it sleeps now or has timed out
                    # (on a loaded machine the spin itself can run past the deadline)
                    self.spin_missed = spin_until > start  # a spin was granted
                if now >= deadline:
                    return events
                if now < spin_until:
                    continue
                self._wait_readable(min(0.01, max(0.0, deadline - now)))
                continue
            if not self._from_vehicle_address():
                continue
            event = self._decode(msg)
            if event is not None:
                events.append(event)

    def _recv_udp(self) -> list[Event] | None:
        """One datagram of a UDP server link as events (None: nothing to read). Once the
        vehicle is pinned, datagrams from any other address are counted and dropped
        before parsing; each datagram is parsed on its own (a cut frame cannot swallow
        the next datagram), and is logged to the tlog."""
        conn = self.conn
        try:
            data, addr = conn.port.recvfrom(65535)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:  # e.g. ECONNREFUSED after an ICMP error: nothing to read
            return None
        if self._vehicle_address is not None and addr != self._vehicle_address:
            self.counters[LinkEvent.FOREIGN_ADDRESS] += 1
            return []
        if self._vehicle_address is None:
            # not pinned yet: answer everyone heard (as mavutil would)
            conn.clients.add(addr)
            conn.clients_last_alive[addr] = time.time()
        rx = self._rx
        rx.buf = bytearray()
        rx.buf_index = 0
        rx.expected_length = ml.HEADER_LEN_V1 + 2
        rx.have_prefix_error = False
        try:
            msgs = rx.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some garbage even with robust parsing
            self.counters[LinkEvent.PARSER_ERROR] += 1
            return []
        events: list[Event] = []
        self._rx_address = addr
        arrival_us = int(time.time() * 1.0e6) & ~3  # as mavutil's recv_msg stamps the tlog
        try:
            for msg in msgs:
                if msg.get_type() != "BAD_DATA":
                    self._unsettled.append((arrival_us, msg))
                event = self._decode(msg)
                if event is not None:
                    events.append(event)
        finally:
            self._rx_address = None
        return events

    def _settle_received(self) -> None:
        """The bookkeeping of what arrived, off the telemetry -> setpoint path: the tlog
        entry (stamped with the arrival) and mavutil's per-system state (as recv_msg)."""
        if not self._unsettled:
            return
        pending, self._unsettled = self._unsettled, []
        tlog = self._tlog if self._tlog is not None and not self._tlog.closed else None
        for usec, msg in pending:
            if tlog is not None:
                tlog.write(struct.pack(">Q", usec) + msg.get_msgbuf())
            with contextlib.suppress(Exception):
                self.conn.post_message(msg)

    def _pin_vehicle_address(self) -> None:
        if self._udp_server:
            addr = self._rx_address
            self._vehicle_address = addr
            if addr is not None:
                # from now on we send to the vehicle only
                self.conn.clients = {addr}
                self.conn.clients_last_alive = {addr: time.time()}
        else:
            self._vehicle_address = getattr(self.conn, "last_address", None)

    def _from_vehicle_address(self) -> bool:
        """On a UDP server link pymavlink answers whoever sent last: once the vehicle is
        known, its address is pinned, so a stranger on our port can neither be heard nor
        redirect our setpoints to itself."""
        source = getattr(self.conn, "last_address", None)
        if source is None or self._vehicle_address is None or source == self._vehicle_address:
            return True
        self.conn.last_address = self._vehicle_address
        self.counters[LinkEvent.FOREIGN_ADDRESS] += 1
        return False

    def _wait_readable(self, timeout_s: float) -> None:
        fd = getattr(self.conn, "fd", None)
        if fd is None or timeout_s <= 0:
            if timeout_s > 0:
                time.sleep(min(timeout_s, 0.001))
            return
        import select

        try:
            select.select([fd], [], [], timeout_s)
        except (OSError, ValueError):
            time.sleep(min(timeout_s, 0.001))

    def _decode(self, msg: Any) -> Event | None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.counters[LinkEvent.BAD_DATA] += 1
            return None
        if self._check is not None:
            verdict = self._check.check(msg.get_msgbuf())
            self.counters[verdict] += 1
            if verdict in _SIGNING_DROPS:
                # mavutil already answers whoever sent it: point it back at the vehicle
                if self._trusted_address is not None:
                    self.conn.last_address = self._trusted_address
                return None
            if verdict is LinkEvent.SIGNED:
                self._trusted_address = getattr(self.conn, "last_address", None)
        self.counters[LinkEvent.MESSAGE] += 1
        try:
            return self._decode_known(kind, msg)
        except (AttributeError, TypeError, ValueError, IndexError, OverflowError):
            self.counters[LinkEvent.DECODE_ERROR] += 1
            return None

    def _from_vehicle(self, msg: Any) -> bool:
        if self.target_system and msg.get_srcSystem() != self.target_system:
            self.counters[LinkEvent.NOT_FROM_VEHICLE] += 1
            return False
        return self.target_system != 0

    def _decode_known(self, kind: str, msg: Any) -> Event | None:
        if kind == "HEARTBEAT":
            if (
                msg.type in (MAV_TYPE_ONBOARD_CONTROLLER, 6)
                or msg.autopilot == MAV_AUTOPILOT_INVALID
            ):
                return None  # a GCS or companion, not a vehicle
            hb = Heartbeat(msg.get_srcSystem(), msg.get_srcComponent(), msg.type, msg.autopilot,
                           msg.base_mode, msg.custom_mode, msg.system_status)  # fmt: skip
            if self.target_system == 0:
                self.target_system, self.target_component = hb.system_id, hb.component_id
                self._pin_vehicle_address()
            if hb.system_id != self.target_system:
                self.counters[LinkEvent.NOT_FROM_VEHICLE] += 1
                return None
            self.vehicle = hb
            return hb
        if not self._from_vehicle(msg):
            return None
        est = self.estimator
        if kind in STATE_MESSAGES and kind not in self.state_messages:
            return None  # a stream beside the one chosen (request_telemetry)
        if kind == "ODOMETRY":
            state = est.on_odometry(
                msg.time_usec, msg.frame_id, msg.child_frame_id, (msg.x, msg.y, msg.z),
                (msg.vx, msg.vy, msg.vz), tuple(msg.q), (msg.rollspeed, msg.pitchspeed, msg.yawspeed),
            )  # fmt: skip
            return None if state is None else StateUpdate(state, msg.time_usec // 1000)
        if kind == "ATTITUDE_QUATERNION":
            est.on_attitude_quaternion(msg.time_boot_ms, (msg.q1, msg.q2, msg.q3, msg.q4),
                                       (msg.rollspeed, msg.pitchspeed, msg.yawspeed))  # fmt: skip
            return None
        if kind == "ATTITUDE":
            est.on_attitude(msg.time_boot_ms, msg.roll, msg.pitch, msg.yaw,
                            (msg.rollspeed, msg.pitchspeed, msg.yawspeed))  # fmt: skip
            return None
        if kind == "LOCAL_POSITION_NED":
            state = est.on_local_position_ned(msg.time_boot_ms, (msg.x, msg.y, msg.z),
                                              (msg.vx, msg.vy, msg.vz))  # fmt: skip
            return None if state is None else StateUpdate(state, msg.time_boot_ms)
        if kind == "STATUSTEXT":
            return self._on_statustext(msg.severity, str(msg.text), msg.id, msg.chunk_seq)
        if kind == "COMMAND_ACK":
            return CommandAck(msg.command, msg.result)
        if kind == "EXTENDED_SYS_STATE":
            return LandedState(msg.landed_state)
        if kind == "GLOBAL_POSITION_INT":
            return GlobalPosition(msg.alt * 1e-3, msg.relative_alt * 1e-3)
        if kind == "PARAM_VALUE":
            name = (
                msg.param_id.decode("ascii", "replace")
                if isinstance(msg.param_id, bytes)
                else str(msg.param_id)
            )
            return ParamValue(name.rstrip("\x00"), float(msg.param_value), int(msg.param_type))
        if kind == "TIMESYNC":
            self._on_timesync(msg.tc1, msg.ts1)
        return None

    def _on_statustext(
        self, severity: int, text: str, text_id: int, chunk_seq: int
    ) -> StatusText | None:
        """A text over 50 characters arrives as chunks of one ``id`` (``chunk_seq`` 0, 1,
        ...), the last one shorter than 50; ``id`` 0 is a text of one chunk. A chunk lost
        on the way leaves a gap, marked, rather than a text cut to its tail."""
        if text_id != 0:
            parts = self._text_chunks.pop(text_id, {})
            parts[chunk_seq] = text
            if len(text) == STATUSTEXT_CHUNK and len(parts) < STATUSTEXT_MAX_CHUNKS:
                self._text_chunks[text_id] = parts
                while len(self._text_chunks) > STATUSTEXT_PENDING:
                    del self._text_chunks[
                        next(iter(self._text_chunks))
                    ]  # the oldest, never finished
                return None
            text = "".join(parts.get(seq, "[...]") for seq in range(max(parts) + 1))
        status = StatusText(severity, text.rstrip("\t\x00 "))
        self.statustexts.append(status)
        return status

    # -- sending --------------------------------------------------------------------------

    def _send(self, send: Callable[..., None], *args: Any) -> bool:
        if self._check is not None:
            # pymavlink adds 1 per frame; the wall clock (and the vehicle's) may be ahead
            floor = self._check.floor()
            if self.mav.signing.timestamp < floor:
                self.mav.signing.timestamp = floor
        try:
            send(*args)
            return True
        except OSError:
            self.counters[LinkEvent.SEND_ERROR] += 1
            return False
        finally:
            self._settle_received()

    def heartbeat_if_due(self) -> None:
        now = self.clock()
        if now >= self._next_heartbeat_s:
            self._next_heartbeat_s = now + 1.0
            self._send(
                self.mav.heartbeat_send, MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, 4
            )  # fmt: skip  (MAV_STATE_ACTIVE)

    def send_command_long(
        self, command: int, params: tuple[float, ...], confirmation: int = 0
    ) -> bool:
        p = tuple(params) + (0.0,) * (7 - len(params))
        return self._send(self.mav.command_long_send, self.target_system,
                          self.target_component, command, confirmation, *p)  # fmt: skip

    def command_long(
        self,
        command: int,
        params: tuple[float, ...],
        *,
        timeout_s: float = 1.0,
        retries: int = 3,
        on_event: Callable[[Event], None] | None = None,
        while_waiting: Callable[[], None] | None = None,
    ) -> int | None:
        """Send a COMMAND_LONG and wait (wall ``timeout_s`` per try) for its ACK, re-sending
        with the confirmation counter raised; returns MAV_RESULT, or None after ``retries``
        unanswered tries. Other events go to ``on_event`` while waiting (keep a lockstep
        peer answered through it); ``while_waiting`` runs every 20 ms or sooner (keep a
        setpoint stream going)."""

        def send(attempt: int) -> None:
            self.send_command_long(command, params, confirmation=attempt)

        def answer(event: Event) -> tuple[bool, int | None]:
            if isinstance(event, CommandAck) and event.command == command:
                # IN_PROGRESS is ours but not the answer: the final ACK follows
                return True, None if event.result == MAV_RESULT_IN_PROGRESS else event.result
            return False, None

        return self._request(send, answer, timeout_s, retries, on_event, while_waiting)

    def _request(
        self,
        send: Callable[[int], object],
        answer: Callable[[Event], tuple[bool, _T | None]],
        timeout_s: float,
        retries: int,
        on_event: Callable[[Event], None] | None,
        while_waiting: Callable[[], None] | None,
    ) -> _T | None:
        """``send(attempt)`` until the answer arrives (wall ``timeout_s`` per try,
        ``retries`` tries); the value, or None. ``answer(event)`` says whether an event
        is ours and the value it carries (None: ours, not final). Every other event goes
        to ``on_event``, also what came after the answer in the same batch (a lockstep
        vehicle waits for the answer to an ODOMETRY of it)."""
        for attempt in range(retries):
            if attempt:
                self.counters[LinkEvent.COMMAND_RETRY] += 1
            send(attempt)
            deadline = self.clock() + timeout_s
            while self.clock() < deadline:
                value: _T | None = None
                for event in self.poll(min(0.02, max(0.0, deadline - self.clock()))):
                    ours, got = answer(event) if value is None else (False, None)
                    if ours:
                        value = got
                    elif on_event is not None:
                        on_event(event)
                if value is not None:
                    return value
                if while_waiting is not None:
                    while_waiting()
        self.counters[LinkEvent.COMMAND_TIMEOUT] += 1
        return None

    def _await_param(
        self,
        send: Callable[[], bool],
        name: str,
        *,
        timeout_s: float = 1.0,
        retries: int = 3,
        on_event: Callable[[Event], None] | None = None,
        while_waiting: Callable[[], None] | None = None,
    ) -> float | None:
        """``send`` (a request naming ``name``) until its PARAM_VALUE arrives, as
        :meth:`command_long` waits for an ACK; the value, or None after ``retries``."""

        def answer(event: Event) -> tuple[bool, float | None]:
            if isinstance(event, ParamValue) and event.name == name:
                return True, event.value
            return False, None

        return self._request(
            lambda attempt: send(), answer, timeout_s, retries, on_event, while_waiting
        )

    def read_param(self, name: str, **kwargs: Any) -> float | None:
        """PARAM_REQUEST_READ of ``name`` (at most 16 characters); its value, or None."""

        def send() -> bool:
            return self._send(self.mav.param_request_read_send, self.target_system,
                              self.target_component, name.encode("ascii"), -1)  # fmt: skip

        return self._await_param(send, name, **kwargs)

    def set_param(self, name: str, value: float, param_type: int, **kwargs: Any) -> float | None:
        """PARAM_SET; the value the vehicle answers with (what it now holds), or None."""

        def send() -> bool:
            return self._send(self.mav.param_set_send, self.target_system, self.target_component,
                              name.encode("ascii"), float(value), param_type)  # fmt: skip

        return self._await_param(send, name, **kwargs)

    def request_message_interval(self, msg_id: int, rate_hz: float, **kwargs: Any) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL at ``rate_hz`` (0: off); True if accepted."""
        interval_us = round(1e6 / rate_hz) if rate_hz > 0 else STREAM_OFF_US
        result = self.command_long(ml.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval_us), **kwargs)
        return result == MAV_RESULT_ACCEPTED

    def silence_unused_streams(self, telemetry: str, **kwargs: Any) -> list[str]:
        """Turn off the vehicle's streams on this link that nothing here reads
        (``UNUSED_STREAMS``, and the attitude/position pair when ODOMETRY carries the
        state); returns the names of those the vehicle turned off. Every stream left
        costs a decode per message on the companion computer and, in lockstep, on the
        vehicle's side of each round trip."""
        unused = UNUSED_STREAMS + (STATE_PAIR_STREAMS if telemetry == "odometry" else ())
        # read once, at takeoff (the home altitude): 1 Hz is plenty
        self.request_message_interval(ml.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 1.0, **kwargs)
        return [ml.mavlink_map[msg_id].msgname for msg_id in unused
                if self.request_message_interval(msg_id, 0.0, **kwargs)]  # fmt: skip

    def set_state_rate(self, telemetry: str, rate_hz: float, **kwargs: Any) -> bool:
        """The rate of the stream(s) that carry the state (``request_telemetry``'s answer)."""
        ids = TELEMETRY_STREAMS.get(telemetry, ())
        return all([self.request_message_interval(msg_id, rate_hz, **kwargs) for msg_id in ids])

    def request_telemetry(self, rate_hz: float, *, odometry: bool = True, **kwargs: Any) -> str:
        """ODOMETRY at ``rate_hz`` (unless ``odometry`` is off), else LOCAL_POSITION_NED
        with ATTITUDE_QUATERNION, or ATTITUDE if that is refused; returns which (a key of
        ``TELEMETRY_STREAMS``, or "none")."""
        chosen = "none"
        if odometry and self.request_message_interval(
            ml.MAVLINK_MSG_ID_ODOMETRY, rate_hz, **kwargs
        ):
            chosen = "odometry"
        else:
            ok_pos = self.request_message_interval(
                ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED, rate_hz, **kwargs
            )
            for telemetry in ("local_position+attitude_quaternion", "local_position+attitude"):
                if self.request_message_interval(
                    TELEMETRY_STREAMS[telemetry][0], rate_hz, **kwargs
                ):
                    chosen = telemetry if ok_pos else "none"
                    break
        if chosen != "none":
            # one source of the state: a second one (PX4 streams LOCAL_POSITION_NED beside
            # ODOMETRY) would be read as thousands of duplicate samples a flight
            self.state_messages = frozenset(
                ml.mavlink_map[msg_id].msgname for msg_id in TELEMETRY_STREAMS[chosen]
            )
        return chosen

    def send_setpoint(self, time_boot_ms: int, setpoint: Setpoint) -> bool:
        """The setpoint's message, stamped ``time_boot_ms`` (the lockstep answer)."""
        ok = False
        if isinstance(setpoint, AttitudeSetpoint | RatesSetpoint):
            ok = self.send_attitude_target(time_boot_ms, setpoint)
        elif isinstance(setpoint, TorqueSetpoint):
            ok = self.send_actuator_control_target(time_boot_ms * 1000, setpoint)
        elif isinstance(setpoint, PositionSetpoint):
            ok = self.send_position_setpoint(time_boot_ms, setpoint)
        self.sent_setpoints += ok
        return ok

    def send_attitude_target(self, time_boot_ms: int, sp: AttitudeSetpoint | RatesSetpoint) -> bool:
        """SET_ATTITUDE_TARGET: attitude + thrust, with the body rates unless
        ``attitude_body_rates`` is off (then ignored by the type_mask), or (RatesSetpoint)
        body rates + thrust with the attitude ignored."""
        rates = [float(x) for x in sp.body_rates_frd]
        if isinstance(sp, AttitudeSetpoint):
            mask = 0 if self.attitude_body_rates else ATT_IGNORE_BODY_RATES
            q = [float(x) for x in sp.q_ned_frd]
        else:
            mask, q = ATT_IGNORE_ATTITUDE, [1.0, 0.0, 0.0, 0.0]
        return self._send(self.mav.set_attitude_target_send, time_boot_ms & 0xFFFFFFFF,
                          self.target_system, self.target_component, mask, q, *rates,
                          float(sp.thrust_norm))  # fmt: skip

    def send_actuator_control_target(self, time_usec: int, sp: TorqueSetpoint) -> bool:
        """SET_ACTUATOR_CONTROL_TARGET group 0: roll, pitch, yaw torque, thrust."""
        controls = [float(x) for x in sp.torque_norm_frd] + [float(sp.thrust_norm)] + [0.0] * 4
        return self._send(self.mav.set_actuator_control_target_send, time_usec, 0,
                          self.target_system, self.target_component, controls)  # fmt: skip

    def send_position_setpoint(self, time_boot_ms: int, sp: PositionSetpoint) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED with position, velocity, acceleration, yaw, yaw rate."""
        return self._send(
            self.mav.set_position_target_local_ned_send, time_boot_ms & 0xFFFFFFFF,
            self.target_system, self.target_component, MAV_FRAME_LOCAL_NED, POS_USE_ALL,
            *(float(x) for x in sp.pos_ned_m), *(float(x) for x in sp.vel_ned_m_s),
            *(float(x) for x in sp.acc_ned_m_s2), float(sp.yaw_ned_rad), float(sp.yaw_rate_ned_rad_s),
        )  # fmt: skip

    def send_position_target_local_ned(
        self, time_boot_ms: int, pos_ned_m: tuple[float, float, float], yaw_ned_rad: float
    ) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED: position + yaw only."""
        return self._send(
            self.mav.set_position_target_local_ned_send, time_boot_ms & 0xFFFFFFFF,
            self.target_system, self.target_component, MAV_FRAME_LOCAL_NED, POS_USE_POSITION_YAW,
            *pos_ned_m, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw_ned_rad, 0.0,
        )  # fmt: skip

    # -- time sync ------------------------------------------------------------------------

    def send_timesync(self) -> None:
        """TIMESYNC request; the answer updates ``timesync_rtt_s`` and the offset."""
        now_ns = time.monotonic_ns()
        self._timesync_pending[now_ns] = self.clock()
        if len(self._timesync_pending) > 16:
            self._timesync_pending.pop(next(iter(self._timesync_pending)))
        self._send(self.mav.timesync_send, 0, now_ns)

    def _on_timesync(self, tc1: int, ts1: int) -> None:
        if tc1 == 0:  # a request from the vehicle: answer with our time
            self._send(self.mav.timesync_send, time.monotonic_ns(), ts1)
            return
        if ts1 not in self._timesync_pending:
            return
        self._timesync_pending.pop(ts1)
        now_ns = time.monotonic_ns()
        rtt_ns = now_ns - ts1
        self.timesync_rtt_s.append(rtt_ns * 1e-9)
        # Vehicle time at the midpoint of the exchange minus ours then.
        self.timesync_offset_ns = tc1 - (ts1 + rtt_ns / 2.0)

    def one_way_latency_s(self) -> float:
        """Half the median of the last TIMESYNC round trips (0 before any)."""
        recent = sorted(self.timesync_rtt_s[-9:])
        return 0.5 * recent[len(recent) // 2] if recent else 0.0

    @property
    def signing_timestamp(self) -> int:
        """Our next signing timestamp (0 without signing): store it at exit."""
        if self._check is None:
            return 0
        return max(int(self.mav.signing.timestamp), self._check.floor())

    def link_figures(self) -> dict[str, Any]:
        rtt = sorted(self.timesync_rtt_s)
        signing = self.signing
        return {
            "url": self.url,
            "signing": {
                "enabled": signing is not None,
                "require_signed_telemetry": signing is not None and signing.require_signed,
                "link_id": None if signing is None else signing.link_id,
            },
            "counters": {event.value: self.counters[event] for event in LinkEvent},
            "setpoints_sent": self.sent_setpoints,
            "timesync_rtt_ms_median": 1e3 * rtt[len(rtt) // 2] if rtt else None,
            "timesync_samples": len(rtt),
            "timesync_offset_s": None
            if self.timesync_offset_ns is None
            else self.timesync_offset_ns * 1e-9,
        }
