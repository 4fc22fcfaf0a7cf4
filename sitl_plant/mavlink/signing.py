"""The receiving half of MAVLink 2 signing (``SignatureCheck``), signing timestamps, and
the rate-limited warnings about dropped frames. The sending half is pymavlink's
(``wire.Wire`` sets its key, link id and timestamp)."""

from __future__ import annotations

import hashlib
import hmac
import sys
import time
from collections import Counter
from collections.abc import Callable
from typing import ClassVar

from pymavlink.dialects.v20 import common as ml
from pymavlink.dialects.v20.common import MAVLink_message as Message

from sitl_plant.mavlink.protocol import Address, WireEvent

SIGNING_EPOCH_UNIX_S = 1420070400  # signing timestamps: 10 us units since 2015-01-01 UTC
SIGNATURE_LEN = 13  # link id (1), timestamp (6), signature (6)
NEW_STREAM_MAX_AGE = 6_000_000  # 60 s in 10 us: an older first frame of a stream is stale
# Accepted unsigned even with a key (PX4's and ArduPilot's allowlists share these two):
# discovery and radio modems that cannot sign. They never move a link's peer address.
UNSIGNED_ALLOWED_IDS = frozenset({ml.MAVLINK_MSG_ID_HEARTBEAT, ml.MAVLINK_MSG_ID_RADIO_STATUS})
SIGNING_WARN_INTERVAL_S = 1.0  # at most one stderr warning per drop reason per second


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


class DropWarnings:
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


def stderr_warning(text: str) -> None:
    print(f"flmpc sitl: {text}", file=sys.stderr, flush=True)


def describe_sender(link_name: str, msg: Message, addr: Address) -> str:
    """Who sent a dropped frame, for the operator (type, address, ids, link)."""
    buf = msg.get_msgbuf()
    if buf and buf[0] == ml.PROTOCOL_MARKER_V2 and len(buf) > 6:
        ids = f"system {buf[5]} component {buf[6]}"
    elif len(buf) > 4:
        ids = f"system {buf[3]} component {buf[4]} (MAVLink 1)"
    else:
        ids = "unknown ids"
    return f"{msg.get_type()} from {addr[0]}:{addr[1]}, {ids}, {link_name} link"
