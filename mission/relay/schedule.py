"""The relay's decisions and timing, free of sockets and clocks: what happens to each
datagram (outage, loss, corruption, duplication, rate limit, delay + jitter, reordering
hold-back) and when each copy leaves. Times are arguments (seconds on any one clock), so
the schedule is tested against a scripted clock; ``mission.relay.engine`` feeds it the
datagrams of two UDP sockets and ``time.monotonic()``.

Legs are numbered by socket, not by direction: leg 0 carries what arrives on the listen
socket (to the target), leg 1 what arrives from the target (back to the listen side's
peer). The mode says which of the two is the uplink.
"""

from __future__ import annotations

import heapq
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mission.relay.impairment import COUNTERS, Direction, DropReason, Impairment, Mode

# send(leg_index, data) -> whether the datagram went out
Send = Callable[[int, bytes], bool]


@dataclass
class _Held:
    """A datagram held back for reordering: its copies wait for ``remaining`` overtakers."""

    index: int
    arrival_s: float
    copies: list[tuple[float, bytes]]  # (due_s, data)
    remaining: int
    deadline_s: float


class Leg:
    """One direction's state: impairment, random streams, counters, rate queue, holds.

    Only the schedule's owner touches it, except ``outages`` (under ``lock``: another
    thread may cut the link)."""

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
        self.outages: list[tuple[float, float]] = []  # absolute (start_s, end_s)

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


class LinkSchedule:
    """Both directions of an impaired link: ``arrive`` takes a datagram, ``deliver_due``
    sends the copies whose time has come, ``next_event_s`` says when to look again.

    For a seed, the impairment decisions of the n-th datagram of a direction depend only
    on n (and, for which bytes are corrupted, on the lengths of the earlier corrupted
    datagrams), not on timing, the mode or the other direction."""

    def __init__(
        self,
        mode: Mode,
        uplink: Impairment,
        downlink: Impairment,
        seeds: np.random.SeedSequence,
    ) -> None:
        up_seeds, down_seeds = seeds.spawn(2)
        self.uplink = Leg(Direction.UPLINK, uplink, up_seeds)
        self.downlink = Leg(Direction.DOWNLINK, downlink, down_seeds)
        if mode is Mode.CLIENT_FIRST:
            self.legs = (self.uplink, self.downlink)
        else:
            self.legs = (self.downlink, self.uplink)
        self._heap: list[tuple[float, int, int, int, bytes]] = []  # due_s, seq, leg, index, data
        self._seq = 0

    def leg(self, direction: Direction | str) -> Leg:
        return self.uplink if Direction(direction) is Direction.UPLINK else self.downlink

    def start(self, t_s: float) -> None:
        """Place each direction's configured outage windows from ``t_s`` on."""
        for leg in self.legs:
            for start_s, duration_s in leg.impairment.outages:
                leg.add_outage(t_s + start_s, t_s + start_s + duration_s)

    def stats(self) -> dict[str, dict[str, int]]:
        return {leg.direction.value: dict(leg.counters) for leg in (self.uplink, self.downlink)}

    def next_event_s(self) -> float:
        """The earliest time something falls due (a copy, a hold's timeout); inf if none."""
        wake_at = self._heap[0][0] if self._heap else math.inf
        for leg in self.legs:
            for held in leg.held:
                wake_at = min(wake_at, held.deadline_s)
        return wake_at

    def arrive(self, leg_index: int, data: bytes, arrival_s: float, peer_known: bool) -> None:
        """A datagram reached the host on leg ``leg_index`` at ``arrival_s``; a datagram
        from the target before anyone sent to the listen side (``peer_known`` False) has
        nowhere to go."""
        leg = self.legs[leg_index]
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

        if leg_index == 1 and not peer_known:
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

    def deliver_due(self, now_s: float, send: Send) -> None:
        """Release the holds that timed out by ``now_s``, then hand every copy due by then
        to ``send``, in due order; a copy due inside an outage is dropped instead."""
        self._release_expired_holds(now_s)
        heap = self._heap
        while heap and heap[0][0] <= now_s:
            due_s, _, leg_index, index, data = heapq.heappop(heap)
            leg = self.legs[leg_index]
            count = leg.counters
            count["queued"] -= 1
            late_us = int((now_s - due_s) * 1e6)
            if late_us > count["late_max_us"]:
                count["late_max_us"] = late_us
            if leg.in_outage(due_s):  # the link as it is when the copy should leave
                count[f"dropped_{DropReason.OUTAGE}"] += 1
                continue
            if not send(leg_index, data):
                count[f"dropped_{DropReason.SEND_ERROR}"] += 1
                continue
            count["forwarded"] += 1
            count["bytes_forwarded"] += len(data)
            if index < leg.max_delivered_index:
                count["reordered"] += 1
            else:
                leg.max_delivered_index = index

    def _push(
        self, leg_index: int, index: int, arrival_s: float, due_s: float, data: bytes
    ) -> None:
        if due_s > arrival_s:
            self.legs[leg_index].counters["delayed"] += 1
        self._seq += 1
        heapq.heappush(self._heap, (due_s, self._seq, leg_index, index, data))

    def _overtake(self, leg_index: int, leg: Leg, due_s: float) -> None:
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

    def _release_expired_holds(self, now_s: float) -> None:
        for leg_index, leg in enumerate(self.legs):
            if leg.held and any(held.deadline_s <= now_s for held in leg.held):
                for held in leg.held:
                    if held.deadline_s <= now_s:
                        self._release(leg_index, held, not_before_s=now_s)
                leg.held = [held for held in leg.held if held.deadline_s > now_s]
