"""The relay's schedule against a scripted clock: delays, jitter, rate limit, outages and
reordering to the microsecond, whatever the machine's load (the UDP engine around it is
tested in tests/integration/test_relay.py; its real-time slack is bench/bench_relay.py's)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from mission.relay.impairment import Impairment, Mode
from mission.relay.schedule import LinkSchedule
from tests.helpers.relay_counters import assert_balanced

INDEX = struct.Struct("<I")
UP = 0  # client-first: leg 0 (listen -> target) is the uplink


def _schedule(uplink: Impairment, seed: int = 1) -> LinkSchedule:
    schedule = LinkSchedule(Mode.CLIENT_FIRST, uplink, Impairment(), np.random.SeedSequence(seed))
    schedule.start(0.0)
    return schedule


def _fly(schedule: LinkSchedule, arrivals: list[float], size: int = 32) -> list[tuple[float, int]]:
    """Datagram i (its index in its first bytes) arrives on the uplink at arrivals[i]; the
    clock jumps from event to event. Returns (departure time, index) in sending order."""
    sent: list[tuple[float, int]] = []
    now_s = 0.0

    def send(leg_index: int, data: bytes) -> bool:
        assert leg_index == UP
        sent.append((now_s, INDEX.unpack_from(data)[0]))
        return True

    pending = 0
    while True:
        next_arrival_s = arrivals[pending] if pending < len(arrivals) else math.inf
        now_s = min(next_arrival_s, schedule.next_event_s())
        if now_s == math.inf:
            return sent
        while pending < len(arrivals) and arrivals[pending] <= now_s:
            data = INDEX.pack(pending) + bytes(size - INDEX.size)
            schedule.arrive(UP, data, arrivals[pending], peer_known=True)
            pending += 1
        schedule.deliver_due(now_s, send)


def test_that_each_datagram_waits_the_delay_plus_a_uniform_jitter_within_its_bounds() -> None:
    arrivals = [i * 1e-3 for i in range(2000)]
    schedule = _schedule(Impairment(delay_ms=20.0, jitter_ms=10.0))
    sent = _fly(schedule, arrivals)
    latency_ms = np.array([(t - arrivals[i]) * 1e3 for t, i in sent])
    assert len(sent) == 2000
    assert latency_ms.min() >= 10.0 - 1e-9 and latency_ms.max() <= 30.0 + 1e-9
    assert abs(float(np.median(latency_ms)) - 20.0) < 1.0
    # uniform on [-10, 10] ms: standard deviation 10 / sqrt(3)
    assert float(np.std(latency_ms)) == pytest.approx(10.0 / math.sqrt(3.0), rel=0.05)
    # jitter wider than the spacing reorders, and each late copy is counted
    order = [i for _, i in sent]
    late = sum(1 for k, i in enumerate(order) if i < max(order[: k + 1]))
    stats = schedule.stats()["uplink"]
    assert late == stats["reordered"] > 0
    assert stats["delayed"] == 2000
    assert_balanced(stats)
    # the same seed, the same delays
    again = _fly(_schedule(Impairment(delay_ms=20.0, jitter_ms=10.0)), arrivals)
    assert again == sent


def test_that_gaussian_jitter_has_the_configured_spread() -> None:
    arrivals = [i * 5e-3 for i in range(4000)]
    impairment = Impairment(delay_ms=20.0, jitter_ms=5.0, jitter_distribution="gaussian")
    sent = _fly(_schedule(impairment), arrivals)
    latency_ms = np.array([(t - arrivals[i]) * 1e3 for t, i in sent])
    assert abs(float(np.median(latency_ms)) - 20.0) < 0.5
    assert float(np.std(latency_ms)) == pytest.approx(5.0, rel=0.05)


def test_that_a_delay_never_goes_below_zero() -> None:
    arrivals = [i * 1e-3 for i in range(500)]
    sent = _fly(_schedule(Impairment(delay_ms=1.0, jitter_ms=5.0)), arrivals)
    assert all(t >= arrivals[i] for t, i in sent)


def test_that_the_rate_limit_spaces_a_burst_by_its_serialisation_time_and_drops_the_excess() -> (
    None
):
    # 100 bytes at 80 kbit/s = 10 ms each; a burst of 30 at once fills the 150 ms queue
    schedule = _schedule(Impairment(rate_kbit_s=80.0, queue_limit_ms=150.0))
    sent = _fly(schedule, [0.0] * 30, size=100)
    stats = schedule.stats()["uplink"]
    assert stats["forwarded"] == len(sent) in (15, 16)  # 1 + 150 ms / 10 ms, at the edge
    assert stats["dropped_rate"] == 30 - len(sent)
    assert np.allclose(np.diff([t for t, _ in sent]), 0.010, atol=1e-9)
    assert [i for _, i in sent] == list(range(len(sent)))
    assert_balanced(stats)


def test_that_an_outage_window_drops_what_arrives_inside_it_and_nothing_outside() -> None:
    arrivals = [i * 5e-3 for i in range(180)]  # 0 .. 0.895 s
    schedule = _schedule(Impairment(outages=((0.3, 0.3),)))
    sent = _fly(schedule, arrivals)
    delivered = {i for _, i in sent}
    inside = {i for i, t in enumerate(arrivals) if 0.3 <= t < 0.6}
    assert delivered == set(range(180)) - inside
    assert schedule.stats()["uplink"]["dropped_outage"] == len(inside) == 60


def test_that_an_outage_drops_the_copies_that_fall_due_inside_it() -> None:
    schedule = _schedule(Impairment(delay_ms=100.0))
    schedule.uplink.add_outage(0.05, 0.25)  # after they arrived, before they are due
    sent = _fly(schedule, [0.0] * 10)
    assert sent == []
    stats = schedule.stats()["uplink"]
    assert stats["dropped_outage"] == 10 and stats["queued"] == 0


@pytest.mark.parametrize("gap", [1, 3])
def test_that_a_held_back_datagram_leaves_behind_exactly_gap_later_ones(gap: int) -> None:
    arrivals = [i * 1e-3 for i in range(1000)]
    schedule = _schedule(Impairment(reorder=0.1, reorder_gap=gap, reorder_timeout_ms=1000.0))
    sent = _fly(schedule, arrivals)
    order = [i for _, i in sent]
    assert sorted(order) == list(range(1000))
    position = {index: k for k, index in enumerate(order)}
    passed_by = {i: sum(1 for j in order[: position[i]] if j > i) for i in order if position[i] > 0}
    held = [i for i, n in passed_by.items() if n]
    stats = schedule.stats()["uplink"]
    assert stats["reordered"] == len(held)
    assert 60 <= len(held) <= 140  # Binomial(1000, 0.1), a hold blocking the next one
    # away from the end (where the holds time out), each held one is passed by `gap` or
    # more (more when holds overlap)
    assert all(passed_by[i] >= gap for i in held if i < 1000 - 10 * gap)


def test_that_a_hold_times_out_when_no_later_datagram_comes() -> None:
    # one datagram, always held back, nothing after it: it leaves at the timeout
    schedule = _schedule(Impairment(reorder=1.0, reorder_timeout_ms=40.0))
    sent = _fly(schedule, [0.0])
    assert sent == [(pytest.approx(0.040), 0)]


def test_that_the_loss_pattern_of_a_seed_does_not_depend_on_timing_or_other_impairments() -> None:
    arrivals = [i * 1e-3 for i in range(2000)]
    plain = {i for _, i in _fly(_schedule(Impairment(loss=0.1), seed=7), arrivals)}
    paced = [i * 7e-3 for i in range(2000)]
    jittered = {
        i
        for _, i in _fly(
            _schedule(Impairment(loss=0.1, delay_ms=3.0, jitter_ms=2.0), seed=7), paced
        )
    }
    assert plain == jittered
    assert 133 <= 2000 - len(plain) <= 267  # Binomial(2000, 0.1) +- 5 sigma


def test_that_a_datagram_from_the_target_before_any_client_has_nowhere_to_go() -> None:
    schedule = _schedule(Impairment())
    schedule.arrive(1, b"early", 0.0, peer_known=False)
    stats = schedule.stats()["downlink"]
    assert stats["dropped_no_peer"] == 1 and stats["queued"] == 0
