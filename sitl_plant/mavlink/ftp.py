"""MAVLink FTP (FILE_TRANSFER_PROTOCOL) over the vehicle's read-only files
(``sitl_plant.onboard_files``), as PX4's ``MavlinkFTP`` answers it:

- the read operations: ListDirectory (``F<name>\\t<size>`` / ``D<name>`` entries from
  the given entry offset, EOF past the last), OpenFileRO (the size in the ACK; one
  session, id 0: a second open is NoSessionsAvailable), ReadFile (EOF at or past the
  end), BurstReadFile (ACKs with data from the offset on, streamed a few per vehicle
  step, then a NAK EOF), TerminateSession, ResetSessions, CalcFileCRC32 (PX4's CRC-32:
  the reflected 0xEDB88320 table, started at 0, no final xor), None (ACKed);
- a path that is not there: FileNotFound (``@PARAM/param.pck`` and every other
  ``@`` path included: PX4 has none); a session that is not open: InvalidSession; a
  size over 239: InvalidDataSize; an unknown opcode: UnknownCommand;
- the write operations (create, write, remove, mkdir, rmdir, truncate, rename):
  FailFileProtected, the files being read-only (PX4's answer outside its writable root);
- a request again after its reply (the reply lost: same sequence number) gets the same
  small reply again, not a second execution; a session idle for 10 s is closed.

The protocol core (``FtpServer``) works on the 251-byte payload; ``Ftp`` puts it on the
wire. Differences from PX4: no ``.`` / ``..`` entries (skip entries) in listings, and
opening or CRC-ing a directory is FailErrno EISDIR at once (PX4's open succeeds, its
reads then fail).
"""

from __future__ import annotations

import errno
import struct
import zlib
from collections import Counter
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

from sitl_plant.mavlink.protocol import COMPONENT_ID, WireEvent
from sitl_plant.mavlink.wire import Link, Wire
from sitl_plant.onboard_files import OnboardFiles

PAYLOAD_BYTES = 251
HEADER = struct.Struct(
    "<HBBBBBBI"
)  # seq, session, opcode, size, req_opcode, burst_complete, pad, offset
MAX_DATA = PAYLOAD_BYTES - HEADER.size  # 239
SESSION_IDLE_US = 10_000_000  # PX4 closes a session without activity after 10 s
BURST_PACKETS_PER_STEP = 32


class Op(IntEnum):
    NONE = 0
    TERMINATE_SESSION = 1
    RESET_SESSIONS = 2
    LIST_DIRECTORY = 3
    OPEN_FILE_RO = 4
    READ_FILE = 5
    CREATE_FILE = 6
    WRITE_FILE = 7
    REMOVE_FILE = 8
    CREATE_DIRECTORY = 9
    REMOVE_DIRECTORY = 10
    OPEN_FILE_WO = 11
    TRUNCATE_FILE = 12
    RENAME = 13
    CALC_FILE_CRC32 = 14
    BURST_READ_FILE = 15
    ACK = 128
    NAK = 129


class Err(IntEnum):
    NONE = 0
    FAIL = 1
    FAIL_ERRNO = 2
    INVALID_DATA_SIZE = 3
    INVALID_SESSION = 4
    NO_SESSIONS_AVAILABLE = 5
    EOF = 6
    UNKNOWN_COMMAND = 7
    FILE_EXISTS = 8
    FILE_PROTECTED = 9
    FILE_NOT_FOUND = 10


_WRITES = frozenset({
    Op.CREATE_FILE, Op.REMOVE_FILE, Op.CREATE_DIRECTORY, Op.REMOVE_DIRECTORY,
    Op.OPEN_FILE_WO, Op.TRUNCATE_FILE, Op.RENAME,
})  # fmt: skip


@dataclass(frozen=True)
class Packet:
    """An FTP payload's fields (``data`` the first ``size`` bytes)."""

    seq: int
    session: int
    opcode: int
    size: int
    req_opcode: int
    burst_complete: int
    offset: int
    data: bytes

    @classmethod
    def unpack(cls, payload: bytes) -> Packet:
        raw = bytes(payload).ljust(PAYLOAD_BYTES, b"\x00")
        seq, session, opcode, size, req, burst, _, offset = HEADER.unpack_from(raw)
        return cls(seq, session, opcode, size, req, burst, offset, raw[HEADER.size :])

    def pack(self) -> bytes:
        head = HEADER.pack(
            self.seq & 0xFFFF, self.session, self.opcode, self.size, self.req_opcode,
            self.burst_complete, 0, self.offset,
        )  # fmt: skip
        return (head + self.data[: self.size]).ljust(PAYLOAD_BYTES, b"\x00")

    def path(self) -> str:
        """The data as PX4 reads a path: up to ``size`` bytes, up to the first NUL."""
        return self.data[: self.size].split(b"\x00", 1)[0].decode("utf-8", "replace")


def px4_crc32(data: bytes) -> int:
    """PX4's ``crc32part(data, len, 0)``: zlib's CRC-32 without its initial and final
    inversion."""
    return zlib.crc32(data, 0xFFFFFFFF) ^ 0xFFFFFFFF


class _Failure(Exception):
    def __init__(self, code: Err, os_errno: int = 0) -> None:
        super().__init__(code.name)
        self.code, self.os_errno = code, os_errno


@dataclass
class _Session:
    content: bytes
    last_active_us: int
    burst_offset: int | None = None  # streaming from here while not None
    burst_seq: int = 0


class FtpServer:
    """The protocol over ``files``: ``request(payload, now_us)`` returns the reply
    payload (None: a burst, whose packets ``burst(n)`` gives); ``expire(now_us)``
    closes an idle session."""

    def __init__(self, files: OnboardFiles) -> None:
        self._files = files
        self._session: _Session | None = None
        self._last_reply: Packet | None = None

    def request(self, payload: bytes, now_us: int) -> bytes | None:
        req = Packet.unpack(payload)
        last = self._last_reply
        if last is not None and (req.seq + 1) & 0xFFFF == last.seq:
            return last.pack()  # our reply was lost: the same answer, not a second run
        if self._session is not None:
            self._session.last_active_us = now_us
        try:
            if req.size > MAX_DATA:
                raise _Failure(Err.INVALID_DATA_SIZE)
            reply = self._work(req, now_us)
        except _Failure as failure:
            reply = _nak(req, failure.code, failure.os_errno)
        self._last_reply = None
        if reply is None:
            return None
        if reply.size <= 4 and not (
            reply.opcode == Op.NAK and reply.data[0] == Err.NO_SESSIONS_AVAILABLE
        ):
            self._last_reply = (
                reply  # PX4 keeps the small replies only (no side effects in the rest)
            )
        return reply.pack()

    def burst(self, max_packets: int) -> list[bytes]:
        """The next packets of a burst in progress (the last one a NAK EOF)."""
        session = self._session
        out: list[bytes] = []
        while session is not None and session.burst_offset is not None and len(out) < max_packets:
            offset, seq = session.burst_offset, session.burst_seq
            session.burst_seq += 1
            if offset >= len(session.content):
                nak = Packet(seq, 0, Op.NAK, 1, Op.BURST_READ_FILE, 0, offset, bytes([Err.EOF]))
                out.append(nak.pack())
                session.burst_offset = None
                break
            chunk = session.content[offset : offset + MAX_DATA]
            out.append(
                Packet(seq, 0, Op.ACK, len(chunk), Op.BURST_READ_FILE, 0, offset, chunk).pack()
            )
            session.burst_offset = offset + len(chunk)
        return out

    def expire(self, now_us: int) -> None:
        if self._session is not None and now_us - self._session.last_active_us > SESSION_IDLE_US:
            self._session = None
            self._last_reply = None

    def _work(self, req: Packet, now_us: int) -> Packet | None:
        op = req.opcode
        if op == Op.NONE:
            return _ack(req, b"")
        if op == Op.LIST_DIRECTORY:
            return _ack(req, self._list(req.path(), req.offset))
        if op == Op.OPEN_FILE_RO:
            return self._open(req, now_us)
        if op == Op.READ_FILE:
            return _ack(req, self._read(req))
        if op == Op.BURST_READ_FILE:
            session = self._open_session(req)
            session.burst_offset, session.burst_seq = req.offset, req.seq + 1
            return None
        if op == Op.TERMINATE_SESSION:
            self._open_session(req)
            self._session = None
            return _ack(req, b"")
        if op == Op.RESET_SESSIONS:
            self._session = None
            return _ack(req, b"")
        if op == Op.CALC_FILE_CRC32:
            return _ack(req, struct.pack("<I", px4_crc32(self._content(req.path()))))
        if op == Op.WRITE_FILE:
            self._open_session(req)  # no write session can be open: InvalidSession
        if op in _WRITES:
            raise _Failure(Err.FILE_PROTECTED)
        raise _Failure(Err.UNKNOWN_COMMAND)

    def _list(self, path: str, offset: int) -> bytes:
        entries = self._files.list_dir(path)
        if entries is None:
            raise _Failure(Err.FILE_NOT_FOUND)
        data = b""
        for entry in entries[offset:]:
            text = entry.name if entry.is_dir else f"{entry.name}\t{entry.size_bytes}"
            item = (b"D" if entry.is_dir else b"F") + text.encode() + b"\x00"
            if len(data) + len(item) > MAX_DATA:
                break
            data += item
        if not data:
            raise _Failure(Err.EOF)
        return data

    def _content(self, path: str) -> bytes:
        if self._files.is_dir(path):
            raise _Failure(Err.FAIL_ERRNO, errno.EISDIR)
        content = self._files.read_file(path)
        if content is None:
            raise _Failure(Err.FILE_NOT_FOUND)
        return content

    def _open(self, req: Packet, now_us: int) -> Packet:
        if self._session is not None:
            raise _Failure(Err.NO_SESSIONS_AVAILABLE)
        content = self._content(req.path())
        self._session = _Session(content, now_us)
        return _ack(req, struct.pack("<I", len(content)), session=0)

    def _open_session(self, req: Packet) -> _Session:
        if req.session != 0 or self._session is None:
            raise _Failure(Err.INVALID_SESSION)
        return self._session

    def _read(self, req: Packet) -> bytes:
        content = self._open_session(req).content
        if req.offset >= len(content):
            raise _Failure(Err.EOF)
        return content[req.offset : req.offset + req.size]


def _ack(req: Packet, data: bytes, session: int | None = None) -> Packet:
    return Packet(
        req.seq + 1, req.session if session is None else session, Op.ACK, len(data),
        req.opcode, 0, req.offset, data,
    )  # fmt: skip


def _nak(req: Packet, code: Err, os_errno: int) -> Packet:
    data = bytes([code, os_errno]) if code == Err.FAIL_ERRNO else bytes([code])
    return Packet(req.seq + 1, req.session, Op.NAK, len(data), req.opcode, 0, req.offset, data)


class Ftp:
    """FILE_TRANSFER_PROTOCOL on the wire (``handlers``); ``after_step`` once per
    vehicle step streams a burst and closes an idle session."""

    def __init__(self, files: OnboardFiles, wire: Wire, now_us: Any) -> None:
        self._wire = wire
        self._counters: Counter[str] = wire.counters
        self._now_us = now_us  # () -> the vehicle's simulated time (us)
        self.server = FtpServer(files)
        self._burst_to: tuple[Link, int, int] | None = None
        self.handlers = {"FILE_TRANSFER_PROTOCOL": self.on_file_transfer_protocol}

    def on_file_transfer_protocol(self, link: Link, msg: Any) -> None:
        if msg.target_system not in (0, self._wire.system_id) or msg.target_component not in (
            0,
            COMPONENT_ID,
        ):
            self._counters[WireEvent.NOT_FOR_US] += 1
            return
        payload = bytes(msg.payload)
        if payload[3:4] in (bytes([Op.ACK]), bytes([Op.NAK])):
            return  # an answer, not a request
        peer = (link, msg.get_srcSystem(), msg.get_srcComponent())
        reply = self.server.request(payload, self._now_us())
        if reply is None:
            self._burst_to = peer
            self._send_burst()
        else:
            self._send(peer, reply)

    def after_step(self) -> None:
        self.server.expire(self._now_us())
        if self._burst_to is not None:
            self._send_burst()

    def _send_burst(self) -> None:
        assert self._burst_to is not None
        for payload in self.server.burst(BURST_PACKETS_PER_STEP):
            self._send(self._burst_to, payload)

    def _send(self, peer: tuple[Link, int, int], payload: bytes) -> None:
        link, system, component = peer
        msg = link.mav.file_transfer_protocol_encode(0, system, component, list(payload))
        self._wire.send(link, msg)
