"""The transport: two UDP links (sockets, peers, signing), datagrams parsed into
messages for the handlers, and frames queued into datagrams (``Wire``)."""

from __future__ import annotations

import contextlib
import math
import select
import socket
import time
from collections import Counter, deque
from collections.abc import Callable
from functools import partial
from typing import Any

from pymavlink.dialects.v20 import common as ml
from pymavlink.dialects.v20.common import MAVLink_message as Message

from sitl_plant.mavlink.config import SitlWireConfig
from sitl_plant.mavlink.protocol import COMPONENT_ID, SIGNING_DROPS, Address, WireEvent
from sitl_plant.mavlink.signing import DropWarnings, SignatureCheck, describe_sender

PEER_SILENT_S = 5.0  # wall seconds of silence before another address may take a link over
MAX_DATAGRAM_BYTES = 1400  # fits an Ethernet MTU: a ground station may be on another host


class Stream:
    """One periodic message on one link; times in simulated microseconds."""

    __slots__ = ("default_us", "interval_us", "msg_id", "next_us")

    def __init__(self, msg_id: int, interval_us: int) -> None:
        self.msg_id = msg_id
        self.default_us = interval_us  # -1: off by default
        self.interval_us = interval_us
        self.next_us = 0


class Link:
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
        self.streams: dict[int, Stream] = {}
        self.active: list[Stream] = []  # the streams sent now (interval_us > 0)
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


Handler = Callable[[Link, Any], None]


class Wire:
    """The api link (and the gcs link unless ``config.gcs_enabled`` is False): one
    non-blocking UDP socket each, read in one ``select()``.

    ``poll`` parses each datagram on its own, checks signatures (with a key), pins the
    peers and hands each message to ``handlers[type]`` (filled in by the server),
    counting every drop in ``counters``. ``send`` queues a frame (signed with a key) on
    a link, ``flush`` sends the queues as datagrams. ``wake`` makes a waiting ``poll``
    return (safe from a signal handler).
    """

    def __init__(
        self,
        config: SitlWireConfig,
        counters: Counter[str],
        warn: Callable[[str], None],
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config
        self.system_id = config.system_id
        self.counters = counters
        self.handlers: dict[str, Handler] = {}
        key = config.signing_key
        self.signature_check: SignatureCheck | None = None
        if key is not None:
            self.signature_check = SignatureCheck(key, config.signing_initial_timestamp)
        self._drop_warnings = DropWarnings(warn, clock=clock)
        self._closed_signing_timestamp = 0
        self.links: list[Link] = []
        try:
            self.api = self._open_link("api", config.api_local, config.api_remote)
            self.gcs: Link | None = None
            if config.gcs_enabled:
                self.gcs = self._open_link("gcs", config.gcs_local, config.gcs_remote)
        except OSError:
            for link in self.links:
                link.sock.close()
            raise
        self._socks = [link.sock for link in self.links]
        # wake() interrupts a poll that waits (select resumes after a signal otherwise:
        # a lockstep vehicle waiting for an answer would stop only at its timeout)
        self._wake_rx, self._wake_tx = socket.socketpair()
        for end in (self._wake_rx, self._wake_tx):
            end.setblocking(False)
        self._link_of = {link.sock.fileno(): link for link in self.links}

    def _open_link(self, name: str, local: Address, remote: Address) -> Link:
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
            mav.signing.link_id = len(self.links)  # api 0, gcs 1
            mav.signing.timestamp = self.signature_check.timestamp_floor()
            rx = ml.MAVLink(None, srcSystem=self.system_id, srcComponent=COMPONENT_ID)
            rx.robust_parsing = True
        try:  # resolve a host name once, not at every sendto
            remote = (socket.gethostbyname(remote[0]), remote[1])
        except OSError:
            sock.close()
            raise
        link = Link(name, sock, mav, remote, rx)
        self.links.append(link)
        return link

    # -- lifecycle --------------------------------------------------------------------

    @property
    def local_ports(self) -> dict[str, int]:
        """Bound local UDP port of each link (useful with local port 0)."""
        return {link.name: link.sock.getsockname()[1] for link in self.links}

    @property
    def peers(self) -> dict[str, Address | None]:
        return {link.name: link.peer_addr for link in self.links}

    def wake(self) -> None:
        with contextlib.suppress(OSError):  # full (already woken) or closed
            self._wake_tx.send(b"\0")

    @property
    def signing_timestamp(self) -> int:
        """The next signing timestamp any link would use (0 without signing)."""
        if self.signature_check is None:
            return 0
        current = max((link.mav.signing.timestamp for link in self.links), default=0)
        return max(current, self._closed_signing_timestamp, self.signature_check.timestamp_floor())

    def close(self) -> None:
        if self.signature_check is not None and self.links:
            self._closed_signing_timestamp = self.signing_timestamp
        for link in self.links:
            link.sock.close()
        self.links = []
        self._wake_rx.close()
        self._wake_tx.close()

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
                self.on_datagram(link, data, addr)
        return handled

    def on_datagram(self, link: Link, data: bytes, addr: Address) -> None:
        """Parse one datagram received on ``link`` from ``addr`` and handle its messages."""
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
            self._on_message(link, msg, addr)

    def _on_message(self, link: Link, msg: Any, addr: Address) -> None:
        counters = self.counters
        msg_type = msg.get_type()
        if msg_type == "BAD_DATA":
            reason = str(getattr(msg, "reason", ""))
            if "CRC" in reason:
                counters[WireEvent.BAD_CRC] += 1
            elif "prefix" in reason:
                counters[WireEvent.BAD_PREFIX] += 1
            else:
                counters[WireEvent.BAD_DATA] += 1
            return
        trusted = True
        check = self.signature_check
        if check is not None:
            # before anything acts on it (handlers, the lockstep gate, the peer address)
            verdict = check.check(msg.get_msgbuf())
            counters[verdict] += 1
            if verdict in SIGNING_DROPS:
                self._drop_warnings.drop(verdict, partial(describe_sender, link.name, msg, addr))
                return
            trusted = verdict is WireEvent.SIGNED
        if msg_type.startswith("UNKNOWN_"):
            counters[WireEvent.UNKNOWN_MESSAGE] += 1
            return
        if self._addressed_to_us(msg):
            # a known frame for us: the link answers its sender if it is (or may
            # become) the pinned peer
            targeted = getattr(msg, "target_system", 0) == self.system_id
            link.heard(addr, move_peer=trusted, targeted=targeted)
        counters[WireEvent.MESSAGE] += 1
        handler = self.handlers.get(msg_type)
        if handler is None:
            counters[WireEvent.IGNORED] += 1
            return
        try:
            handler(link, msg)
        except Exception:  # a malformed field must not stop the vehicle
            counters[WireEvent.HANDLER_ERROR] += 1

    def _addressed_to_us(self, msg: Any) -> bool:
        """No target, or a target of 0 (broadcast) or ours; counts nothing."""
        target_system = getattr(msg, "target_system", 0)
        target_component = getattr(msg, "target_component", 0)
        return target_system in (0, self.system_id) and target_component in (0, COMPONENT_ID)

    def for_us(self, target_system: int, target_component: int) -> bool:
        """Setpoint / parameter targeting, as PX4: 0 is a wildcard."""
        ok = target_system in (0, self.system_id) and target_component in (0, COMPONENT_ID)
        if not ok:
            self.counters[WireEvent.NOT_FOR_US] += 1
        return ok

    # -- output -------------------------------------------------------------------------

    def send(self, link: Link, msg: Message) -> None:
        """Queue ``msg`` on ``link``; ``flush`` sends the queue. Frames are packed into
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

    def send_all(self, msg: Message) -> None:
        """``send`` on every link."""
        for link in self.links:
            self.send(link, msg)

    def _flush_link(self, link: Link) -> None:
        if not link.out:
            return
        try:
            link.sock.sendto(link.out, link.addr)
        except OSError:
            self.counters[WireEvent.SEND_ERROR] += 1
        link.out.clear()

    def flush(self) -> None:
        for link in self.links:
            if link.out:
                self._flush_link(link)
