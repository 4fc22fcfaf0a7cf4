"""The relay's UDP engine: two sockets and one thread running one ``select()`` loop with
short timeouts over both sockets and a wake-up socket, feeding
``mission.relay.schedule.LinkSchedule`` with each datagram's arrival time (the kernel's
where Linux gives it) and sending what falls due. No per-packet threads or timers.

The *listen* socket is bound to ``listen``; the *upstream* socket (an ephemeral port)
talks to ``target``. Datagrams arriving on the listen socket go to ``target`` from the
upstream socket; datagrams arriving on the upstream socket go back, from the listen
socket, to the last address the listen socket heard from (as MAVLink UDP endpoints
answer). Times are ``time.monotonic()`` seconds (or a given clock's); outage windows count
from ``start()``.
"""

from __future__ import annotations

import contextlib
import ipaddress
import logging
import math
import select
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable
from types import TracebackType

import numpy as np

from mission.relay.impairment import Direction, Impairment, Mode
from mission.relay.schedule import Leg, LinkSchedule

log = logging.getLogger(__name__)

Address = tuple[str, int]

POLL_S = 0.05  # longest select() wait: bounds how late stop() and outage() are noticed
MAX_DATAGRAM = 65535
RECV_BATCH = 256  # datagrams read per socket per pass, so a flood cannot starve delivery
SOCKET_BUFFER_BYTES = 4 * 1024 * 1024  # asked for; the kernel caps it at net.core.rmem_max
STOP_JOIN_S = 2.0
# Linux SO_TIMESTAMPNS (the asm-generic and x86 value; Python 3.11 does not export it):
# the kernel's receive time, so that delays and outage windows count from when a
# datagram reached the host even when the relay thread was not scheduled at once.
SO_TIMESTAMPNS = 35
TIMESPEC = struct.Struct("@qq")  # struct timespec on 64-bit Linux
MAX_KERNEL_QUEUE_S = 5.0  # an older kernel stamp is taken for a clock step: use now


class Relay:
    """A UDP relay impairing each direction; runs in a background thread.

    ``Relay(target=("127.0.0.1", port), uplink=Impairment(loss=0.1), seed=1)`` then
    ``start()`` / ``stop()``, or ``with Relay(...) as relay:``. ``listen_address`` is
    the bound address (bind port 0 to let the OS choose). ``stats()`` returns
    ``{"uplink": {counter: int}, "downlink": {...}}`` (``COUNTERS``). IPv4 only.
    ``clock`` (``time.monotonic`` by default) times arrivals, delays and outages.

    For a seed, the impairment decisions of the n-th datagram of a direction depend only
    on n (and, for which bytes are corrupted, on the lengths of the earlier corrupted
    datagrams), not on timing, the mode or the other direction.
    """

    def __init__(
        self,
        target: Address,
        listen: Address = ("127.0.0.1", 0),
        *,
        mode: Mode | str = Mode.CLIENT_FIRST,
        uplink: Impairment | None = None,
        downlink: Impairment | None = None,
        seed: int | None = None,
        clock: Callable[[], float] | None = None,
    ) -> None:
        self.mode = Mode(mode)
        self.target: Address = (_resolve(target[0]), int(target[1]))
        self._listen_request: Address = (listen[0], int(listen[1]))
        seeds = np.random.SeedSequence(seed)
        self.seed = int(seeds.entropy)  # type: ignore[arg-type]  # the one to pass to reproduce
        # leg 0: listen socket -> target; leg 1: upstream socket -> last listen-side peer
        self._schedule = LinkSchedule(
            self.mode, uplink or Impairment(), downlink or Impairment(), seeds
        )
        self.peer: Address | None = None  # last address heard on the listen socket
        self.started_at: float | None = None  # the clock at start()
        self._listen_sock: socket.socket | None = None
        self._upstream_sock: socket.socket | None = None
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self._stop = threading.Event()
        self._counters_lock = threading.Lock()  # held by the relay thread for each pass
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._stopped_at: float | None = None
        self._listen_bound: Address | None = None
        self._upstream_bound: Address | None = None
        self._kernel_stamps = False
        self._clock = _ClockOffset()
        # A scripted clock (a test's) is the only time source: the kernel's receive stamps
        # are on the host's clock, so they are not read then.
        self._now = clock or time.monotonic
        self._scripted_clock = clock is not None

    # -- lifecycle -----------------------------------------------------------------------

    def start(self) -> Relay:
        """Bind both sockets and start the relay thread; a relay starts once."""
        if self._thread is not None:
            raise RuntimeError("a Relay is started once; make a new one")
        listen = _udp_socket()
        upstream = _udp_socket()
        try:
            _bind(listen, (_resolve(self._listen_request[0]), self._listen_request[1]))
            _bind(upstream, ("127.0.0.1" if _is_loopback(self.target[0]) else "0.0.0.0", 0))
            self._wake_r, self._wake_w = socket.socketpair()
        except OSError:
            listen.close()
            upstream.close()
            raise
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._listen_sock, self._upstream_sock = listen, upstream
        self._kernel_stamps = (
            not self._scripted_clock
            and _enable_kernel_stamps(listen)
            and _enable_kernel_stamps(upstream)
        )
        self._listen_bound = _sockname(listen)
        self._upstream_bound = _sockname(upstream)
        self.started_at = self._now()
        self._schedule.start(self.started_at)
        self._thread = threading.Thread(target=self._run, name="flmpc-relay", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread (promptly: it is woken) and close the sockets. Queued datagrams
        are discarded (they stay in ``queued``). Idempotent. Re-raises an error that
        ended the relay thread."""
        thread = self._thread
        if thread is not None and thread.is_alive():
            self._stop.set()
            self._wake()
            thread.join(STOP_JOIN_S)
            if thread.is_alive():  # pragma: no cover - would be a bug in _run
                raise RuntimeError("relay thread did not stop")
        for sock in (self._listen_sock, self._upstream_sock, self._wake_r, self._wake_w):
            if sock is not None:
                sock.close()
        if self._stopped_at is None and self.started_at is not None:
            self._stopped_at = self._now()
        if self._error is not None:
            error, self._error = self._error, None
            raise error

    def __enter__(self) -> Relay:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    # -- queries and control ---------------------------------------------------------------

    @property
    def listen_address(self) -> Address:
        """The bound listen address (from ``start()`` on)."""
        if self._listen_bound is None:
            raise RuntimeError("the relay has not been started")
        return self._listen_bound

    @property
    def upstream_address(self) -> Address:
        """The relay's address as ``target`` sees it (from ``start()`` on)."""
        if self._upstream_bound is None:
            raise RuntimeError("the relay has not been started")
        return self._upstream_bound

    @property
    def kernel_timestamps(self) -> bool:
        """Whether arrival times are the kernel's (Linux) rather than the relay thread's."""
        return self._kernel_stamps

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def uptime_s(self) -> float:
        if self.started_at is None:
            return 0.0
        end = self._stopped_at if self._stopped_at is not None else self._now()
        return end - self.started_at

    def impairment(self, direction: Direction | str) -> Impairment:
        return self._schedule.leg(direction).impairment

    def stats(self) -> dict[str, dict[str, int]]:
        """``{"uplink": {...}, "downlink": {...}}``, counters as in ``COUNTERS``."""
        with self._counters_lock:
            return self._schedule.stats()

    def outage(self, duration_s: float, direction: Direction | str | None = None) -> None:
        """Cut the link now for ``duration_s`` in one direction, or both (None)."""
        if self.started_at is None:
            raise RuntimeError("outage() needs a started relay")
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ValueError(f"outage duration must be > 0 s, got {duration_s!r}")
        schedule = self._schedule
        legs = (
            (schedule.uplink, schedule.downlink)
            if direction is None
            else (schedule.leg(direction),)
        )
        now = self._now()
        for leg in legs:
            leg.add_outage(now, now + duration_s)
        self._wake()

    def _wake(self) -> None:
        if self._wake_w is not None:
            with contextlib.suppress(OSError):  # buffer full (already woken) or closed
                self._wake_w.send(b"\0")

    # -- the loop ----------------------------------------------------------------------------

    def _run(self) -> None:
        assert self._listen_sock is not None
        assert self._upstream_sock is not None
        assert self._wake_r is not None
        listen, upstream, wake = self._listen_sock, self._upstream_sock, self._wake_r
        try:
            while not self._stop.is_set():
                readable, _, _ = select.select(
                    [listen, upstream, wake], [], [], self._timeout_s(self._now())
                )
                if wake in readable:
                    _drain(wake)
                with self._counters_lock:  # stats() sees whole passes: the identity holds
                    if listen in readable:
                        self._receive(listen, 0)
                    if upstream in readable:
                        self._receive(upstream, 1)
                    self._schedule.deliver_due(self._now(), self._send)
        except BaseException as exc:  # kept for stop() to re-raise: no silent thread death
            log.exception("relay thread failed")
            self._error = exc

    def _timeout_s(self, now: float) -> float:
        return max(0.0, min(now + POLL_S, self._schedule.next_event_s()) - now)

    def _receive(self, sock: socket.socket, leg_index: int) -> None:
        leg = self._schedule.legs[leg_index]
        stamp_space = socket.CMSG_SPACE(TIMESPEC.size) if self._kernel_stamps else 0
        for _ in range(RECV_BATCH):
            try:
                if stamp_space:
                    data, ancillary, _, address = sock.recvmsg(MAX_DATAGRAM, stamp_space)
                else:
                    data, address = sock.recvfrom(MAX_DATAGRAM)
                    ancillary = []
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionError:  # ICMP port unreachable reported on some systems
                continue
            arrival_s = self._arrival_s(leg, ancillary, self._now())
            if leg_index == 0:
                self.peer = (address[0], address[1])
            self._schedule.arrive(leg_index, data, arrival_s, peer_known=self.peer is not None)

    def _arrival_s(self, leg: Leg, ancillary: list[tuple[int, int, bytes]], now_s: float) -> float:
        """When the datagram reached the host: the kernel's stamp where there is one, else
        now; never later than now nor earlier than the previous one of the direction (so
        that an undelayed direction stays in order)."""
        stamp_s = _kernel_stamp_s(ancillary)
        arrival_s = now_s
        if stamp_s is not None:
            converted_s = self._clock.to_monotonic_s(stamp_s, now_s)
            if now_s - MAX_KERNEL_QUEUE_S <= converted_s <= now_s:  # else a clock step
                arrival_s = converted_s
        arrival_s = max(arrival_s, leg.last_arrival_s)
        leg.last_arrival_s = arrival_s
        return arrival_s

    def _send(self, leg_index: int, data: bytes) -> bool:
        assert self._listen_sock is not None
        assert self._upstream_sock is not None
        if leg_index == 0:
            sock, destination = self._upstream_sock, self.target
        else:
            sock, destination = self._listen_sock, self.peer  # type: ignore[assignment]
        try:
            sock.sendto(data, destination)
        except OSError as exc:
            log.debug("relay leg %d: sendto %s failed: %s", leg_index, destination, exc)
            return False
        return True


def _udp_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    for option in (socket.SO_RCVBUF, socket.SO_SNDBUF):
        # A burst must wait in the kernel, not be lost there uncounted.
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, option, SOCKET_BUFFER_BYTES)
    return sock


def _enable_kernel_stamps(sock: socket.socket) -> bool:
    """Ask for kernel receive times; False where the platform has none."""
    if not (sys.platform.startswith("linux") and TIMESPEC.size == 16):
        return False
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    except OSError:
        return False
    return True


def _kernel_stamp_s(ancillary: list[tuple[int, int, bytes]]) -> float | None:
    """The SO_TIMESTAMPNS stamp of a datagram (CLOCK_REALTIME seconds), if any."""
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(data) >= TIMESPEC.size:
            sec, nsec = TIMESPEC.unpack_from(data)
            return float(sec + nsec * 1e-9)
    return None


class _ClockOffset:
    """``time.time() - time.monotonic()``, to put kernel stamps on the monotonic clock.

    Measured between two monotonic reads (the tightest of a few tries) and held constant
    for ``REFRESH_S``: re-measuring for every datagram would add the measurement's own
    noise (a thread switch between the two reads is milliseconds) and reorder datagrams.
    """

    REFRESH_S = 1.0

    def __init__(self) -> None:
        self.offset_s = self._measure()
        self._refresh_at_s = time.monotonic() + self.REFRESH_S

    def to_monotonic_s(self, realtime_s: float, now_s: float) -> float:
        if now_s >= self._refresh_at_s:
            self.offset_s = self._measure()
            self._refresh_at_s = now_s + self.REFRESH_S
        return realtime_s - self.offset_s

    @staticmethod
    def _measure(tries: int = 5) -> float:
        best_width_s, best_offset_s = math.inf, 0.0
        for _ in range(tries):
            before_s = time.monotonic()
            realtime_s = time.time()
            after_s = time.monotonic()
            if after_s - before_s < best_width_s:
                best_width_s = after_s - before_s
                best_offset_s = realtime_s - (before_s + after_s) / 2
        return best_offset_s


def _bind(sock: socket.socket, address: Address) -> None:
    try:
        sock.bind(address)
    except OSError as exc:
        raise OSError(
            exc.errno, f"cannot bind UDP {address[0]}:{address[1]}: {exc.strerror}"
        ) from None


def _resolve(host: str) -> str:
    """An IPv4 address for ``host`` (a name or a dotted quad)."""
    try:
        return socket.gethostbyname(host)
    except OSError as exc:
        raise OSError(f"cannot resolve host {host!r}: {exc}") from None


def _is_loopback(host: str) -> bool:
    return ipaddress.ip_address(host).is_loopback


def _sockname(sock: socket.socket) -> Address:
    host, port = sock.getsockname()
    return (host, port)


def _drain(sock: socket.socket) -> None:
    try:
        while sock.recv(4096):
            pass
    except (BlockingIOError, InterruptedError):
        pass
