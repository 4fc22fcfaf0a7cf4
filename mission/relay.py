"""A link-impairment relay: a small UDP proxy that loses, delays, jitters, duplicates,
reorders and corrupts datagrams, and cuts the link for outage windows, separately for
each direction and reproducibly for a seed.

Directions are named after the vehicle link: **uplink** is offboard client -> vehicle,
**downlink** is vehicle -> offboard client. The relay has two sockets: the *listen*
socket (bound to ``listen``) and the *upstream* socket (an ephemeral port) that talks to
``target``. Datagrams arriving on the listen socket go to ``target`` from the upstream
socket; datagrams arriving on the upstream socket go back, from the listen socket, to the
last address the listen socket heard from (as MAVLink UDP endpoints answer). The mode
only says which of the two legs is the uplink:

- ``client-first``: the offboard client sends first, to ``listen``; ``target`` is the
  vehicle. Uplink = listen -> target.
- ``target-first``: the vehicle sends first (PX4 SITL sends telemetry to 14540 where the
  offboard process listens with ``udpin``); the vehicle is pointed at ``listen`` and
  ``target`` is the offboard process's listening port. Uplink = target -> listen.

One thread runs one ``select()`` loop with short timeouts over both sockets and a wake-up
socket; delayed datagrams wait in one heap of ``(due_s, seq, ...)``. No per-packet
threads or timers. See ``docs/relay.md``.

Times are ``time.monotonic()`` seconds; outage windows are relative to ``start()``.
"""

from __future__ import annotations

import argparse
import contextlib
import heapq
import ipaddress
import json
import logging
import math
import select
import signal
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from enum import StrEnum
from types import FrameType, TracebackType
from typing import Any, Literal

import numpy as np

from mission.schema import ConfigError
from offboard.validation import InvalidValue, require

__all__ = [
    "COUNTERS",
    "Direction",
    "DropReason",
    "Impairment",
    "Mode",
    "Relay",
    "add_relay_parser",
    "run_relay",
    "run_relay_command",
]

log = logging.getLogger(__name__)

Address = tuple[str, int]
JitterDistribution = Literal["uniform", "gaussian"]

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


class Mode(StrEnum):
    CLIENT_FIRST = "client-first"  # offboard client sends first to listen; target = vehicle
    TARGET_FIRST = "target-first"  # vehicle sends first to listen; target = offboard process


class Direction(StrEnum):
    UPLINK = "uplink"  # offboard client -> vehicle
    DOWNLINK = "downlink"  # vehicle -> offboard client


class DropReason(StrEnum):
    LOSS = "loss"  # random loss
    OUTAGE = "outage"  # arrived, or came due, inside an outage window
    RATE = "rate"  # would have waited longer than queue_limit_ms behind the rate limit
    NO_PEER = "no_peer"  # from the target before anyone sent to the listen socket
    SEND_ERROR = "send_error"  # sendto() failed (logged at debug level)


# Per-direction counters, in print order. A datagram is counted once when it arrives; a
# duplicate adds one copy. At any moment, for each direction:
#   received + duplicated == forwarded + sum(dropped_*) + queued
COUNTERS: tuple[str, ...] = (
    "received",
    "forwarded",
    *(f"dropped_{reason}" for reason in DropReason),
    "duplicated",
    "reordered",  # copies delivered after a datagram that arrived later than them
    "corrupted",
    "delayed",  # copies sent later than they arrived (delay, jitter, rate queue, hold-back)
    "queued",  # gauge: copies waiting in the scheduler or held back for reordering
    "late_max_us",  # gauge: the latest a copy has left after its due time (relay slack)
    "bytes_received",
    "bytes_forwarded",
)


@dataclass(frozen=True)
class Impairment:
    """What one direction of the link does to datagrams. The default is a perfect link.

    Applied in this order to each arriving datagram: outage, loss, corruption,
    duplication, rate limit, delay + jitter, reordering hold-back.

    - ``loss``: probability a datagram is dropped.
    - ``delay_ms`` + jitter: each datagram waits ``delay_ms + J`` (never below 0), J
      uniform in [-jitter_ms, +jitter_ms] or gaussian with standard deviation
      ``jitter_ms``. Like netem, jitter larger than the spacing of datagrams reorders
      them (counted in ``reordered``); a duplicate leaves with its original.
    - ``duplicate``: probability a datagram is sent twice.
    - ``reorder``: probability a datagram is held back until ``reorder_gap`` later
      datagrams of the same direction have been sent, or for ``reorder_timeout_ms`` if
      they do not come.
    - ``corrupt``: probability 1 .. ``corrupt_max_bytes`` distinct bytes of a datagram
      are XORed with a random non-zero mask (length unchanged; both copies of a
      duplicate carry the same damage).
    - ``outages``: ``(start_s, duration_s)`` windows from relay start in which the link is
      down: nothing that arrives is accepted and nothing that falls due is delivered.
    - ``rate_kbit_s``: serialisation at this rate (datagram payload bytes, no IP/UDP
      headers, like a serial radio); a datagram that would wait longer than
      ``queue_limit_ms`` behind the ones before it is dropped. None: unlimited.
    """

    loss: float = 0.0  # probability per datagram
    delay_ms: float = 0.0
    jitter_ms: float = 0.0  # half-width (uniform) or standard deviation (gaussian)
    jitter_distribution: JitterDistribution = "uniform"
    duplicate: float = 0.0  # probability per datagram
    reorder: float = 0.0  # probability per datagram
    reorder_gap: int = 1  # later datagrams that overtake a held-back one
    reorder_timeout_ms: float = 100.0
    corrupt: float = 0.0  # probability per datagram
    corrupt_max_bytes: int = 1
    outages: tuple[tuple[float, float], ...] = ()  # (start_s, duration_s) from start()
    rate_kbit_s: float | None = None
    queue_limit_ms: float = 1000.0

    def __post_init__(self) -> None:
        self._validate()

    def _validate(self) -> None:
        for name in ("loss", "duplicate", "reorder", "corrupt"):
            value = getattr(self, name)
            require(0.0 <= value <= 1.0, name, value, "a probability in [0, 1]")
        for name in ("delay_ms", "jitter_ms", "reorder_timeout_ms", "queue_limit_ms"):
            value = getattr(self, name)
            require(math.isfinite(value) and value >= 0.0, name, value, "a finite value >= 0 ms")
        require(
            self.jitter_distribution in ("uniform", "gaussian"),
            "jitter_distribution",
            self.jitter_distribution,
            "'uniform' or 'gaussian'",
        )
        require(self.reorder_gap >= 1, "reorder_gap", self.reorder_gap, "an integer >= 1")
        require(
            self.corrupt_max_bytes >= 1,
            "corrupt_max_bytes",
            self.corrupt_max_bytes,
            "an integer >= 1",
        )
        for start_s, duration_s in self.outages:
            require(
                math.isfinite(start_s)
                and start_s >= 0
                and math.isfinite(duration_s)
                and duration_s > 0,
                "outages",
                (start_s, duration_s),
                "(start_s >= 0, duration_s > 0)",
            )
        if self.rate_kbit_s is not None:
            require(
                math.isfinite(self.rate_kbit_s) and self.rate_kbit_s > 0,
                "rate_kbit_s",
                self.rate_kbit_s,
                "a rate > 0 kbit/s, or None for unlimited",
            )


# ---------------------------------------------------------------------------------------
# The relay
# ---------------------------------------------------------------------------------------


@dataclass
class _Held:
    """A datagram held back for reordering: its copies wait for ``remaining`` overtakers."""

    index: int
    arrival_s: float
    copies: list[tuple[float, bytes]]  # (due_s, data)
    remaining: int
    deadline_s: float


class _Leg:
    """One direction's state: impairment, random streams, counters, rate queue, holds.

    Only the relay thread touches it, except ``outages`` (under ``lock``)."""

    def __init__(self, direction: Direction, impairment: Impairment, seeds: np.random.SeedSequence):
        self.direction = direction
        self.impairment = impairment
        # One stream per impairment: the n-th datagram's loss draw is the same whether or
        # not jitter, duplication, ... are on, and whatever the timing was.
        loss, corrupt, duplicate, reorder, jitter = (
            np.random.default_rng(s) for s in seeds.spawn(5)
        )
        self.rng_loss = loss
        self.rng_corrupt = corrupt
        self.rng_duplicate = duplicate
        self.rng_reorder = reorder
        self.rng_jitter = jitter
        self.counters = dict.fromkeys(COUNTERS, 0)
        self.next_index = 0
        self.max_delivered_index = -1
        self.link_free_s = -math.inf  # rate limit: when the last copy has been serialised
        self.last_arrival_s = -math.inf
        self.held: list[_Held] = []
        self.lock = threading.Lock()
        self.outages: list[tuple[float, float]] = []  # absolute (start_s, end_s), monotonic

    def add_outage(self, start_s: float, end_s: float) -> None:
        with self.lock:
            self.outages.append((start_s, end_s))

    def in_outage(self, t_s: float) -> bool:
        with self.lock:
            return any(start <= t_s < end for start, end in self.outages)

    def jitter_s(self) -> float:
        imp = self.impairment
        if imp.jitter_distribution == "gaussian":
            return float(self.rng_jitter.normal(0.0, imp.jitter_ms)) * 1e-3
        return float(self.rng_jitter.uniform(-imp.jitter_ms, imp.jitter_ms)) * 1e-3

    def corrupted(self, data: bytes) -> bytes:
        rng = self.rng_corrupt
        count = int(rng.integers(1, self.impairment.corrupt_max_bytes + 1))
        count = min(count, len(data))
        positions = rng.choice(len(data), size=count, replace=False)
        masks = rng.integers(1, 256, size=count)  # non-zero: every chosen byte changes
        damaged = bytearray(data)
        for position, mask in zip(positions, masks, strict=True):
            damaged[int(position)] ^= int(mask)
        return bytes(damaged)

    def departure_s(self, size: int, t_s: float) -> float | None:
        """When a copy of ``size`` bytes arriving at ``t_s`` has left the rate limiter;
        None if it would queue longer than the limit."""
        rate = self.impairment.rate_kbit_s
        if rate is None:
            return t_s
        start_s = max(t_s, self.link_free_s)
        if start_s - t_s > self.impairment.queue_limit_ms * 1e-3:
            return None
        self.link_free_s = start_s + size * 8 / (rate * 1e3)
        return self.link_free_s


class Relay:
    """A UDP relay impairing each direction; runs in a background thread.

    ``Relay(target=("127.0.0.1", port), uplink=Impairment(loss=0.1), seed=1)`` then
    ``start()`` / ``stop()``, or ``with Relay(...) as relay:``. ``listen_address`` is
    the bound address (bind port 0 to let the OS choose). ``stats()`` returns
    ``{"uplink": {counter: int}, "downlink": {...}}`` (``COUNTERS``). IPv4 only.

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
    ) -> None:
        self.mode = Mode(mode)
        self.target: Address = (_resolve(target[0]), int(target[1]))
        self._listen_request: Address = (listen[0], int(listen[1]))
        seeds = np.random.SeedSequence(seed)
        self.seed = int(seeds.entropy)  # type: ignore[arg-type]  # the one to pass to reproduce
        up_seeds, down_seeds = seeds.spawn(2)
        self._uplink = _Leg(Direction.UPLINK, uplink or Impairment(), up_seeds)
        self._downlink = _Leg(Direction.DOWNLINK, downlink or Impairment(), down_seeds)
        # leg 0: listen socket -> target; leg 1: upstream socket -> last listen-side peer
        if self.mode is Mode.CLIENT_FIRST:
            self._legs = (self._uplink, self._downlink)
        else:
            self._legs = (self._downlink, self._uplink)
        self.peer: Address | None = None  # last address heard on the listen socket
        self.started_at: float | None = None  # time.monotonic() at start()
        self._listen_sock: socket.socket | None = None
        self._upstream_sock: socket.socket | None = None
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self._heap: list[tuple[float, int, int, int, bytes]] = []  # due_s, seq, leg, index, data
        self._seq = 0
        self._stop = threading.Event()
        self._counters_lock = threading.Lock()  # held by the relay thread for each pass
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._stopped_at: float | None = None
        self._listen_bound: Address | None = None
        self._upstream_bound: Address | None = None
        self._kernel_stamps = False
        self._clock = _ClockOffset()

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
        self._kernel_stamps = _enable_kernel_stamps(listen) and _enable_kernel_stamps(upstream)
        self._listen_bound = _sockname(listen)
        self._upstream_bound = _sockname(upstream)
        self.started_at = time.monotonic()
        for leg in self._legs:
            for start_s, duration_s in leg.impairment.outages:
                leg.add_outage(self.started_at + start_s, self.started_at + start_s + duration_s)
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
            self._stopped_at = time.monotonic()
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
        end = self._stopped_at if self._stopped_at is not None else time.monotonic()
        return end - self.started_at

    def impairment(self, direction: Direction | str) -> Impairment:
        return self._leg(direction).impairment

    def stats(self) -> dict[str, dict[str, int]]:
        """``{"uplink": {...}, "downlink": {...}}``, counters as in ``COUNTERS``."""
        with self._counters_lock:
            return {
                leg.direction.value: dict(leg.counters) for leg in (self._uplink, self._downlink)
            }

    def outage(self, duration_s: float, direction: Direction | str | None = None) -> None:
        """Cut the link now for ``duration_s`` in one direction, or both (None)."""
        if self.started_at is None:
            raise RuntimeError("outage() needs a started relay")
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ValueError(f"outage duration must be > 0 s, got {duration_s!r}")
        legs = (self._uplink, self._downlink) if direction is None else (self._leg(direction),)
        now = time.monotonic()
        for leg in legs:
            leg.add_outage(now, now + duration_s)
        self._wake()

    def _leg(self, direction: Direction | str) -> _Leg:
        return self._uplink if Direction(direction) is Direction.UPLINK else self._downlink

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
                    [listen, upstream, wake], [], [], self._timeout_s(time.monotonic())
                )
                if wake in readable:
                    _drain(wake)
                with self._counters_lock:  # stats() sees whole passes: the identity holds
                    if listen in readable:
                        self._receive(listen, 0)
                    if upstream in readable:
                        self._receive(upstream, 1)
                    now = time.monotonic()
                    self._release_expired_holds(now)
                    self._deliver_due(now)
        except BaseException as exc:  # kept for stop() to re-raise: no silent thread death
            log.exception("relay thread failed")
            self._error = exc

    def _timeout_s(self, now: float) -> float:
        wake_at = now + POLL_S
        if self._heap:
            wake_at = min(wake_at, self._heap[0][0])
        for leg in self._legs:
            for held in leg.held:
                wake_at = min(wake_at, held.deadline_s)
        return max(0.0, wake_at - now)

    def _receive(self, sock: socket.socket, leg_index: int) -> None:
        leg = self._legs[leg_index]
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
            arrival_s = self._arrival_s(leg, ancillary, time.monotonic())
            if leg_index == 0:
                self.peer = (address[0], address[1])
            self._ingest(leg_index, leg, data, arrival_s)

    def _arrival_s(self, leg: _Leg, ancillary: list[tuple[int, int, bytes]], now_s: float) -> float:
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

    def _ingest(self, leg_index: int, leg: _Leg, data: bytes, arrival_s: float) -> None:
        imp = leg.impairment
        count = leg.counters
        count["received"] += 1
        count["bytes_received"] += len(data)
        index = leg.next_index
        leg.next_index += 1
        # Every stream is drawn for every datagram, before any decision, so that what
        # happens to datagram n does not depend on what happened to the ones before it.
        lost = leg.rng_loss.random() < imp.loss
        damage = leg.rng_corrupt.random() < imp.corrupt and len(data) > 0
        doubled = leg.rng_duplicate.random() < imp.duplicate
        held_back = leg.rng_reorder.random() < imp.reorder
        jitter_s = leg.jitter_s()
        if damage:
            data = leg.corrupted(data)

        if leg_index == 1 and self.peer is None:
            count[f"dropped_{DropReason.NO_PEER}"] += 1
            return
        if leg.in_outage(arrival_s):
            count[f"dropped_{DropReason.OUTAGE}"] += 1
            return
        if lost:
            count[f"dropped_{DropReason.LOSS}"] += 1
            return
        if doubled:
            count["duplicated"] += 1
        delay_s = max(0.0, imp.delay_ms * 1e-3 + jitter_s)
        copies: list[tuple[float, bytes]] = []
        for _ in range(2 if doubled else 1):
            departure_s = leg.departure_s(len(data), arrival_s)
            if departure_s is None:
                count[f"dropped_{DropReason.RATE}"] += 1
            else:
                copies.append((departure_s + delay_s, data))
        if not copies:
            return
        if damage:
            count["corrupted"] += 1
        count["queued"] += len(copies)
        if held_back:
            deadline_s = arrival_s + imp.reorder_timeout_ms * 1e-3
            leg.held.append(_Held(index, arrival_s, copies, imp.reorder_gap, deadline_s))
            return
        for due_s, copy in copies:
            self._push(leg_index, index, arrival_s, due_s, copy)
        self._overtake(leg_index, leg, max(due for due, _ in copies))

    def _push(
        self, leg_index: int, index: int, arrival_s: float, due_s: float, data: bytes
    ) -> None:
        if due_s > arrival_s:
            self._legs[leg_index].counters["delayed"] += 1
        self._seq += 1
        heapq.heappush(self._heap, (due_s, self._seq, leg_index, index, data))

    def _overtake(self, leg_index: int, leg: _Leg, due_s: float) -> None:
        """A datagram due at ``due_s`` has passed the held-back ones: release those whose
        gap is now filled, behind it."""
        if not leg.held:
            return
        waiting: list[_Held] = []
        for held in leg.held:
            held.remaining -= 1
            if held.remaining > 0:
                waiting.append(held)
            else:
                self._release(leg_index, held, not_before_s=due_s)
        leg.held = waiting

    def _release(self, leg_index: int, held: _Held, not_before_s: float) -> None:
        # Equal due times leave in push order (seq), so "not before" means "after".
        for due_s, data in held.copies:
            self._push(leg_index, held.index, held.arrival_s, max(due_s, not_before_s), data)

    def _release_expired_holds(self, now: float) -> None:
        for leg_index, leg in enumerate(self._legs):
            if leg.held and any(held.deadline_s <= now for held in leg.held):
                for held in leg.held:
                    if held.deadline_s <= now:
                        self._release(leg_index, held, not_before_s=now)
                leg.held = [held for held in leg.held if held.deadline_s > now]

    def _deliver_due(self, now: float) -> None:
        assert self._listen_sock is not None
        assert self._upstream_sock is not None
        heap = self._heap
        while heap and heap[0][0] <= now:
            due_s, _, leg_index, index, data = heapq.heappop(heap)
            leg = self._legs[leg_index]
            count = leg.counters
            count["queued"] -= 1
            late_us = int((time.monotonic() - due_s) * 1e6)
            if late_us > count["late_max_us"]:
                count["late_max_us"] = late_us
            if leg.in_outage(due_s):  # the link as it is when the copy should leave
                count[f"dropped_{DropReason.OUTAGE}"] += 1
                continue
            if leg_index == 0:
                sock, destination = self._upstream_sock, self.target
            else:
                sock, destination = self._listen_sock, self.peer  # type: ignore[assignment]
            try:
                sock.sendto(data, destination)
            except OSError as exc:
                log.debug("relay %s: sendto %s failed: %s", leg.direction, destination, exc)
                count[f"dropped_{DropReason.SEND_ERROR}"] += 1
                continue
            count["forwarded"] += 1
            count["bytes_forwarded"] += len(data)
            if index < leg.max_delivered_index:
                count["reordered"] += 1
            else:
                leg.max_delivered_index = index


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


# ---------------------------------------------------------------------------------------
# Running from the command line
# ---------------------------------------------------------------------------------------


def run_relay(
    relay: Relay,
    duration_s: float | None = None,
    stop: threading.Event | None = None,
    on_started: Callable[[Relay], None] | None = None,
) -> dict[str, dict[str, int]]:
    """Start ``relay``, run it until ``duration_s`` has passed or ``stop`` is set, stop it
    and return its final stats. ``on_started(relay)`` is called once it is bound."""
    stop = stop if stop is not None else threading.Event()
    with relay:
        if on_started is not None:
            on_started(relay)
        stop.wait(duration_s)
    return relay.stats()


def format_stats(relay: Relay, stats: dict[str, dict[str, int]]) -> str:
    """The stats as a table, with what is needed to reproduce the run."""
    lines = [
        f"relay {_address_text(relay.listen_address)} -> {_address_text(relay.target)} "
        f"({relay.mode}), {relay.uptime_s:.1f} s, seed {relay.seed}",
        f"{'counter':<20}{'uplink':>12}{'downlink':>12}",
    ]
    for name in COUNTERS:
        lines.append(f"{name:<20}{stats['uplink'][name]:>12}{stats['downlink'][name]:>12}")
    return "\n".join(lines)


@dataclass(frozen=True)
class _Option:
    field: str  # Impairment field
    flag: str  # --FLAG, --uplink-FLAG, --downlink-FLAG
    parse: Callable[[str], Any]
    metavar: str
    help: str


def _address(text: str) -> Address:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return (host, int(port))


def _window(text: str) -> tuple[float, float]:
    start, sep, duration = text.partition(":")
    try:
        if not sep:
            raise ValueError
        return (float(start), float(duration))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected START_S:DURATION_S, got {text!r}") from None


def _jitter_kind(text: str) -> str:
    if text not in ("uniform", "gaussian"):
        raise argparse.ArgumentTypeError(f"expected uniform or gaussian, got {text!r}")
    return text


_OPTIONS: tuple[_Option, ...] = (
    _Option("loss", "loss", float, "P", "probability a datagram is lost"),
    _Option("delay_ms", "delay-ms", float, "MS", "fixed delay"),
    _Option("jitter_ms", "jitter-ms", float, "MS", "jitter: uniform half-width or gaussian sigma"),
    _Option(
        "jitter_distribution",
        "jitter-dist",
        _jitter_kind,
        "uniform|gaussian",
        "jitter law (uniform)",
    ),
    _Option("duplicate", "duplicate", float, "P", "probability a datagram is sent twice"),
    _Option(
        "reorder", "reorder", float, "P", "probability a datagram is held back behind later ones"
    ),
    _Option("reorder_gap", "reorder-gap", int, "N", "later datagrams that pass a held one (1)"),
    _Option("reorder_timeout_ms", "reorder-timeout-ms", float, "MS", "longest hold-back (100)"),
    _Option("corrupt", "corrupt", float, "P", "probability a datagram has bytes flipped"),
    _Option("corrupt_max_bytes", "corrupt-bytes", int, "K", "flip 1..K bytes (1)"),
    _Option(
        "outages",
        "outage",
        _window,
        "START:DURATION",
        "link down from START s for DURATION s (repeatable)",
    ),
    _Option("rate_kbit_s", "rate-kbit-s", float, "KBIT", "rate limit, payload kbit/s (none)"),
    _Option("queue_limit_ms", "queue-ms", float, "MS", "longest wait behind the rate limit (1000)"),
)


DESCRIPTION = (
    "Relay UDP between --listen and --target, impairing each direction "
    "(uplink = offboard client -> vehicle, downlink = vehicle -> client). client-first: "
    "the offboard client sends to --listen and --target is the vehicle. target-first: "
    "the vehicle sends to --listen (as PX4 SITL sends to 14540) and --target is the "
    "offboard process's udpin port. Options apply to both directions; --uplink-X and "
    "--downlink-X override them for one. The stats are printed at exit, SIGINT or "
    "SIGTERM. See docs/relay.md."
)


def add_relay_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``flmpc relay``."""
    relay = subparsers.add_parser(
        "relay",
        help="a UDP relay that impairs the link (loss, delay, jitter, outages, ...)",
        description=DESCRIPTION,
    )
    configure_relay_arguments(relay)
    relay.set_defaults(handler=run_relay_command)


def configure_relay_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--listen",
        type=_address,
        required=True,
        metavar="HOST:PORT",
        help="where the relay binds: the side that sends first sends here (port 0: any)",
    )
    parser.add_argument(
        "--target",
        type=_address,
        required=True,
        metavar="HOST:PORT",
        help="where the relay forwards what arrives on --listen",
    )
    parser.add_argument(
        "--mode",
        choices=[mode.value for mode in Mode],
        default=Mode.CLIENT_FIRST.value,
        help="who sends first: the client (default) or the vehicle",
    )
    parser.add_argument("--seed", type=int, metavar="N", help="seed (default: random, printed)")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    parser.add_argument("--json", action="store_true", help="print the stats as JSON")
    parser.add_argument(
        "--outage-on-signal",
        type=float,
        metavar="S",
        help="on SIGUSR1, cut the link both ways for S seconds from then (kill -USR1 PID): "
        "an outage at a moment of the flight chosen from outside",
    )
    for prefix, title in (
        ("", "impairments (both directions)"),
        ("uplink-", "uplink only (client -> vehicle), overriding the above"),
        ("downlink-", "downlink only (vehicle -> client), overriding the above"),
    ):
        group = parser.add_argument_group(
            title,
            f"--{prefix}FLAG for each flag above, e.g. --{prefix}loss 0.2" if prefix else None,
        )
        for option in _OPTIONS:
            repeated = option.field == "outages"
            group.add_argument(
                f"--{prefix}{option.flag}",
                dest=_dest(prefix, option),
                type=option.parse,
                metavar=option.metavar,
                action="append" if repeated else "store",
                default=None,
                help=option.help if not prefix else argparse.SUPPRESS,
            )


def _dest(prefix: str, option: _Option) -> str:
    return prefix.replace("-", "_") + option.field


def _impairment_from_args(args: argparse.Namespace, prefix: str) -> Impairment:
    values: dict[str, Any] = {}
    flags: dict[str, str] = {}
    for option in _OPTIONS:
        for source in (prefix, ""):  # the direction's own value wins
            value = getattr(args, _dest(source, option), None)
            if value is not None:
                values[option.field] = tuple(value) if option.field == "outages" else value
                flags[option.field] = f"--{source}{option.flag}"
                break
    try:
        return Impairment(**values)
    except InvalidValue as exc:
        raise ConfigError(flags.get(exc.key, exc.key), exc.value, exc.expected) from None


def relay_from_args(args: argparse.Namespace) -> Relay:
    return Relay(
        listen=args.listen,
        target=args.target,
        mode=args.mode,
        uplink=_impairment_from_args(args, "uplink-"),
        downlink=_impairment_from_args(args, "downlink-"),
        seed=args.seed,
    )


def run_relay_command(args: argparse.Namespace) -> int:
    """``flmpc relay``: run until --duration, SIGINT or SIGTERM; print the stats."""
    for flag, value in (
        ("--duration", args.duration),
        ("--outage-on-signal", args.outage_on_signal),
    ):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise ConfigError(flag, value, "a duration > 0 s")
    relay = relay_from_args(args)
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    def on_outage_signal(signum: int, frame: FrameType | None) -> None:
        if relay.started_at is None:
            return  # not bound yet: nothing to cut
        relay.outage(args.outage_on_signal)
        print(f"relay: SIGUSR1 at {relay.uptime_s:.3f} s, link cut both ways for "
              f"{args.outage_on_signal:g} s", file=sys.stderr, flush=True)  # fmt: skip

    handlers: dict[signal.Signals, Callable[[int, FrameType | None], None]] = {
        signal.SIGINT: on_signal,
        signal.SIGTERM: on_signal,
    }
    if args.outage_on_signal is not None:
        handlers[signal.SIGUSR1] = on_outage_signal
    previous: dict[signal.Signals, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for sig, handler in handlers.items():
            previous[sig] = signal.signal(sig, handler)
    try:
        stats = run_relay(relay, args.duration, stop, on_started=_announce)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if args.json:
        summary = {
            "listen": _address_text(relay.listen_address),
            "target": _address_text(relay.target),
            "mode": relay.mode.value,
            "seed": relay.seed,
            "uptime_s": round(relay.uptime_s, 3),
            **stats,
        }
        print(json.dumps(summary, indent=2))
    else:
        print(format_stats(relay, stats))
    return 0


def _announce(relay: Relay) -> None:
    up, down = relay.impairment(Direction.UPLINK), relay.impairment(Direction.DOWNLINK)
    print(
        f"relay: {_address_text(relay.listen_address)} <-> {_address_text(relay.target)} "
        f"from {_address_text(relay.upstream_address)} ({relay.mode}), seed {relay.seed}, "
        f"arrival times from the {'kernel' if relay.kernel_timestamps else 'relay thread'}\n"
        f"  uplink:   {_describe(up)}\n  downlink: {_describe(down)}",
        file=sys.stderr,
        flush=True,
    )


def _describe(imp: Impairment) -> str:
    default = Impairment()
    changed = [
        f"{f.name}={getattr(imp, f.name)!r}"
        for f in fields(imp)
        if getattr(imp, f.name) != getattr(default, f.name)
    ]
    return ", ".join(changed) if changed else "transparent"


def _address_text(address: Address) -> str:
    return f"{address[0]}:{address[1]}"


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m mission.relay ARGS``: the same as ``flmpc relay ARGS``."""
    parser = argparse.ArgumentParser(prog="python -m mission.relay", description=DESCRIPTION)
    configure_relay_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run_relay_command(args)
    except (ConfigError, OSError, ValueError) as exc:
        print(f"relay: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
