"""The link's transport: one MAVLink connection to one vehicle, through mavutil.

It opens the URL, sends our HEARTBEAT at 1 Hz as an onboard controller, learns the
vehicle's ids (and pins its address) from its heartbeat, checks signatures
(:mod:`offboard.link.signing`), and turns what it receives into plain events: the
vehicle's status here, the state through the injected
:class:`~offboard.telemetry.StateEstimator`, and what a service registered in
``_decoders``. Malformed input never raises out of :meth:`Transport.poll`: it is counted
in ``counters`` (:class:`~offboard.link.messages.LinkEvent`). :meth:`Transport._request`
is the services' send-until-answered.

URLs: :mod:`offboard.link_url`.
"""

from __future__ import annotations

import contextlib
import math
import socket
import struct
import time
import typing
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO, TypeVar

from offboard.link.messages import (
    DEFAULT_SYSTEM_ID,
    MAV_AUTOPILOT_INVALID,
    MAV_COMP_ID_ONBOARD_COMPUTER,
    MAV_TYPE_ONBOARD_CONTROLLER,
    Event,
    GlobalPosition,
    Heartbeat,
    LandedState,
    LinkEvent,
    StateUpdate,
    StatusText,
    mavutil,
    ml,
)
from offboard.link.signing import SIGNING_DROPS, LinkSigning, SignatureCheck
from offboard.link_url import mavutil_address
from offboard.telemetry import StateEstimator

_T = TypeVar("_T")
STATUSTEXT_CHUNK = 50  # characters of text per STATUSTEXT
STATUSTEXT_MAX_CHUNKS = 20
STATUSTEXT_PENDING = 8  # chunked texts being put together at once
# the messages that carry the state, by name (what _decode_known reads)
STATE_MESSAGES = frozenset({"ODOMETRY", "ATTITUDE_QUATERNION", "ATTITUDE", "LOCAL_POSITION_NED"})


def _connect(url: str, system_id: int) -> Any:
    device, baud = mavutil_address(url)
    kwargs: dict[str, Any] = {
        "source_system": system_id,
        "source_component": MAV_COMP_ID_ONBOARD_COMPUTER,
        "dialect": "common",
        "autoreconnect": True,
    }
    if baud is not None:
        kwargs["baud"] = baud
    conn = mavutil.mavlink_connection(device, **kwargs)
    conn.mav.robust_parsing = True
    return conn


class Transport:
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
        self.url = url
        self.system_id = system_id  # ours: what the vehicle's GCS failsafe may watch
        self.estimator = estimator
        self.clock = clock
        self.counters: Counter[LinkEvent] = Counter()
        self.conn: Any = _connect(url, system_id)
        self.signing = signing
        self._trusted_address: Any = None  # source of the last frame that passed the check
        self.mav, self._check = self._sender(signing)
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
        self._rx.robust_parsing = True  # parses only, without a key: SignatureCheck checks
        self._rx_address: Any = None  # source of the datagram being decoded (UDP server)
        # received frames whose bookkeeping (tlog, mavutil's state) waits until our answer
        # has left: (wall time of arrival in us, message)
        self._unsettled: list[tuple[int, Any]] = []
        self.spin_missed = False  # the last poll spun, then had to sleep
        self._tlog: BinaryIO | None = None if tlog_path is None else self._open_tlog(tlog_path)
        self.target_system = 0
        self.target_component = 0
        self.vehicle: Heartbeat | None = None
        self._vehicle_address: Any = None  # pinned at the vehicle's first heartbeat
        self.statustexts: list[StatusText] = []
        self._text_chunks: dict[int, dict[int, str]] = {}  # STATUSTEXT id -> chunks so far
        self._next_heartbeat_s = -math.inf
        # which messages carry the state: all of them until request_telemetry chooses
        self.state_messages: frozenset[str] = STATE_MESSAGES
        # what the services decode (a message type -> its event, None: consumed)
        self._decoders: dict[str, Callable[[Any], Event | None]] = {}

    def _sender(self, signing: LinkSigning | None) -> tuple[Any, SignatureCheck | None]:
        """What we send goes through. With signing it is a second MAVLink instance that
        signs; ``conn.mav`` then only parses, without a key, so that pymavlink's own check
        never runs and ours (the SignatureCheck) sees every frame."""
        if signing is None:
            return self.conn.mav, None
        check = SignatureCheck(
            signing.secret_key, signing.require_signed, signing.initial_timestamp
        )
        mav = ml.MAVLink(
            self.conn, srcSystem=self.system_id, srcComponent=MAV_COMP_ID_ONBOARD_COMPUTER
        )
        mav.signing.secret_key = signing.secret_key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = signing.link_id
        mav.signing.timestamp = check.floor()
        return mav, check

    def _open_tlog(self, path: Path) -> BinaryIO:
        # mavutil logs what it receives on stream links; on a UDP server link we read the
        # datagrams ourselves and log them (_recv_udp). What we send: _log_sent.
        self.conn.setup_logfile(str(path), mode="wb")
        self.mav.set_send_callback(self._log_sent)
        return typing.cast(BinaryIO, self.conn.logfile)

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
            if verdict in SIGNING_DROPS:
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
        if kind == "EXTENDED_SYS_STATE":
            return LandedState(msg.landed_state)
        if kind == "GLOBAL_POSITION_INT":
            return GlobalPosition(msg.alt * 1e-3, msg.relative_alt * 1e-3)
        decoder = self._decoders.get(kind)
        return None if decoder is None else decoder(msg)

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

    @property
    def signing_timestamp(self) -> int:
        """Our next signing timestamp (0 without signing): store it at exit."""
        if self._check is None:
            return 0
        return max(int(self.mav.signing.timestamp), self._check.floor())
