"""MAVLink 2 signing on our side (``docs/signing.md``): the key and its options, and the
check of every received frame in the MAVLink C library's order (signature, then the
stream's timestamp). The check is this package's own, not pymavlink's (which records a
frame's timestamp before it verifies the signature) nor the SITL's (the SITL shares no
code with the controller side)."""

from __future__ import annotations

import hashlib
import hmac
from dataclasses import dataclass, field

from offboard.link.messages import LinkEvent
from offboard.signing_clock import signing_timestamp_now

SIGNING_DROPS = frozenset({LinkEvent.UNSIGNED, LinkEvent.BAD_SIGNATURE, LinkEvent.REPLAYED})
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


class SignatureCheck:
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
        return max(self.floor_ts, signing_timestamp_now())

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
