"""The SITL vehicle's MAVLink 2 wire, spoken the way PX4 SITL speaks it.

Two UDP links, as PX4 SITL opens them (``px4-rc.mavlink``):

- ``api`` (offboard API: MAVSDK, our offboard process): sends to ``host:14540 + N``
  from local port ``14580 + N``;
- ``gcs`` (ground station: QGroundControl, MAVProxy): sends to ``host:14550`` from local
  port ``18570 + N`` (PX4 does not shift the GCS port with the instance: every instance
  reaches the ground station on 14550, told apart by its system id ``N + 1``).

Each link answers its peer at the address the peer's packets come from. One
non-blocking socket per link, one ``select()`` loop, no threads. Messages are encoded
with pymavlink (dialect common, MAVLink 2) and sent from system / component ``N+1`` / 1.

Time is simulated time: every rate below, every ``time_boot_ms`` and every TIMESYNC is
in vehicle time. ``run()`` either follows the wall clock times ``speed`` (real time) or
runs in lockstep with the api peer (``docs/lockstep.md``, ``sitl_plant.lockstep``).

The wire contents, PX4's measured behaviour they copy and the deviations:
``docs/sitl-wire.md``. This is the only ``sitl_plant`` module that imports pymavlink.

MAVLink 2 signing (``SitlWireConfig.signing_key``, ``docs/signing.md``): with a key the
vehicle signs every frame it sends (one link id per link) and drops every received frame
that is not signed with the key, except unsigned HEARTBEAT and RADIO_STATUS, counting the
drops by reason (``unsigned``, ``bad_signature``, ``replayed``). The check is ours, in the
MAVLink C library's order (signature first, then the stream's timestamp), not pymavlink's,
which records a frame's timestamp before it has checked the signature.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import math
import select
import socket
import struct
import sys
import time
from collections import Counter, deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from enum import StrEnum
from functools import partial
from typing import TYPE_CHECKING, Any, ClassVar

from pymavlink.dialects.v20 import common as ml
from pymavlink.dialects.v20.common import MAVLink_message as Message

from sitl_plant.commander import CommandOutcome, MavResult, px4_set_mode_acks
from sitl_plant.lockstep import MAX_LOCKSTEP_SPIN_S, SPIN_BACKOFF_WAITS, GateEvent, LockstepGate
from sitl_plant.params import ParamEntry, ParamType
from sitl_plant.quat import qeuler_zyx, qrotate, qrotate_inverse, qyaw

if TYPE_CHECKING:
    from sitl_plant.vehicle import Vehicle

Address = tuple[str, int]
Vec3 = tuple[float, float, float]

COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1
MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT_PX4 = 12
# AUTOPILOT_VERSION of the reference PX4 v1.18 SIH capture
PX4_CAPABILITIES = 0xE8FF
PX4_FLIGHT_SW_VERSION = 0xFF
PX4_OS_SW_VERSION = 0x06122CFF
PX4_CUSTOM_VERSION = (0, 0, 0, 111, 59, 62, 231, 2)
# SYS_STATUS sensor bits PX4 SIH reports once its estimator has converged (reference
# 'sys_status_ready'); PREARM_CHECK is added once the vehicle could arm.
SENSORS_PRESENT = 0x0300402F
SENSORS_ENABLED = 0x0301402F
SENSORS_HEALTH = 0x0320C83F
SENSOR_PREARM_CHECK = 0x10000000
# HIGHRES_IMU.fields_updated: accel, gyro, mag, abs pressure, pressure alt, temperature
HIGHRES_IMU_FIELDS = 0x1BFF
# Earth magnetic field at the default home (Zurich), NED, gauss (reference HIGHRES_IMU)
MAG_NED_GAUSS = (0.216, 0.008, 0.424)
PWM_DISARMED = 900  # PWM_MAIN_DISn: what PX4 SITL shows for idle / unused outputs
PWM_MIN, PWM_MAX = 1000, 2000
MAX_DATAGRAM_BYTES = 1400  # fits an Ethernet MTU: a ground station may be on another host
SERVO_CHANNELS = 16
# ODOMETRY covariances: a converged EKF's diagonals (reference capture), upper triangle
# (indices 0, 6, 11, 15, 18, 20 are the diagonal of x, y, z, roll, pitch, yaw)
_POSE_COV = [0.0] * 21
_POSE_COV[0], _POSE_COV[6], _POSE_COV[11] = 0.0434, 0.0434, 0.0048  # x, y, z (m^2)
_POSE_COV[15], _POSE_COV[18], _POSE_COV[20] = 4.0e-4, 4.0e-4, 0.0353  # roll, pitch, yaw (rad^2)
_VEL_COV = [0.0] * 21
_VEL_COV[0], _VEL_COV[6], _VEL_COV[11] = 0.0127, 0.0125, 0.0011  # vx, vy, vz (m^2/s^2)
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_NED = 8
MAV_ESTIMATOR_TYPE_AUTOPILOT = 8
# type_mask bits
ATT_IGNORE_ROLL_RATE = 1
ATT_IGNORE_PITCH_RATE = 2
ATT_IGNORE_YAW_RATE = 4
ATT_THRUST_BODY_SET = 32
ATT_IGNORE_THRUST = 64
ATT_IGNORE_ATTITUDE = 128
POS_IGNORE_XYZ = (1, 2, 4)
POS_IGNORE_VXYZ = (8, 16, 32)
POS_IGNORE_AXYZ = (64, 128, 256)
POS_FORCE_SET = 512
POS_IGNORE_YAW = 1024
POS_IGNORE_YAW_RATE = 2048
FORCE_ARM_MAGIC = 21196
_INT32_MAX_AS_FLOAT = float(2**31)  # float32(INT32_MAX) rounds to 2^31
_INT32_MAX = 2**31 - 1
PEER_SILENT_S = 5.0  # wall seconds of silence before another address may take a link over

_ODOMETRY = ml.MAVLINK_MSG_ID_ODOMETRY

# MAVLink 2 signing
SIGNING_EPOCH_UNIX_S = 1420070400  # signing timestamps: 10 us units since 2015-01-01 UTC
SIGNATURE_LEN = 13  # link id (1), timestamp (6), signature (6)
NEW_STREAM_MAX_AGE = 6_000_000  # 60 s in 10 us: an older first frame of a stream is stale
# Accepted unsigned even with a key (PX4's and ArduPilot's allowlists share these two):
# discovery and radio modems that cannot sign. They never move a link's peer address.
UNSIGNED_ALLOWED_IDS = frozenset({ml.MAVLINK_MSG_ID_HEARTBEAT, ml.MAVLINK_MSG_ID_RADIO_STATUS})
SIGNING_WARN_INTERVAL_S = 1.0  # at most one stderr warning per drop reason per second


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


_SIGNING_DROPS = frozenset({WireEvent.UNSIGNED, WireEvent.BAD_SIGNATURE, WireEvent.REPLAYED})


# ---------------------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SitlWireConfig:
    """Where and how the SITL talks. Ports left None follow PX4 SITL for ``instance``:
    api remote ``14540 + N`` (local ``14580 + N``), gcs remote ``14550`` (local
    ``18570 + N``); system id ``N + 1``. A local port of 0 lets the OS choose."""

    host: str = "127.0.0.1"  # where the default peers are
    bind_host: str = "0.0.0.0"  # local address of both sockets (PX4 binds all)
    instance: int = 0
    api_port: int | None = None
    gcs_port: int | None = None
    api_local_port: int | None = None
    gcs_local_port: int | None = None
    gcs_enabled: bool = True
    lockstep: bool = False
    lockstep_period_s: float = 0.01  # vehicle advance per lockstep tick (s)
    lockstep_timeout_s: float = 2.0  # wall clock, once the peer has answered once
    # wait for the answer without sleeping this long (wall) first: a peer that answers
    # within it then costs no wake-up of a sleeping process (docs/lockstep.md)
    lockstep_spin_s: float = 0.0
    lockstep_resend_s: float = 0.5  # wall clock: re-send while waiting
    speed_factor: float = 1.0  # real time: simulated seconds per wall second
    realtime_step_s: float = 0.004  # real time: vehicle advance per step (s)
    max_catch_up_s: float = 0.25  # real time: farther behind than this, the clock resets
    params_per_pass: int = 20  # PARAM_VALUE burst per loop pass and link (PX4 paces too)
    gcs_quiet_in_lockstep: bool = True  # lockstep: gcs link sends HEARTBEAT only till heard
    # MAVLink 2 signing: the 32-byte secret (None: no signing; never in repr) and where
    # the signing timestamps start at the earliest (10 us since 2015; the wall clock if
    # later), so that a restart never reuses one (``docs/signing.md``)
    signing_key: bytes | None = field(default=None, repr=False)
    signing_initial_timestamp: int = 0

    def __post_init__(self) -> None:
        if self.signing_key is not None and (
            not isinstance(self.signing_key, bytes) or len(self.signing_key) != 32
        ):
            raise ValueError("signing_key must be 32 bytes")  # its content stays out
        if not 0 <= self.signing_initial_timestamp < 1 << 48:
            raise ValueError(
                f"signing_initial_timestamp must be in [0, 2^48), got {self.signing_initial_timestamp!r}"
            )
        if not 0 <= self.instance <= 250:
            raise ValueError(f"instance must be in [0, 250], got {self.instance}")
        for name in ("api_port", "gcs_port", "api_local_port", "gcs_local_port"):
            port = getattr(self, name)
            if port is not None and not 0 <= port <= 65535:
                raise ValueError(f"{name} must be a UDP port, got {port}")
        period_us = self.lockstep_period_s * 1e6
        if not (period_us >= 1000 and abs(period_us - round(period_us / 1000) * 1000) < 1e-6):
            raise ValueError(
                f"lockstep_period_s must be a positive multiple of 1 ms (time_boot_ms "
                f"resolution), got {self.lockstep_period_s!r}"
            )
        if not self.lockstep_timeout_s > 0 or not self.lockstep_resend_s > 0:
            raise ValueError("lockstep_timeout_s and lockstep_resend_s must be > 0")
        if not 0.0 <= self.lockstep_spin_s <= MAX_LOCKSTEP_SPIN_S:
            raise ValueError(
                f"lockstep_spin_s must be 0 to {MAX_LOCKSTEP_SPIN_S:g} s, got {self.lockstep_spin_s!r}"
            )
        if not self.speed_factor > 0:
            raise ValueError(f"speed_factor must be > 0, got {self.speed_factor!r}")
        if not 1e-4 <= self.realtime_step_s <= 0.1:
            raise ValueError(
                f"realtime_step_s must be in [1e-4, 0.1] s, got {self.realtime_step_s!r}"
            )

    @property
    def system_id(self) -> int:
        return self.instance + 1

    @property
    def api_remote(self) -> Address:
        return (self.host, self.api_port if self.api_port is not None else 14540 + self.instance)

    @property
    def gcs_remote(self) -> Address:
        return (self.host, self.gcs_port if self.gcs_port is not None else 14550)

    @property
    def api_local(self) -> Address:
        port = self.api_local_port if self.api_local_port is not None else 14580 + self.instance
        return (self.bind_host, port)

    @property
    def gcs_local(self) -> Address:
        port = self.gcs_local_port if self.gcs_local_port is not None else 18570 + self.instance
        return (self.bind_host, port)


# Default stream rates (Hz, simulated time) per link: the PX4 configuration the
# reference capture measured (idle_stream.*.messages_per_s, rounded to PX4's configured
# rate; e.g. ATTITUDE measured 94.9 on 14540 for 100 configured). GLOBAL_POSITION_INT
# measured 42 (PX4's global position topic updates slower); ours is always fresh: 50.
API_RATES_HZ: dict[int, float] = {
    ml.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    ml.MAVLINK_MSG_ID_ATTITUDE: 100.0,
    ml.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    ml.MAVLINK_MSG_ID_ODOMETRY: 30.0,
    ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    ml.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
    ml.MAVLINK_MSG_ID_HIGHRES_IMU: 50.0,
    ml.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    ml.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    ml.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    ml.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    ml.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 10.0,
    ml.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10.0,
    ml.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 10.0,
    ml.MAVLINK_MSG_ID_VFR_HUD: 10.0,
    ml.MAVLINK_MSG_ID_ALTITUDE: 10.0,
    ml.MAVLINK_MSG_ID_TIMESYNC: 10.0,
    ml.MAVLINK_MSG_ID_GPS_RAW_INT: 8.0,  # measured 7.8
    ml.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    ml.MAVLINK_MSG_ID_PING: 1.0,
    ml.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    ml.MAVLINK_MSG_ID_SCALED_PRESSURE: 1.0,
    ml.MAVLINK_MSG_ID_VIBRATION: 0.5,
}
GCS_RATES_HZ: dict[int, float] = {
    ml.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    ml.MAVLINK_MSG_ID_ATTITUDE: 50.0,
    ml.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0,
    ml.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
    ml.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    ml.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    ml.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    ml.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    ml.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 50.0,
    ml.MAVLINK_MSG_ID_ATTITUDE_TARGET: 50.0,
    ml.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 50.0,
    ml.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    ml.MAVLINK_MSG_ID_ALTITUDE: 1.0,
    ml.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    ml.MAVLINK_MSG_ID_PING: 0.1,
    ml.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    ml.MAVLINK_MSG_ID_SCALED_PRESSURE: 1.0,
    ml.MAVLINK_MSG_ID_VIBRATION: 0.1,
}


def _interval_us(rate_hz: float) -> int:
    return max(1, round(1e6 / rate_hz))


def _finite_int(value: float) -> int | None:
    """``round(value)`` for a finite float, None for NaN / inf (unused command params)."""
    if not math.isfinite(value):
        return None
    return round(value)


# ---------------------------------------------------------------------------------------
# Messages pymavlink 2.4.50's common dialect lacks or packs lossily
# ---------------------------------------------------------------------------------------


class _ParamValueBytewise(ml.MAVLink_param_value_message):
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


class _ProtocolVersion(Message):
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


def _payload(msg: Message) -> bytes:
    """The received payload (MAVLink 2 trailing-zero truncation undone by the caller)."""
    buf = msg.get_msgbuf()
    header = 10 if buf[0] == ml.PROTOCOL_MARKER_V2 else 6
    return bytes(buf[header : header + buf[1]])


def _param_raw(msg: ml.MAVLink_param_set_message) -> bytes:
    """The 4 bytes of PARAM_SET.param_value exactly as sent (first field on the wire)."""
    return (_payload(msg) + b"\x00\x00\x00\x00")[:4]


# ---------------------------------------------------------------------------------------
# Links and streams
# ---------------------------------------------------------------------------------------


class _Stream:
    """One periodic message on one link; times in simulated microseconds."""

    __slots__ = ("default_us", "interval_us", "msg_id", "next_us")

    def __init__(self, msg_id: int, interval_us: int) -> None:
        self.msg_id = msg_id
        self.default_us = interval_us  # -1: off by default
        self.interval_us = interval_us
        self.next_us = 0


class _Link:
    """One UDP link: its socket, its MAVLink instance (own sequence numbers) and its
    telemetry schedule."""

    def __init__(
        self,
        name: str,
        sock: socket.socket,
        mav: ml.MAVLink,
        default_addr: Address,
        rx: ml.MAVLink | None = None,
    ):
        self.name = name
        self.sock = sock
        self.mav = mav  # sends (and signs, with a key)
        self.rx = rx if rx is not None else mav  # parses (never checks signatures itself)
        self.default_addr = default_addr
        self.peer_addr: Address | None = None
        self.peer_heard_s = -math.inf  # wall monotonic time the peer was last heard
        self.streams: dict[int, _Stream] = {}
        self.active: list[_Stream] = []  # the streams sent now (interval_us > 0)
        self.quiet = False  # only HEARTBEAT until the peer's first valid message
        self.out = bytearray()  # frames queued for the next datagram
        self.param_queue: deque[int] = deque()

    @property
    def addr(self) -> Address:
        return self.peer_addr if self.peer_addr is not None else self.default_addr

    def set_interval(self, msg_id: int, interval_us: int, now_us: int) -> None:
        stream = self.streams[msg_id]
        stream.interval_us = interval_us
        stream.next_us = now_us
        self.update_active()

    def heard(self, addr: Address, move_peer: bool = True, targeted: bool = False) -> None:
        """A valid frame for us came from ``addr``. The first such sender is pinned as
        the peer (PX4's mavlink_receiver partner logic): another address takes over only
        with a frame that targets this system explicitly (``targeted``: a GCS that came
        back on a new port) or once the peer has been silent for ``PEER_SILENT_S``
        (wall); untargeted frames (HEARTBEAT, TIMESYNC) never move a pinned peer. With
        signing, only a signed frame may pin or move the peer (``move_peer``): an
        unsigned HEARTBEAT must not redirect the vehicle's telemetry to a stranger."""
        if move_peer:
            now = time.monotonic()
            if (
                self.peer_addr is None
                or addr == self.peer_addr
                or targeted
                or now - self.peer_heard_s > PEER_SILENT_S
            ):
                self.peer_addr = addr
                self.peer_heard_s = now
        if self.quiet:
            self.quiet = False
            self.update_active()

    def update_active(self) -> None:
        self.active = [
            s
            for s in self.streams.values()
            if s.interval_us > 0 and (not self.quiet or s.msg_id == ml.MAVLINK_MSG_ID_HEARTBEAT)
        ]


# ---------------------------------------------------------------------------------------
# Signing
# ---------------------------------------------------------------------------------------


def signing_timestamp_now(unix_s: float | None = None) -> int:
    """The wall clock (or ``unix_s``) as a signing timestamp: 10 us since 2015-01-01."""
    t = time.time() if unix_s is None else unix_s
    return max(0, int((t - SIGNING_EPOCH_UNIX_S) * 100_000))


class SignatureCheck:
    """The receiving half of MAVLink 2 signing, as the MAVLink C library does it
    (``mavlink_signature_check``): the signature first, then the timestamp against the
    last one accepted from the same stream (link id, system, component); a stream's
    first frame may be at most 60 s older than our own time. One table for every link
    of the vehicle (as PX4 and ArduPilot share theirs), so a frame captured on one link
    cannot be replayed on another.

    Pure but for ``wall`` (unix seconds, injectable). ``check(frame)`` returns the
    verdict; only SIGNED frames update the table and raise ``timestamp_floor`` (our
    next outgoing timestamp is at least the newest accepted one, as in the C library).
    """

    def __init__(
        self, key: bytes, initial_timestamp: int = 0, wall: Callable[[], float] = time.time
    ) -> None:
        self._key = key
        self._wall = wall
        self._floor = initial_timestamp  # highest timestamp accepted or started from
        self.streams: dict[tuple[int, int, int], int] = {}

    def timestamp_floor(self) -> int:
        """What no outgoing timestamp may be below: the wall clock, the start value,
        and the newest timestamp accepted from a peer."""
        return max(self._floor, signing_timestamp_now(self._wall()))

    def check(self, frame: bytes | bytearray) -> WireEvent:
        """SIGNED, UNSIGNED_ALLOWED, UNSIGNED, BAD_SIGNATURE or REPLAYED for one whole
        frame (as parsed: header, payload, CRC, signature)."""
        if frame[0] != ml.PROTOCOL_MARKER_V2:
            msg_id = frame[5] if len(frame) > 5 else -1  # MAVLink 1 cannot be signed
            signed = False
        else:
            msg_id = frame[7] | frame[8] << 8 | frame[9] << 16 if len(frame) > 9 else -1
            signed = bool(frame[2] & ml.MAVLINK_IFLAG_SIGNED) and len(frame) >= 12 + SIGNATURE_LEN
        if not signed:
            allowed = msg_id in UNSIGNED_ALLOWED_IDS
            return WireEvent.UNSIGNED_ALLOWED if allowed else WireEvent.UNSIGNED
        data = bytes(frame)
        expected = hashlib.sha256(self._key + data[:-6]).digest()[:6]
        if not hmac.compare_digest(expected, data[-6:]):
            return WireEvent.BAD_SIGNATURE
        timestamp = int.from_bytes(data[-12:-6], "little")
        stream = (data[-13], data[5], data[6])
        last = self.streams.get(stream)
        if last is None:
            if timestamp + NEW_STREAM_MAX_AGE < self.timestamp_floor():
                return WireEvent.REPLAYED  # a new stream starting in the past
        elif timestamp <= last:
            return WireEvent.REPLAYED
        self.streams[stream] = timestamp
        if timestamp > self._floor:
            self._floor = timestamp
        return WireEvent.SIGNED


class _DropWarnings:
    """A stderr line per signing drop reason at most every ``interval_s`` (wall), with
    the number suppressed since the last one. Says who sent what, never to the sender."""

    _WHAT: ClassVar[dict[WireEvent, str]] = {
        WireEvent.UNSIGNED: "an unsigned frame",
        WireEvent.BAD_SIGNATURE: "a frame with a bad signature",
        WireEvent.REPLAYED: "a replayed frame",
    }

    def __init__(
        self,
        warn: Callable[[str], None],
        interval_s: float = SIGNING_WARN_INTERVAL_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._warn = warn
        self._interval_s = interval_s
        self._clock = clock
        self._last: dict[WireEvent, float] = {}
        self._suppressed: Counter[WireEvent] = Counter()

    def drop(self, reason: WireEvent, describe: Callable[[], str]) -> None:
        now = self._clock()
        last = self._last.get(reason)
        if last is not None and now - last < self._interval_s:
            self._suppressed[reason] += 1
            return
        self._last[reason] = now
        more = self._suppressed.pop(reason, 0)
        tail = f" ({more} more since the last warning)" if more else ""
        self._warn(f"signing: dropped {self._WHAT[reason]}: {describe()}{tail}")


def _stderr_warning(text: str) -> None:
    print(f"flmpc sitl: {text}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------------------
# The server
# ---------------------------------------------------------------------------------------


class SitlServer:
    """MAVLink front end of a ``sitl_plant.vehicle.Vehicle`` (PX4-like; module docstring).

    ``run(duration_s)`` serves until the simulated duration has passed or
    ``request_stop()`` is called (e.g. from a signal handler). For tests and tools,
    ``tick()`` advances one lockstep period and sends what is due, and ``poll(timeout_s)``
    handles what has arrived. ``counters`` counts ``WireEvent``s (drops by reason,
    lockstep timeouts, ...). ``t_us`` is the simulated time in microseconds.

    With ``config.signing_key`` every frame sent is signed and every frame received is
    checked (module docstring); ``warn`` gets the rate-limited drop warnings (default:
    stderr). ``signing_timestamp`` is the next signing timestamp (to store at exit).
    """

    def __init__(
        self,
        vehicle: Vehicle,
        config: SitlWireConfig | None = None,
        *,
        warn: Callable[[str], None] | None = None,
    ) -> None:
        self.vehicle = vehicle
        self.config = config if config is not None else SitlWireConfig()
        self.system_id = self.config.system_id
        self.counters: Counter[str] = Counter()
        key = self.config.signing_key
        self.signature_check: SignatureCheck | None = None
        if key is not None:
            self.signature_check = SignatureCheck(key, self.config.signing_initial_timestamp)
        self._drop_warnings = _DropWarnings(warn if warn is not None else _stderr_warning)
        self._closed_signing_timestamp = 0
        # simulated time (us); the vehicle may have run before the server took over
        self.t_us = round(float(vehicle.t_s) * 1e6)
        self._period_us = round(self.config.lockstep_period_s * 1e6)
        self._step_us = round(self.config.realtime_step_s * 1e6)
        physics_rate_hz = getattr(getattr(vehicle, "plant", None), "physics_rate_hz", None)
        if physics_rate_hz is not None:
            # the vehicle advances in whole physics steps (its loops tick on their own grid)
            step_us = self._period_us if self.config.lockstep else self._step_us
            steps = step_us * 1e-6 * physics_rate_hz
            if abs(steps - round(steps)) > 1e-6 or steps < 1.0 - 1e-9:
                what = "lockstep_period_s" if self.config.lockstep else "realtime_step_s"
                raise ValueError(
                    f"{what} {step_us / 1e6:g} s is not a whole multiple of the physics "
                    f"step {1 / physics_rate_hz:g} s"
                )
        self._api_odometry_us = -1
        self._home_sent: Any = None
        self._ping_seq = -1
        self._stop = False
        self._statustext_id = 0
        self._unix0_us = int(time.time() * 1e6)
        self._tick_cache: dict[int, Message] = {}
        self._snap_valid = False
        # A tick's telemetry leaves as one datagram in this order: HEARTBEAT (when due)
        # first, so a peer that meets the vehicle in that datagram knows it before the
        # ODOMETRY it must answer; then ODOMETRY, then the rest.
        self._encoders: dict[int, Callable[[], Message | None]] = {
            ml.MAVLINK_MSG_ID_HEARTBEAT: self._msg_heartbeat,
            ml.MAVLINK_MSG_ID_ODOMETRY: self._msg_odometry,
            ml.MAVLINK_MSG_ID_SYS_STATUS: self._msg_sys_status,
            ml.MAVLINK_MSG_ID_SYSTEM_TIME: self._msg_system_time,
            ml.MAVLINK_MSG_ID_TIMESYNC: self._msg_timesync,
            ml.MAVLINK_MSG_ID_ATTITUDE: self._msg_attitude,
            ml.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._msg_attitude_quaternion,
            ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._msg_local_position_ned,
            ml.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._msg_global_position_int,
            ml.MAVLINK_MSG_ID_HIGHRES_IMU: self._msg_highres_imu,
            ml.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._msg_extended_sys_state,
            ml.MAVLINK_MSG_ID_BATTERY_STATUS: self._msg_battery_status,
            ml.MAVLINK_MSG_ID_HOME_POSITION: self._msg_home_position,
            ml.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: self._msg_servo_output_raw,
            ml.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: self._msg_actuator_output_status,
            ml.MAVLINK_MSG_ID_ATTITUDE_TARGET: self._msg_attitude_target,
            ml.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: self._msg_position_target_local_ned,
            ml.MAVLINK_MSG_ID_VFR_HUD: self._msg_vfr_hud,
            ml.MAVLINK_MSG_ID_ALTITUDE: self._msg_altitude,
            ml.MAVLINK_MSG_ID_GPS_RAW_INT: self._msg_gps_raw_int,
            ml.MAVLINK_MSG_ID_SCALED_PRESSURE: self._msg_scaled_pressure,
            ml.MAVLINK_MSG_ID_VIBRATION: self._msg_vibration,
            ml.MAVLINK_MSG_ID_MISSION_CURRENT: self._msg_mission_current,
            ml.MAVLINK_MSG_ID_PING: self._msg_ping,
            ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._msg_autopilot_version,
            _ProtocolVersion.id: _ProtocolVersion,
        }
        # Messages sent only on request, never periodically
        self._request_only = {ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION, _ProtocolVersion.id}
        self._handlers: dict[str, Callable[[_Link, Any], None]] = {
            "HEARTBEAT": self._on_ignore,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_ATTITUDE_TARGET": self._on_set_attitude_target,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_set_position_target_local_ned,
            "SET_ACTUATOR_CONTROL_TARGET": self._on_set_actuator_control_target,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "TIMESYNC": self._on_timesync,
            "PING": self._on_ping,
            "SET_MODE": self._on_set_mode,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_CLEAR_ALL": self._on_mission_clear_all,
            "MISSION_COUNT": self._on_mission_count,
            "FILE_TRANSFER_PROTOCOL": self._on_file_transfer_protocol,
        }
        self.gate = LockstepGate(
            timeout_s=self.config.lockstep_timeout_s, resend_s=self.config.lockstep_resend_s
        )
        self._links: list[_Link] = []
        try:
            self.api = self._open_link("api", self.config.api_local, self.config.api_remote)
            self.gcs: _Link | None = None
            if self.config.gcs_enabled:
                self.gcs = self._open_link("gcs", self.config.gcs_local, self.config.gcs_remote)
        except OSError:
            self.close()
            raise
        self._socks = [link.sock for link in self._links]
        # request_stop wakes a poll that waits (select resumes after a signal otherwise:
        # a lockstep vehicle waiting for an answer would stop only at its timeout)
        self._spin_skip = 0  # waits left without spinning (_spin_for_answer)
        self._wake_rx, self._wake_tx = socket.socketpair()
        for end in (self._wake_rx, self._wake_tx):
            end.setblocking(False)
        self._link_of = {link.sock.fileno(): link for link in self._links}
        self._configure_streams()

    # -- lifecycle --------------------------------------------------------------------

    def _open_link(self, name: str, local: Address, remote: Address) -> _Link:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
            sock.bind(local)
            sock.setblocking(False)
        except OSError:
            sock.close()
            raise
        mav = ml.MAVLink(None, srcSystem=self.system_id, srcComponent=COMPONENT_ID)
        mav.robust_parsing = True
        rx = None
        if self.signature_check is not None:
            # pymavlink signs what ``mav`` packs; a key-less twin parses, so that
            # pymavlink's own check (timestamp recorded before the signature is
            # verified) never runs and ours sees every frame with its reason
            mav.signing.secret_key = self.config.signing_key
            mav.signing.sign_outgoing = True
            mav.signing.link_id = len(self._links)  # api 0, gcs 1
            mav.signing.timestamp = self.signature_check.timestamp_floor()
            rx = ml.MAVLink(None, srcSystem=self.system_id, srcComponent=COMPONENT_ID)
            rx.robust_parsing = True
        try:  # resolve a host name once, not at every sendto
            remote = (socket.gethostbyname(remote[0]), remote[1])
        except OSError:
            sock.close()
            raise
        link = _Link(name, sock, mav, remote, rx)
        self._links.append(link)
        return link

    def _configure_streams(self) -> None:
        for link in self._links:
            rates = API_RATES_HZ if link is self.api else GCS_RATES_HZ
            for msg_id in self._encoders:
                if msg_id in self._request_only:
                    continue
                rate = rates.get(msg_id)
                link.streams[msg_id] = _Stream(msg_id, _interval_us(rate) if rate else -1)
            if self.config.lockstep and link is self.api:
                # the lockstep peer answers every ODOMETRY: one per tick by default
                period_us = round(self.config.lockstep_period_s * 1e6)
                link.streams[ml.MAVLINK_MSG_ID_ODOMETRY].default_us = period_us
                link.streams[ml.MAVLINK_MSG_ID_ODOMETRY].interval_us = period_us
            # lockstep is about speed: the ground station link sends only HEARTBEAT until
            # a ground station speaks (QGC / MAVProxy answer the first heartbeat)
            link.quiet = (
                self.config.lockstep and link is self.gcs and self.config.gcs_quiet_in_lockstep
            )
            link.update_active()

    @property
    def local_ports(self) -> dict[str, int]:
        """Bound local UDP port of each link (useful with local port 0)."""
        return {link.name: link.sock.getsockname()[1] for link in self._links}

    @property
    def peers(self) -> dict[str, Address | None]:
        return {link.name: link.peer_addr for link in self._links}

    def request_stop(self) -> None:
        """Make ``run`` return at its next loop pass (safe from a signal handler)."""
        self._stop = True
        with contextlib.suppress(OSError):  # full (already woken) or closed
            self._wake_tx.send(b"\0")

    @property
    def signing_timestamp(self) -> int:
        """The next signing timestamp any link would use (0 without signing): store it
        at exit and start the next run past it (``SitlWireConfig.signing_initial_timestamp``)."""
        if self.signature_check is None:
            return 0
        current = max((link.mav.signing.timestamp for link in self._links), default=0)
        return max(current, self._closed_signing_timestamp, self.signature_check.timestamp_floor())

    def close(self) -> None:
        if self.signature_check is not None and self._links:
            self._closed_signing_timestamp = self.signing_timestamp
        for link in self._links:
            link.sock.close()
        self._links = []
        self._wake_rx.close()
        self._wake_tx.close()

    def __enter__(self) -> SitlServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def time_boot_ms(self) -> int:
        return self.t_us // 1000

    # -- running ----------------------------------------------------------------------

    def run(self, duration_s: float | None = None) -> None:
        """Serve until ``duration_s`` of simulated time has passed (None: until
        ``request_stop``), in lockstep or in real time as configured."""
        end_us = None if duration_s is None else self.t_us + round(duration_s * 1e6)
        if self.config.lockstep:
            self._run_lockstep(end_us)
        else:
            self._run_realtime(end_us)

    def _run_realtime(self, end_us: int | None) -> None:
        """Simulated time follows the wall clock times ``speed_factor``: fixed vehicle
        steps, and the loop sleeps only in ``select()``."""
        step_us = self._step_us
        speed_us = self.config.speed_factor * 1e6  # simulated us per wall second
        max_behind_us = round(self.config.max_catch_up_s * 1e6)
        clock = time.monotonic
        wall0, sim0 = clock(), self.t_us
        self._send_due()
        self._flush()
        while not self._stop and (end_us is None or self.t_us < end_us):
            target_us = sim0 + (clock() - wall0) * speed_us
            if target_us - self.t_us > max_behind_us:
                # the machine cannot keep up: drop the backlog rather than sprint after it
                self.counters[WireEvent.REALTIME_OVERRUN] += 1
                wall0, sim0 = clock(), self.t_us
                target_us = self.t_us + step_us
            while self.t_us + step_us <= target_us and not self._stop:
                self._advance(step_us)
                if end_us is not None and self.t_us >= end_us:
                    return
            timeout = wall0 + (self.t_us + step_us - sim0) / speed_us - clock()
            if self._params_pending():
                timeout = min(timeout, 0.001)
            self.poll(max(0.0, timeout))

    def _run_lockstep(self, end_us: int | None) -> None:
        """Tick, send, wait for the peer's answer (``docs/lockstep.md``)."""
        gate = self.gate
        clock = time.monotonic
        if gate.sent_ms < 0:
            self._send_due()  # the first tick's telemetry, at the start time
            self._flush()
        while not self._stop and (end_us is None or self.t_us < end_us):
            if gate.answered:
                gate.end_wait()
                self._advance(self._period_us)
                self.poll(0.0)  # a fast peer's answer, commands: without waiting
                continue
            now = clock()
            gate.start_wait(now)
            if gate.timed_out(now):
                self.counters[WireEvent.LOCKSTEP_TIMEOUT] += 1
                continue
            if gate.due_resend(now):
                self._resend_awaited()
            if self._spin_for_answer(now):
                continue
            deadline = gate.deadline_s()
            timeout = 0.5 if deadline is None else deadline - now
            if self._params_pending():
                timeout = min(timeout, 0.001)
            self.poll(max(0.0, timeout))

    def _spin_for_answer(self, now: float) -> bool:
        """Look for the peer's answer without sleeping, up to ``lockstep_spin_s`` after
        the wait began; True when something arrived. A wait that outlasts the spin (a
        slow or starved peer) turns spinning off for the next ``SPIN_BACKOFF_WAITS``
        waits: on a loaded machine the spin would only take CPU from the peer."""
        spin = self.config.lockstep_spin_s
        started = self.gate.wait_started_s
        if spin <= 0.0 or started is None or now - started > spin:
            return False
        if self._spin_skip > 0:
            self._spin_skip -= 1
            return False
        clock = time.monotonic
        end = started + spin
        while clock() < end:
            if self.poll(0.0) or self._stop:  # (a stop request's wake-up is read here)
                return True
        self._spin_skip = SPIN_BACKOFF_WAITS
        return False

    def tick(self, period_us: int | None = None) -> None:
        """One lockstep tick without waiting: advance the vehicle ``period_us`` (default
        the configured period) and send the telemetry due."""
        self._advance(self._period_us if period_us is None else period_us)

    def _resend_awaited(self) -> None:
        """While waiting for the peer: the awaited tick's ODOMETRY again (a lost datagram
        then still gets its tick) and, until the peer's first answer, HEARTBEAT (a peer
        that starts late finds the vehicle). Not after: an extra heartbeat, sent when the
        wall clock says, could show a peer a mode change ticks early (not deterministic)."""
        if not self.gate.peer_seen:
            for link in self._links:
                self._send(link, self._msg_heartbeat())
        if self._api_odometry_us == self.t_us:
            self._send(self.api, self._msg_odometry())
        self._flush()

    def _advance(self, step_us: int) -> None:
        """Step the vehicle, then send its statustexts and the telemetry now due."""
        self.vehicle.step(step_us * 1e-6)
        self.t_us += step_us
        self._snap_valid = False
        texts = self.vehicle.pop_statustexts()
        if texts:
            self._send_statustexts(texts)
        home = self._home()
        if home != self._home_sent:
            # a new home goes out at once (PX4 waits for its 0.5 Hz stream; MAVSDK's
            # health.is_home_position_ok would then lag the arming checks by up to 2 s)
            self._home_sent = home
            msg = self._msg_home_position()
            if msg is not None:
                for link in self._links:
                    self._send(link, msg)
        self._send_due()
        if self._params_pending():
            self._send_param_bursts()
        self._flush()

    # -- input ------------------------------------------------------------------------

    def poll(self, timeout_s: float = 0.0) -> int:
        """Wait up to ``timeout_s`` (wall) for datagrams and handle all that arrived;
        returns the number of datagrams handled."""
        if not self._socks:
            return 0
        try:
            readable, _, _ = select.select([*self._socks, self._wake_rx], [], [], timeout_s)
        except InterruptedError:
            return 0
        handled = 0
        for sock in readable:
            if sock is self._wake_rx:
                with contextlib.suppress(OSError):
                    sock.recv(64)
                continue
            link = self._link_of[sock.fileno()]
            for _ in range(1024):  # bounded: a flood cannot starve the vehicle
                try:
                    data, addr = sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    self.counters[WireEvent.SEND_ERROR] += 1  # ICMP error of an earlier send
                    break
                handled += 1
                self._on_datagram(link, data, addr)
        if handled:
            self._send_param_bursts()
            self._flush()
        return handled

    def _on_datagram(self, link: _Link, data: bytes, addr: Address) -> None:
        counters = self.counters
        counters[WireEvent.DATAGRAM] += 1
        mav = link.rx
        # one datagram is whole frames: never let a cut frame swallow the next datagram
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = ml.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some garbage even with robust_parsing
            counters[WireEvent.PARSER_ERROR] += 1
            return
        if mav.buf_len() > 0:
            counters[WireEvent.TRUNCATED] += 1
        for msg in msgs:
            msg_type = msg.get_type()
            if msg_type == "BAD_DATA":
                reason = str(getattr(msg, "reason", ""))
                if "CRC" in reason:
                    counters[WireEvent.BAD_CRC] += 1
                elif "prefix" in reason:
                    counters[WireEvent.BAD_PREFIX] += 1
                else:
                    counters[WireEvent.BAD_DATA] += 1
                continue
            trusted = True
            check = self.signature_check
            if check is not None:
                # before anything acts on it (handlers, the lockstep gate, the peer address)
                verdict = check.check(msg.get_msgbuf())
                counters[verdict] += 1
                if verdict in _SIGNING_DROPS:
                    self._drop_warnings.drop(verdict, partial(_describe, link, msg, addr))
                    continue
                trusted = verdict is WireEvent.SIGNED
            if msg_type.startswith("UNKNOWN_"):
                counters[WireEvent.UNKNOWN_MESSAGE] += 1
                continue
            if self._addressed_to_us(msg):
                # a known frame for us: the link answers its sender if it is (or may
                # become) the pinned peer
                targeted = getattr(msg, "target_system", 0) == self.system_id
                link.heard(addr, move_peer=trusted, targeted=targeted)
            counters[WireEvent.MESSAGE] += 1
            handler = self._handlers.get(msg_type)
            if handler is None:
                counters[WireEvent.IGNORED] += 1
                continue
            try:
                handler(link, msg)
            except Exception:  # a malformed field must not stop the vehicle
                counters[WireEvent.HANDLER_ERROR] += 1

    def _addressed_to_us(self, msg: Any) -> bool:
        """No target, or a target of 0 (broadcast) or ours; counts nothing."""
        target_system = getattr(msg, "target_system", 0)
        target_component = getattr(msg, "target_component", 0)
        return target_system in (0, self.system_id) and target_component in (0, COMPONENT_ID)

    def _for_us(self, target_system: int, target_component: int) -> bool:
        """Setpoint / parameter targeting, as PX4: 0 is a wildcard."""
        ok = target_system in (0, self.system_id) and target_component in (0, COMPONENT_ID)
        if not ok:
            self.counters[WireEvent.NOT_FOR_US] += 1
        return ok

    def _on_ignore(self, link: _Link, msg: Any) -> None:
        pass

    # -- commands ---------------------------------------------------------------------

    def _on_command_long(self, link: _Link, msg: Any) -> None:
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

    def _on_command_int(self, link: _Link, msg: Any) -> None:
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
            ok = msg.target_system in (0, self.system_id)  # broadcast, any component
        else:
            ok = msg.target_system == self.system_id and msg.target_component in (0, COMPONENT_ID)
        if not ok:
            self.counters[WireEvent.NOT_FOR_US] += 1
        return ok

    def _ack(self, link: _Link, msg: Any, command: int, result: MavResult | int) -> None:
        ack = link.mav.command_ack_encode(
            command, int(result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        self._send(link, ack)

    def _command(self, link: _Link, msg: Any, command: int, p: tuple[float, ...]) -> None:
        """MAV_CMD_* with params ``p`` (param5/6 in degrees for COMMAND_INT)."""
        v = self.vehicle
        self._snap_valid = False  # a command may change the status the replies carry
        if command == ml.MAV_CMD_COMPONENT_ARM_DISARM:
            arm = _finite_int(p[0])
            if arm not in (0, 1):
                self._ack(link, msg, command, MavResult.DENIED)
                return
            force = _finite_int(p[1]) == FORCE_ARM_MAGIC
            outcome = v.command_arm(arm == 1, force=force)
            self._flush_statustexts()  # PX4: "Armed by external command", then the ACK
            self._ack(link, msg, command, outcome.result)
        elif command == ml.MAV_CMD_DO_SET_MODE:
            base, main, sub = (_finite_int(x) for x in p[:3])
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
        elif command == ml.MAV_CMD_DO_LAND_START:
            # PX4's navigator: no landing sequence in the mission (we fly none), nothing to start
            self._ack(link, msg, command, MavResult.CANCELLED)
        elif command == ml.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._ack(link, msg, command, self._set_message_interval(link, p[0], p[1]))
        elif command == ml.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = _finite_int(p[0])
            stream = link.streams.get(msg_id) if msg_id is not None else None
            interval = 0 if stream is None else stream.interval_us
            interval = max(-1, min(_INT32_MAX, interval))  # int32 on the wire
            reply_id = msg_id if msg_id is not None and 0 <= msg_id <= 0xFFFF else 0
            self._send(link, link.mav.message_interval_encode(reply_id, interval))
            self._ack(link, msg, command, MavResult.ACCEPTED)
        elif command == ml.MAV_CMD_REQUEST_MESSAGE:
            self._ack(link, msg, command, self._request_message(link, _finite_int(p[0])))
        elif command == ml.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(link, msg, command, self._request_message(link, 148))
        elif command == ml.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            self._ack(link, msg, command, self._request_message(link, _ProtocolVersion.id))
        elif command == ml.MAV_CMD_GET_HOME_POSITION:
            self._ack(link, msg, command, self._request_message(link, 242))
        else:
            self.counters[WireEvent.COMMAND_UNSUPPORTED] += 1
            self._ack(link, msg, command, MavResult.UNSUPPORTED)

    def _ack_outcome(self, link: _Link, msg: Any, command: int, outcome: CommandOutcome) -> None:
        self._ack(link, msg, command, outcome.result)
        self._flush_statustexts()  # PX4: the ACK, then the statustext (reference capture)

    def _set_message_interval(self, link: _Link, p1: float, p2: float) -> MavResult:
        msg_id, interval = _finite_int(p1), _finite_int(p2)
        stream = link.streams.get(msg_id) if msg_id is not None else None
        if stream is None or interval is None or not -1 <= interval <= _INT32_MAX:
            return MavResult.FAILED  # PX4: set_message_interval failed (int32 interval)
        if interval == 0:
            interval = stream.default_us
        link.set_interval(stream.msg_id, interval, self.t_us)
        return MavResult.ACCEPTED

    def _request_message(self, link: _Link, msg_id: int | None) -> MavResult:
        """Send message ``msg_id`` once on ``link`` (PX4: DENIED if it cannot)."""
        encoder = self._encoders.get(msg_id) if msg_id is not None else None
        if encoder is None:
            return MavResult.DENIED
        msg = encoder()
        if msg is None:
            return MavResult.DENIED  # e.g. HOME_POSITION before there is a home
        self._send(link, msg)
        return MavResult.ACCEPTED

    def _on_set_mode(self, link: _Link, msg: Any) -> None:
        """SET_MODE (deprecated): DO_SET_MODE without an ACK, as PX4."""
        if msg.target_system != self.system_id:
            self.counters[WireEvent.NOT_FOR_US] += 1
            return
        main, sub = (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF
        self.vehicle.command_set_mode(msg.base_mode, main, sub)
        self._flush_statustexts()

    # -- setpoints ----------------------------------------------------------------------

    def _lockstep_answer(self, link: _Link, time_boot_ms: int) -> None:
        if link is not self.api or not self.config.lockstep:
            return
        if self.gate.answer(time_boot_ms) is GateEvent.FUTURE:
            self.counters[WireEvent.LOCKSTEP_FUTURE_STAMP] += 1

    def _on_set_attitude_target(self, link: _Link, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        self._lockstep_answer(link, msg.time_boot_ms)
        mask = msg.type_mask
        attitude = not mask & ATT_IGNORE_ATTITUDE
        rates = not mask & ATT_IGNORE_ROLL_RATE and not mask & ATT_IGNORE_PITCH_RATE
        if not (attitude or rates):
            self.counters[WireEvent.INVALID_SETPOINT] += 1
            return
        thrust = math.nan if mask & ATT_IGNORE_THRUST else msg.thrust
        if mask & ATT_THRUST_BODY_SET:
            # MAVLink 2 extension thrust_body[3] (bytes 39..51), unknown to pymavlink 2.4.50
            raw = (_payload(msg) + bytes(51))[39:51]
            thrust = -struct.unpack("<3f", raw)[2]  # multicopter: thrust along -z body
        q = msg.q
        accepted = self.vehicle.set_attitude_target(
            (q[0], q[1], q[2], q[3]) if attitude else None,
            (
                math.nan if mask & ATT_IGNORE_ROLL_RATE else msg.body_roll_rate,
                math.nan if mask & ATT_IGNORE_PITCH_RATE else msg.body_pitch_rate,
                math.nan if mask & ATT_IGNORE_YAW_RATE else msg.body_yaw_rate,
            ),
            thrust,
        )
        if not accepted:
            self.counters[WireEvent.INVALID_SETPOINT] += 1

    def _on_set_position_target_local_ned(self, link: _Link, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        self._lockstep_answer(link, msg.time_boot_ms)
        mask = msg.type_mask
        nan = math.nan
        vel = _masked(mask, POS_IGNORE_VXYZ, (msg.vx, msg.vy, msg.vz))
        acc = _masked(mask, POS_IGNORE_AXYZ, (msg.afx, msg.afy, msg.afz))
        if msg.coordinate_frame == MAV_FRAME_LOCAL_NED:
            pos = _masked(mask, POS_IGNORE_XYZ, (msg.x, msg.y, msg.z))
        elif msg.coordinate_frame == MAV_FRAME_BODY_NED:
            pos = (nan, nan, nan)
            vel, acc = self._body_ned_to_local(mask, vel, acc)
        else:
            self._reject_setpoint(
                f"SET_POSITION_TARGET_LOCAL_NED coordinate frame {msg.coordinate_frame} unsupported"
            )
            return
        if any(math.isfinite(a) for a in acc) and mask & POS_FORCE_SET:
            self._reject_setpoint("SET_POSITION_TARGET_LOCAL_NED force not supported")
            return
        if not any(math.isfinite(x) for x in (*pos, *vel, *acc)):
            self._reject_setpoint("SET_POSITION_TARGET_LOCAL_NED invalid")
            return
        accepted = self.vehicle.set_position_target_local_ned(
            pos,
            vel,
            acc,
            nan if mask & POS_IGNORE_YAW else msg.yaw,
            nan if mask & POS_IGNORE_YAW_RATE else msg.yaw_rate,
        )
        if not accepted:
            self.counters[WireEvent.INVALID_SETPOINT] += 1

    def _body_ned_to_local(self, mask: int, vel: Vec3, acc: Vec3) -> tuple[Vec3, Vec3]:
        """MAV_FRAME_BODY_NED as PX4: velocity rotated by the yaw, acceleration by the
        attitude, each only when none of its three components is ignored."""
        nan3 = (math.nan, math.nan, math.nan)
        qw, qx, qy, qz = self.vehicle.navigation_state.q_wxyz  # PX4: its estimate
        out_vel = nan3
        if not mask & (POS_IGNORE_VXYZ[0] | POS_IGNORE_VXYZ[1] | POS_IGNORE_VXYZ[2]):
            yaw = qyaw((qw, qx, qy, qz))
            c, s = math.cos(yaw), math.sin(yaw)
            out_vel = (c * vel[0] - s * vel[1], s * vel[0] + c * vel[1], vel[2])
        out_acc = nan3
        if not mask & (POS_IGNORE_AXYZ[0] | POS_IGNORE_AXYZ[1] | POS_IGNORE_AXYZ[2]):
            out_acc = qrotate((qw, qx, qy, qz), acc)
        return out_vel, out_acc

    def _on_set_actuator_control_target(self, link: _Link, msg: Any) -> None:
        """Group 0: controls[0..3] = roll, pitch, yaw torque (normalised, -1..1) and
        thrust (0..1). PX4 removed this message in v1.14; kept for the torque mode."""
        if not self._for_us(msg.target_system, msg.target_component):
            return
        self._lockstep_answer(link, msg.time_usec // 1000)
        if msg.group_mlx != 0:
            self.counters[WireEvent.INVALID_SETPOINT] += 1
            return
        c = msg.controls
        if not self.vehicle.set_actuator_control_target((c[0], c[1], c[2]), c[3]):
            self.counters[WireEvent.INVALID_SETPOINT] += 1

    def _reject_setpoint(self, text: str) -> None:
        self.counters[WireEvent.INVALID_SETPOINT] += 1
        self._send_statustexts([(2, text + "\t")])  # PX4: mavlink_log_critical

    # -- parameters ---------------------------------------------------------------------

    def _params_pending(self) -> bool:
        return any(link.param_queue for link in self._links)

    def _on_param_request_list(self, link: _Link, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        link.param_queue = deque(range(len(self.vehicle.params)))
        self._send_param_bursts()

    def _send_param_bursts(self) -> None:
        per_pass = self.config.params_per_pass
        for link in self._links:
            queue = link.param_queue
            if not queue:
                continue
            params = self.vehicle.params
            for _ in range(min(per_pass, len(queue))):
                entry = params.entry(params.name_at(queue.popleft()))
                self._send(link, self._param_value(entry))

    def _param_value(self, entry: ParamEntry) -> Message:
        count = len(self.vehicle.params)
        name = entry.name.encode("ascii")
        if entry.param_type == ParamType.INT32:
            raw = struct.pack("<i", int(entry.value))
            return _ParamValueBytewise(name, raw, int(entry.param_type), count, entry.index)
        return ml.MAVLink_param_value_message(
            name, float(entry.value), int(entry.param_type), count, entry.index
        )

    def _on_param_request_read(self, link: _Link, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        params = self.vehicle.params
        try:
            if msg.param_index >= 0:
                name = params.name_at(msg.param_index)
            else:
                name = msg.param_id
                params.index_of(name)
        except (IndexError, KeyError):
            self.counters[WireEvent.PARAM_UNKNOWN] += 1
            return
        self._send(link, self._param_value(params.entry(name)))

    def _on_param_set(self, link: _Link, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        params = self.vehicle.params
        name = msg.param_id
        if name not in params:
            self.counters[WireEvent.PARAM_UNKNOWN] += 1
            self._send_statustexts([(6, f"[pm] unknown param: {name}")])
            return
        raw = _param_raw(msg)
        value: float | int
        if params.param_type(name) == ParamType.INT32:
            value = struct.unpack("<i", raw)[0]  # bytewise, as PX4
            as_float = struct.unpack("<f", raw)[0]
            if (
                params.why_refused(name, value) is not None
                and math.isfinite(as_float)
                and as_float == int(as_float)
                and params.why_refused(name, int(as_float)) is None
            ):
                value = int(as_float)  # a C-cast encoding (MAVProxy's): accept it
        else:
            value = struct.unpack("<f", raw)[0]
        ok, _ = params.set(name, value)
        if not ok:
            self.counters[WireEvent.PARAM_REFUSED] += 1
        # PX4 answers with the value now stored, changed or not, on every link
        reply = self._param_value(params.entry(name))
        for out in self._links:
            self._send(out, reply)

    # -- small protocols ------------------------------------------------------------------

    def _on_timesync(self, link: _Link, msg: Any) -> None:
        if msg.tc1 == 0:  # a request: answer with our (simulated) time in ns
            # never 0, even at boot: a tc1 of 0 is what makes a TIMESYNC a request, and the
            # peer would take our answer for one
            self._send(link, link.mav.timesync_encode(max(self.t_us * 1000, 1), msg.ts1))

    def _on_ping(self, link: _Link, msg: Any) -> None:
        if msg.target_system == 0 and msg.target_component == 0:
            reply = link.mav.ping_encode(
                msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
            )
            self._send(link, reply)

    def _on_mission_request_list(self, link: _Link, msg: Any) -> None:
        """No missions here: an empty plan of the requested type, so ground stations do
        not time out on their initial download."""
        if not self._for_us(msg.target_system, msg.target_component):
            return
        reply = link.mav.mission_count_encode(
            msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0)
        )
        self._send(link, reply)

    def _on_mission_clear_all(self, link: _Link, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        reply = link.mav.mission_ack_encode(
            msg.get_srcSystem(), msg.get_srcComponent(), ml.MAV_MISSION_ACCEPTED,
            getattr(msg, "mission_type", 0),
        )  # fmt: skip
        self._send(link, reply)

    def _on_mission_count(self, link: _Link, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        reply = link.mav.mission_ack_encode(
            msg.get_srcSystem(), msg.get_srcComponent(), ml.MAV_MISSION_UNSUPPORTED,
            getattr(msg, "mission_type", 0),
        )  # fmt: skip
        self._send(link, reply)

    def _on_file_transfer_protocol(self, link: _Link, msg: Any) -> None:
        """MAVLink FTP: no file system here; every request gets a NAK (FileNotFound)."""
        if msg.target_system not in (0, self.system_id):
            self.counters[WireEvent.NOT_FOR_US] += 1
            return
        req = bytes(msg.payload)
        seq, session, opcode = struct.unpack_from("<HBB", req.ljust(4, b"\x00"))
        if opcode in (128, 129):  # an ACK / NAK is not a request
            return
        nak = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, 129, 1, opcode, 0, 0, 0)
        payload = list(nak + bytes([10])) + [0] * (251 - len(nak) - 1)
        reply = link.mav.file_transfer_protocol_encode(
            0, msg.get_srcSystem(), msg.get_srcComponent(), payload
        )
        self._send(link, reply)

    # -- output -------------------------------------------------------------------------

    def _send(self, link: _Link, msg: Message) -> None:
        """Queue ``msg`` on ``link``; ``_flush`` sends the queue. Frames are packed into
        datagrams of up to MAX_DATAGRAM_BYTES, as PX4 fills its network buffer: one
        tick's telemetry is one datagram, not one system call per message."""
        mav = link.mav
        check = self.signature_check
        if check is not None:
            # pymavlink adds 1 per frame; the wall clock (and what peers used) may be ahead
            floor = check.timestamp_floor()
            if mav.signing.timestamp < floor:
                mav.signing.timestamp = floor
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        if len(link.out) + len(buf) > MAX_DATAGRAM_BYTES:
            self._flush_link(link)
        link.out += buf

    def _flush_link(self, link: _Link) -> None:
        if not link.out:
            return
        try:
            link.sock.sendto(link.out, link.addr)
        except OSError:
            self.counters[WireEvent.SEND_ERROR] += 1
        link.out.clear()

    def _flush(self) -> None:
        for link in self._links:
            if link.out:
                self._flush_link(link)

    def _send_due(self) -> None:
        """Every stream whose time has come, on every link (at most one per stream per
        call: a rate above the step rate is capped by it). A message due on both links
        in the same step is encoded once."""
        t = self.t_us
        cache = self._tick_cache
        cache.clear()
        api = self.api
        for link in self._links:
            for stream in link.active:
                if t < stream.next_us:
                    continue
                msg_id = stream.msg_id
                stream.next_us += stream.interval_us
                if stream.next_us <= t:
                    stream.next_us = t + stream.interval_us
                msg = cache.get(msg_id)
                if msg is None:
                    try:
                        msg = self._encoders[msg_id]()
                    except Exception:  # a bug in one message must not stop the vehicle
                        self.counters[WireEvent.ENCODE_ERROR] += 1
                        continue
                    if msg is None:
                        continue  # nothing to report (no home yet, no position setpoint)
                    cache[msg_id] = msg
                self._send(link, msg)
                if msg_id == _ODOMETRY and link is api:
                    self._api_odometry_us = t
        self.gate.sent(t // 1000, awaits_answer=self._api_odometry_us == t)

    def _send_statustexts(self, texts: Iterable[tuple[int, str]]) -> None:
        """STATUSTEXT on every link; texts over 50 characters in chunks, as PX4."""
        for severity, text in texts:
            raw = text.encode("utf-8", errors="replace")
            chunks = [raw[i : i + 50] for i in range(0, len(raw), 50)] or [b""]
            # id 0 is a text of one chunk; a chunked text needs an id of its own (MAVLink)
            msg_id = 0
            if len(chunks) > 1:
                self._statustext_id = self._statustext_id % 0xFFFF + 1
                msg_id = self._statustext_id
            for seq, chunk in enumerate(chunks):
                msg = ml.MAVLink_statustext_message(int(severity), chunk, msg_id, seq)
                for link in self._links:
                    self._send(link, msg)

    def _flush_statustexts(self) -> None:
        texts = self.vehicle.pop_statustexts()
        if texts:
            self._send_statustexts(texts)

    # -- telemetry contents ---------------------------------------------------------------

    def _snap(self) -> None:
        """Read the vehicle's state once per step (floats, NED / FRD): what the autopilot
        knows (the true state, or its estimate with sensor noise), as PX4 sends EKF2's."""
        if self._snap_valid:
            return
        st = self.vehicle.navigation_state
        self._pos = list(st.pos_ned_m)
        self._vel = list(st.vel_ned_m_s)
        self._q = list(st.q_wxyz)
        self._rates = list(st.rates_frd_rad_s)
        qw, qx, qy, qz = self._q
        self._euler = qeuler_zyx((qw, qx, qy, qz))
        self._global: tuple[float, float, float] | None = None
        self._status_now: Any = None
        self._snap_valid = True

    def _lat_lon_alt(self) -> tuple[float, float, float]:
        self._snap()
        if self._global is None:
            lat, lon, alt = self.vehicle.lat_lon_alt(self._pos)
            self._global = (float(lat), float(lon), float(alt))
        return self._global

    def _status(self) -> Any:
        """``vehicle.status`` once per step (commands invalidate it)."""
        self._snap()
        if self._status_now is None:
            self._status_now = self.vehicle.status
        return self._status_now

    def _home(self) -> Any:
        # checked every tick: straight from the commander, not a whole status snapshot
        return self.vehicle.commander.home

    def _msg_heartbeat(self) -> Message:
        s = self._status()
        return ml.MAVLink_heartbeat_message(
            MAV_TYPE_QUADROTOR,
            MAV_AUTOPILOT_PX4,
            s.base_mode,
            s.custom_mode,
            int(s.system_status),
            3,
        )

    def _msg_sys_status(self) -> Message:
        s = self._status()
        health = SENSORS_HEALTH | (SENSOR_PREARM_CHECK if s.prearm_ok else 0)
        bat = s.battery
        return ml.MAVLink_sys_status_message(
            SENSORS_PRESENT, SENSORS_ENABLED, health, 0,
            min(65535, round(bat.voltage_v * 1000.0)),
            max(-32768, min(32767, round(bat.current_a * 100.0))),
            bat.remaining_pct, 0, 0, 0, 0, 0, 0, 0, 0, 1,
        )  # fmt: skip

    def _msg_battery_status(self) -> Message:
        bat = self._status().battery
        voltages = [65535] * 10
        voltages[0] = min(65534, round(bat.voltage_v * 1000.0))
        return ml.MAVLink_battery_status_message(
            0, 1, 1, 32767, voltages,  # id, MAV_BATTERY_FUNCTION_ALL, LIPO, no temperature
            max(-32768, min(32767, round(bat.current_a * 100.0))),
            round(bat.consumed_mah), -1, bat.remaining_pct, 0, int(bat.charge_state),
            [0, 0, 0, 0], 0, 0,
        )  # fmt: skip

    def _msg_system_time(self) -> Message:
        return ml.MAVLink_system_time_message(
            self._unix0_us + self.t_us, self.time_boot_ms & 0xFFFFFFFF
        )

    def _msg_timesync(self) -> Message:
        return ml.MAVLink_timesync_message(0, self.t_us * 1000)  # a request, as PX4 sends

    def _msg_ping(self) -> Message:
        self._ping_seq = (self._ping_seq + 1) & 0xFFFFFFFF
        return ml.MAVLink_ping_message(self.t_us, self._ping_seq, 0, 0)

    def _msg_attitude(self) -> Message:
        self._snap()
        r, p, y = self._euler
        wx, wy, wz = self._rates
        return ml.MAVLink_attitude_message(self.time_boot_ms & 0xFFFFFFFF, r, p, y, wx, wy, wz)

    def _msg_attitude_quaternion(self) -> Message:
        self._snap()
        qw, qx, qy, qz = self._q
        wx, wy, wz = self._rates
        return ml.MAVLink_attitude_quaternion_message(
            self.time_boot_ms & 0xFFFFFFFF, qw, qx, qy, qz, wx, wy, wz, [0.0, 0.0, 0.0, 0.0]
        )

    def _msg_odometry(self) -> Message:
        """PX4 >= 1.14 ODOMETRY as the reference capture has it: frame_id and
        child_frame_id both MAV_FRAME_LOCAL_NED (velocity in NED, not body), q FRD -> NED,
        rates body FRD, estimator_type AUTOPILOT."""
        self._snap()
        x, y, z = self._pos
        vx, vy, vz = self._vel
        wx, wy, wz = self._rates
        return ml.MAVLink_odometry_message(
            self.t_us, MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_NED, x, y, z, self._q,
            vx, vy, vz, wx, wy, wz, _POSE_COV, _VEL_COV, 0, MAV_ESTIMATOR_TYPE_AUTOPILOT, 0,
        )  # fmt: skip

    def _msg_local_position_ned(self) -> Message:
        self._snap()
        x, y, z = self._pos
        vx, vy, vz = self._vel
        return ml.MAVLink_local_position_ned_message(
            self.time_boot_ms & 0xFFFFFFFF, x, y, z, vx, vy, vz
        )

    def _msg_global_position_int(self) -> Message:
        lat, lon, alt = self._lat_lon_alt()
        vx, vy, vz = self._vel
        home = self._home()
        rel = alt - home.alt_m if home.valid else -self._pos[2]
        hdg = round(math.degrees(self._euler[2]) * 100.0) % 36000
        return ml.MAVLink_global_position_int_message(
            self.time_boot_ms & 0xFFFFFFFF, round(lat * 1e7), round(lon * 1e7), round(alt * 1000.0),
            round(rel * 1000.0), _clip16(vx * 100.0), _clip16(vy * 100.0), _clip16(vz * 100.0), hdg,
        )  # fmt: skip

    def _msg_highres_imu(self) -> Message:
        self._snap()
        sensors = self.vehicle.sensors
        if sensors is not None and sensors.latest_imu is not None:
            # the simulated sensors' last samples
            ax, ay, az = sensors.latest_imu.accel_frd_m_s2
            wx, wy, wz = sensors.latest_imu.gyro_frd_rad_s
            mag = sensors.latest_mag
            if mag is not None:
                mx, my, mz = mag.field_frd_gauss
            else:
                qw, qx, qy, qz = self._q
                mx, my, mz = qrotate_inverse((qw, qx, qy, qz), MAG_NED_GAUSS)
            pressure_hpa, alt = self._baro()
        else:
            ax, ay, az = (float(a) for a in self.vehicle.specific_force_frd())
            wx, wy, wz = self._rates
            qw, qx, qy, qz = self._q
            mx, my, mz = qrotate_inverse((qw, qx, qy, qz), MAG_NED_GAUSS)
            alt = self._lat_lon_alt()[2]
            pressure_hpa = _pressure_hpa(alt)
        return ml.MAVLink_highres_imu_message(
            self.t_us, ax, ay, az, wx, wy, wz, mx, my, mz, pressure_hpa, 0.0, alt, 15.0,
            HIGHRES_IMU_FIELDS, 0,
        )  # fmt: skip

    def _baro(self) -> tuple[float, float]:
        """(pressure hPa, pressure altitude m AMSL): the barometer's last sample with
        sensor noise, else the ISA at the vehicle's altitude."""
        sensors = self.vehicle.sensors
        if sensors is not None and sensors.latest_baro is not None:
            baro = sensors.latest_baro
            return baro.pressure_pa / 100.0, baro.altitude_m
        alt = self._lat_lon_alt()[2]
        return _pressure_hpa(alt), alt

    def _msg_scaled_pressure(self) -> Message:
        pressure_hpa, _ = self._baro()
        return ml.MAVLink_scaled_pressure_message(
            self.time_boot_ms & 0xFFFFFFFF, pressure_hpa, 0.0, 1500, 0
        )

    def _msg_extended_sys_state(self) -> Message:
        # vtol_state UNDEFINED (0) for a multicopter, as the reference capture
        return ml.MAVLink_extended_sys_state_message(0, int(self._status().landed_state))

    def _msg_home_position(self) -> Message | None:
        home = self._home()
        if not home.valid:
            return None  # PX4 sends HOME_POSITION only once it has a home
        hx, hy, hz = home.pos_ned_m
        return ml.MAVLink_home_position_message(
            round(home.lat_deg * 1e7), round(home.lon_deg * 1e7), round(home.alt_m * 1000.0),
            hx, hy, hz, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self.t_us,
        )  # fmt: skip

    def _motor_pwm(self) -> list[int]:
        armed = self._status().armed
        outputs = [float(u) for u in self.vehicle.motor_outputs]
        pwm = [PWM_DISARMED] * SERVO_CHANNELS
        if armed:
            for i, u in enumerate(outputs[:SERVO_CHANNELS]):
                pwm[i] = round(PWM_MIN + (PWM_MAX - PWM_MIN) * min(1.0, max(0.0, u)))
        return pwm

    def _msg_servo_output_raw(self) -> Message:
        return ml.MAVLink_servo_output_raw_message(self.t_us & 0xFFFFFFFF, 0, *self._motor_pwm())

    def _msg_actuator_output_status(self) -> Message:
        pwm = self._motor_pwm()
        n = len(self.vehicle.motor_outputs)
        values = [float(v) for v in pwm[:n]] + [0.0] * (32 - n)
        return ml.MAVLink_actuator_output_status_message(self.t_us, n, values)

    def _msg_attitude_target(self) -> Message:
        sp = self.vehicle.attitude_target
        wx, wy, wz = sp.body_rates_frd_rad_s.tolist()
        return ml.MAVLink_attitude_target_message(
            self.time_boot_ms & 0xFFFFFFFF, 0, sp.q_wxyz.tolist(), wx, wy, wz, sp.thrust_norm
        )

    def _msg_position_target_local_ned(self) -> Message | None:
        """The trajectory setpoint the position controller tracks; none is sent while no
        position control runs (disarmed, OFFBOARD attitude / rates / actuators)."""
        sp = self.vehicle.position_target
        if sp is None:
            return None
        pos, vel, acc = sp.pos_ned_m.tolist(), sp.vel_ned_m_s.tolist(), sp.acc_ned_m_s2.tolist()
        mask = 0
        for bits, values in ((POS_IGNORE_XYZ, pos), (POS_IGNORE_VXYZ, vel), (POS_IGNORE_AXYZ, acc)):
            for bit, value in zip(bits, values, strict=True):
                if not math.isfinite(value):
                    mask |= bit
        if not math.isfinite(sp.yaw_rad):
            mask |= POS_IGNORE_YAW
        if not math.isfinite(sp.yaw_rate_rad_s):
            mask |= POS_IGNORE_YAW_RATE
        return ml.MAVLink_position_target_local_ned_message(
            self.time_boot_ms & 0xFFFFFFFF, MAV_FRAME_LOCAL_NED, mask, *pos, *vel, *acc,
            sp.yaw_rad, sp.yaw_rate_rad_s,
        )  # fmt: skip

    def _msg_vfr_hud(self) -> Message:
        self._snap()
        vx, vy, vz = self._vel
        alt = self._lat_lon_alt()[2]
        heading = round(math.degrees(self._euler[2])) % 360
        throttle = round(100.0 * min(1.0, max(0.0, self.vehicle.attitude_target.thrust_norm)))
        if not self._status().armed:
            throttle = 0
        return ml.MAVLink_vfr_hud_message(math.nan, math.hypot(vx, vy), heading, throttle, alt, -vz)

    def _msg_altitude(self) -> Message:
        alt = self._lat_lon_alt()[2]
        home = self._home()
        rel = alt - home.alt_m if home.valid else -self._pos[2]
        return ml.MAVLink_altitude_message(
            self.t_us, alt, alt, -self._pos[2], rel, math.nan, math.nan
        )

    def _msg_gps_raw_int(self) -> Message:
        sensors = self.vehicle.sensors
        fix = None if sensors is None else sensors.latest_gps
        if fix is not None:  # the receiver's last fix
            lat, lon, alt = fix.lat_deg, fix.lon_deg, fix.alt_m
            vx, vy, _ = fix.vel_ned_m_s
        else:
            lat, lon, alt = self._lat_lon_alt()
            vx, vy, _ = self._vel
        cog = round(math.degrees(math.atan2(vy, vx)) * 100.0) % 36000
        alt_mm = round(alt * 1000.0)
        return ml.MAVLink_gps_raw_int_message(
            self.t_us, 3, round(lat * 1e7), round(lon * 1e7), alt_mm, 70, 110,
            min(65534, round(math.hypot(vx, vy) * 100.0)), cog, 10, alt_mm, 900, 1780, 400, 0, 0,
        )  # fmt: skip

    def _msg_vibration(self) -> Message:
        return ml.MAVLink_vibration_message(self.t_us, 0.0, 0.0, 0.0, 0, 0, 0)

    def _msg_mission_current(self) -> Message:
        # no mission: seq 0 of none (total UINT16_MAX), MISSION_STATE_NO_MISSION, as PX4
        return ml.MAVLink_mission_current_message(0, 65535, 1, 2)

    def _msg_autopilot_version(self) -> Message:
        uid = 0x4954_0000_0000_0000 | self.system_id  # stable, distinct per instance
        return ml.MAVLink_autopilot_version_message(
            PX4_CAPABILITIES, PX4_FLIGHT_SW_VERSION, PX4_FLIGHT_SW_VERSION, PX4_OS_SW_VERSION, 1,
            list(PX4_CUSTOM_VERSION), list(PX4_CUSTOM_VERSION), [0] * 8, 0, 0, uid, [0] * 18,
        )  # fmt: skip


def _describe(link: _Link, msg: Message, addr: Address) -> str:
    """Who sent a dropped frame, for the operator (type, address, ids, link)."""
    buf = msg.get_msgbuf()
    if buf and buf[0] == ml.PROTOCOL_MARKER_V2 and len(buf) > 6:
        ids = f"system {buf[5]} component {buf[6]}"
    elif len(buf) > 4:
        ids = f"system {buf[3]} component {buf[4]} (MAVLink 1)"
    else:
        ids = "unknown ids"
    return f"{msg.get_type()} from {addr[0]}:{addr[1]}, {ids}, {link.name} link"


# ---------------------------------------------------------------------------------------
# Small numerics (floats, no numpy: called every tick)
# ---------------------------------------------------------------------------------------


def _masked(
    mask: int, bits: tuple[int, int, int], values: tuple[float, float, float]
) -> tuple[float, float, float]:
    """``values`` with NaN where ``mask`` has the component's ignore bit."""
    return (
        math.nan if mask & bits[0] else values[0],
        math.nan if mask & bits[1] else values[1],
        math.nan if mask & bits[2] else values[2],
    )


def _clip16(value: float) -> int:
    return max(-32768, min(32767, round(value)))


def _pressure_hpa(alt_amsl_m: float) -> float:
    """ISA static pressure (hPa) at ``alt_amsl_m`` (troposphere)."""
    return 1013.25 * (1.0 - 2.25577e-5 * alt_amsl_m) ** 5.25588
