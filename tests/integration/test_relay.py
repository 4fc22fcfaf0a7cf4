"""The link-impairment relay over loopback UDP: transparency, each impairment measured at
the far end against the relay's counters, reproducibility for a seed, prompt stop, CLI.

Every socket binds port 0; every wait is bounded (a few seconds at most)."""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as ml

from mission.relay import (
    COUNTERS,
    Direction,
    Impairment,
    Mode,
    Relay,
    add_relay_parser,
    relay_from_args,
    run_relay_command,
)
from mission.relay.engine import SO_TIMESTAMPNS, TIMESPEC
from mission.schema import ConfigError
from tests.helpers.ports import free_udp_ports
from tests.helpers.relay_counters import assert_balanced
from tests.helpers.scripted_clock import Clock
from tests.helpers.udp_table import udp_socket_row

pytestmark = pytest.mark.integration

LOOPBACK = "127.0.0.1"
STAMP = struct.Struct("<Id")  # (index, send time: time.monotonic() s)
CHUNK = 50  # datagrams sent before waiting for the relay: no burst overflows a kernel buffer
WAIT_S = 3.0
T = TypeVar("T")


def _socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((LOOPBACK, 0))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
    sock.settimeout(0.05)
    return sock


def _expect(sock: socket.socket, size: int) -> tuple[bytes, Any]:
    """``recvfrom`` for a datagram that must come through (the first through a relay just
    started, the first from a new client): the relay's thread or process may wait far
    longer than the sockets' 50 ms for a core on a loaded 2-core machine."""
    before = sock.gettimeout()
    sock.settimeout(5.0)
    try:
        return sock.recvfrom(size)
    finally:
        sock.settimeout(before)


@dataclass
class Ends:
    """The two endpoints around a relay: ``client`` (offboard side) and ``vehicle``."""

    relay: Relay
    client: socket.socket
    vehicle: socket.socket

    def send_uplink(self, data: bytes) -> None:
        if self.relay.mode is Mode.CLIENT_FIRST:
            self.client.sendto(data, self.relay.listen_address)
        else:  # the offboard process answers the address the vehicle's datagrams come from
            self.client.sendto(data, self.relay.upstream_address)

    def send_downlink(self, data: bytes) -> None:
        if self.relay.mode is Mode.CLIENT_FIRST:
            self.vehicle.sendto(data, self.relay.upstream_address)
        else:
            self.vehicle.sendto(data, self.relay.listen_address)

    def receiver(self, direction: Direction) -> socket.socket:
        return self.vehicle if direction is Direction.UPLINK else self.client

    def sender(self, direction: Direction) -> Callable[[bytes], None]:
        return self.send_uplink if direction is Direction.UPLINK else self.send_downlink


@contextmanager
def relay_between(
    mode: Mode = Mode.CLIENT_FIRST,
    uplink: Impairment | None = None,
    downlink: Impairment | None = None,
    seed: int | None = 1,
    clock: Clock | None = None,
) -> Iterator[Ends]:
    """A started relay between two loopback sockets. In client-first mode the vehicle is
    the target; in target-first mode the offboard client is, as with PX4 SITL."""
    client, vehicle = _socket(), _socket()
    target = vehicle if mode is Mode.CLIENT_FIRST else client
    relay = Relay(
        target=target.getsockname(),
        mode=mode,
        uplink=uplink,
        downlink=downlink,
        seed=seed,
        clock=clock,
    )
    try:
        with relay:
            yield Ends(relay, client, vehicle)
    finally:
        client.close()
        vehicle.close()


def wait_until(condition: Callable[[], bool], timeout_s: float = WAIT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError("timed out waiting for the relay")
        time.sleep(0.001)


def drain(sock: socket.socket) -> list[bytes]:
    got: list[bytes] = []
    sock.setblocking(False)
    try:
        while True:
            got.append(sock.recv(65535))
    except BlockingIOError:
        pass
    finally:
        sock.settimeout(0.05)
    return got


def pump(
    ends: Ends, direction: Direction, payloads: Sequence[bytes], chunk: int = CHUNK
) -> list[bytes]:
    """Send ``payloads`` in one direction, paced by the relay's ``received`` counter, and
    return what arrived at the far end once the relay has nothing left queued."""
    send, receiver = ends.sender(direction), ends.receiver(direction)
    start = ends.relay.stats()[direction]["received"]
    got: list[bytes] = []
    for first in range(0, len(payloads), chunk):
        batch = payloads[first : first + chunk]
        for data in batch:
            send(data)
        done = start + first + len(batch)
        wait_until(lambda done=done: ends.relay.stats()[direction]["received"] >= done)
        got += drain(receiver)
    wait_until(lambda: ends.relay.stats()[direction]["queued"] == 0)
    time.sleep(0.01)
    return got + drain(receiver)


def stamped(count: int) -> list[bytes]:
    return [STAMP.pack(i, 0.0) + bytes(24) for i in range(count)]


def index_of(data: bytes) -> int:
    return STAMP.unpack_from(data)[0]


@dataclass
class Recorder:
    """Receives on a socket in a thread, time-stamping each datagram on arrival."""

    sock: socket.socket
    arrivals: list[tuple[float, bytes]] = field(default_factory=list)
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None

    def __enter__(self) -> Recorder:
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        assert self._thread is not None
        self._thread.join(1.0)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                continue
            self.arrivals.append((time.monotonic(), data))


# ---------------------------------------------------------------------------------------
# Transparency and topology
# ---------------------------------------------------------------------------------------


def _assorted_payloads(seed: int) -> list[bytes]:
    rng = np.random.default_rng(seed)
    sizes = [0, 1, 17, 280, 1472, 1473, 8192, 65507, *rng.integers(1, 300, size=150)]
    return [rng.bytes(int(n)) for n in sizes]


@pytest.mark.parametrize("mode", list(Mode))
def test_that_an_unimpaired_relay_is_transparent_both_ways(mode):
    with relay_between(mode) as ends:
        if mode is Mode.TARGET_FIRST:  # the vehicle speaks first: the relay learns its address
            assert pump(ends, Direction.DOWNLINK, [b"heartbeat"]) == [b"heartbeat"]
        up, down = _assorted_payloads(1), _assorted_payloads(2)
        assert pump(ends, Direction.UPLINK, up, chunk=10) == up
        assert pump(ends, Direction.DOWNLINK, down, chunk=10) == down
        stats = ends.relay.stats()
    for direction in Direction:
        s = stats[direction]
        assert s["forwarded"] == s["received"]
        assert s["bytes_forwarded"] == s["bytes_received"]
        assert sum(s[name] for name in COUNTERS if name.startswith("dropped_")) == 0
        assert s["delayed"] == s["reordered"] == s["duplicated"] == s["corrupted"] == 0


def test_that_replies_go_to_the_last_client_address_seen():
    with relay_between() as ends:
        ends.client.sendto(b"ping", ends.relay.listen_address)
        data, relay_side = _expect(ends.vehicle, 100)
        assert (data, relay_side) == (b"ping", ends.relay.upstream_address)
        other = _socket()  # a client restarting on a new port
        try:
            other.sendto(b"ping2", ends.relay.listen_address)
            assert _expect(ends.vehicle, 100)[0] == b"ping2"
            ends.vehicle.sendto(b"pong", relay_side)
            data, source = _expect(other, 100)
            assert (data, source) == (b"pong", ends.relay.listen_address)
            assert drain(ends.client) == []
        finally:
            other.close()


def test_that_target_first_mode_applies_the_uplink_impairment_to_the_offboard_replies():
    with relay_between(Mode.TARGET_FIRST, uplink=Impairment(loss=1.0)) as ends:
        telemetry = pump(ends, Direction.DOWNLINK, stamped(50))
        setpoints = pump(ends, Direction.UPLINK, stamped(50))
        stats = ends.relay.stats()
    assert len(telemetry) == 50 and setpoints == []
    assert stats["uplink"]["dropped_loss"] == 50
    assert stats["downlink"]["forwarded"] == 50


def test_that_datagrams_from_the_target_before_any_client_are_counted_and_dropped():
    with relay_between() as ends:
        ends.vehicle.sendto(b"early", ends.relay.upstream_address)
        wait_until(lambda: ends.relay.stats()["downlink"]["received"] == 1)
        assert ends.relay.stats()["downlink"]["dropped_no_peer"] == 1


# ---------------------------------------------------------------------------------------
# Loss
# ---------------------------------------------------------------------------------------


def _delivered_indices(impairment: Impairment, seed: int, chunk: int) -> tuple[set[int], dict]:
    with relay_between(uplink=impairment, seed=seed) as ends:
        got = pump(ends, Direction.UPLINK, stamped(2000), chunk=chunk)
        down = pump(ends, Direction.DOWNLINK, stamped(200))
        stats = ends.relay.stats()
    assert len(down) == 200  # the downlink is not impaired
    indices = [index_of(d) for d in got]
    assert len(indices) == len(set(indices)) == stats["uplink"]["forwarded"]
    assert_balanced(stats["uplink"])
    return set(indices), stats


def test_that_ten_percent_loss_is_binomial_and_reproducible_for_a_seed():
    first, stats = _delivered_indices(Impairment(loss=0.1), seed=7, chunk=50)
    lost = 2000 - len(first)
    # Binomial(2000, 0.1): mean 200, sigma 13.4; 5 sigma either side
    assert 133 <= lost <= 267
    assert stats["uplink"]["dropped_loss"] == lost
    # Same seed, other pacing and jitter on as well: the same datagrams are lost.
    again, _ = _delivered_indices(
        Impairment(loss=0.1, delay_ms=1.0, jitter_ms=1.0), seed=7, chunk=200
    )
    assert again == first
    other, _ = _delivered_indices(Impairment(loss=0.1), seed=8, chunk=50)
    assert other != first
    print(f"\nloss 0.1 over 2000 datagrams, seed 7: {lost} lost ({lost / 20:.1f} %)")


# ---------------------------------------------------------------------------------------
# Delay and jitter
# ---------------------------------------------------------------------------------------


def _latencies_ms(ends: Ends, direction: Direction, count: int, spacing_s: float) -> np.ndarray:
    send = ends.sender(direction)
    with Recorder(ends.receiver(direction)) as recorder:
        for i in range(count):
            send(STAMP.pack(i, time.monotonic()))
            time.sleep(spacing_s)
        wait_until(lambda: len(recorder.arrivals) >= count)
    return np.array([(t - STAMP.unpack_from(d)[1]) * 1e3 for t, d in recorder.arrivals])


def test_that_a_delayed_datagram_never_reaches_the_far_end_early():
    """Over real sockets: however busy the machine, never before its delay less the
    jitter (the distribution itself is tests/mission/test_relay_schedule.py's, the slack
    a loaded machine adds bench/bench_relay.py's)."""
    with relay_between(uplink=Impairment(delay_ms=20.0, jitter_ms=10.0)) as ends:
        up = _latencies_ms(ends, Direction.UPLINK, 300, 0.001)
        down = _latencies_ms(ends, Direction.DOWNLINK, 100, 0.001)
        stats = ends.relay.stats()
    assert len(up) == 300 and len(down) == 100
    assert up.min() >= 10.0
    assert stats["uplink"]["delayed"] == 300 and stats["downlink"]["delayed"] == 0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="kernel stamps: Linux")
def test_that_arrival_times_are_the_kernel_s_when_the_relay_thread_is_late():
    """A datagram's arrival is its kernel receive stamp (put on the monotonic clock), not
    when the relay thread got to it: a stamp 1 s old gives an arrival 1 s ago."""
    relay = Relay(target=(LOOPBACK, 9))
    leg = relay._schedule.uplink
    now_s = time.monotonic()
    stamp_s = time.time() - 1.0
    sec = int(stamp_s)
    ancillary = [
        (socket.SOL_SOCKET, SO_TIMESTAMPNS, TIMESPEC.pack(sec, int((stamp_s - sec) * 1e9)))
    ]
    arrival_s = relay._arrival_s(leg, ancillary, now_s)
    assert arrival_s == pytest.approx(now_s - 1.0, abs=0.05)
    # a stamp older than a kernel queue can be is a clock step: now
    ancient = [(socket.SOL_SOCKET, SO_TIMESTAMPNS, TIMESPEC.pack(sec - 60, 0))]
    assert relay._arrival_s(leg, ancient, now_s + 0.001) == now_s + 0.001
    # never earlier than the direction's previous arrival: an undelayed direction keeps order
    assert relay._arrival_s(leg, ancillary, now_s + 0.002) == now_s + 0.001
    assert relay._arrival_s(leg, [], now_s + 0.003) == now_s + 0.003


def test_that_a_datagram_held_up_by_a_busy_relay_thread_still_leaves_no_earlier_than_its_delay():
    with relay_between(uplink=Impairment(delay_ms=50.0)) as ends:
        # Stall the relay thread for 30 ms (it takes this lock for every pass) while a
        # datagram arrives
        with ends.relay._counters_lock:
            sent_s = time.monotonic()
            ends.send_uplink(b"x")
            time.sleep(0.030)
        ends.vehicle.settimeout(5.0)
        assert ends.vehicle.recv(10) == b"x"
        latency_ms = (time.monotonic() - sent_s) * 1e3
    assert latency_ms >= 50.0


def test_that_the_rate_limit_drops_what_would_wait_too_long_and_counts_it():
    # 100 bytes at 80 kbit/s = 10 ms each; a burst of 30 overfills the 150 ms queue
    impairment = Impairment(rate_kbit_s=80.0, queue_limit_ms=150.0)
    with relay_between(uplink=impairment) as ends, Recorder(ends.vehicle) as recorder:
        for i in range(30):
            ends.send_uplink(STAMP.pack(i, 0.0) + bytes(100 - STAMP.size))
        wait_until(lambda: ends.relay.stats()["uplink"]["received"] == 30)
        wait_until(lambda: ends.relay.stats()["uplink"]["queued"] == 0)
        wait_until(lambda: len(recorder.arrivals) == ends.relay.stats()["uplink"]["forwarded"])
        stats = ends.relay.stats()["uplink"]
    assert stats["forwarded"] >= 15  # at least what a burst at one instant gets through
    assert stats["dropped_rate"] == 30 - stats["forwarded"] > 0
    assert [index_of(d) for _, d in recorder.arrivals] == sorted(
        index_of(d) for _, d in recorder.arrivals
    )
    assert_balanced(stats)


# ---------------------------------------------------------------------------------------
# Duplication, reordering, corruption
# ---------------------------------------------------------------------------------------


def test_that_duplicates_arrive_as_counted():
    with relay_between(uplink=Impairment(duplicate=0.25)) as ends:
        got = pump(ends, Direction.UPLINK, stamped(1000))
        stats = ends.relay.stats()["uplink"]
    copies = Counter(index_of(d) for d in got)
    assert sorted(copies) == list(range(1000))
    assert set(copies.values()) <= {1, 2}
    twice = sum(1 for n in copies.values() if n == 2)
    assert twice == stats["duplicated"]
    assert 181 <= twice <= 319  # Binomial(1000, 0.25): 250 +- 5 sigma
    assert len(got) == stats["forwarded"] == 1000 + twice
    assert_balanced(stats)


def _passers(order: list[int]) -> dict[int, int]:
    """For each datagram delivered late, how many later-sent ones were delivered before it."""
    seen: list[int] = []
    late: dict[int, int] = {}
    for index in order:
        overtakers = sum(1 for s in seen if s > index)
        if overtakers:
            late[index] = overtakers
        seen.append(index)
    return late


@pytest.mark.parametrize("gap", [1, 3])
def test_that_reordered_datagrams_arrive_behind_later_ones_as_counted(gap):
    count = 1000
    # a long hold-back timeout: only the last holds of the stream time out, even when a
    # busy machine pauses the sender between chunks
    impairment = Impairment(reorder=0.1, reorder_gap=gap, reorder_timeout_ms=1000.0)
    with relay_between(uplink=impairment) as ends:
        got = pump(ends, Direction.UPLINK, stamped(count))
        stats = ends.relay.stats()["uplink"]
    order = [index_of(d) for d in got]
    assert sorted(order) == list(range(count))  # nothing lost, nothing doubled
    late = _passers(order)
    assert len(late) == stats["reordered"]
    assert 50 <= stats["reordered"] <= 150  # ~ 0.1 x 1000, less the holds that time out
    # Each held datagram is passed by at least `gap` others (except those that time out
    # at the end of the stream, when no more datagrams come).
    assert all(n >= gap for index, n in late.items() if index < count - 20)
    assert_balanced(stats)


def test_that_corruption_changes_bytes_but_not_lengths():
    rng = np.random.default_rng(3)
    sent = [rng.bytes(int(n)) for n in rng.integers(1, 200, size=600)]
    with relay_between(uplink=Impairment(corrupt=0.3, corrupt_max_bytes=4)) as ends:
        got = pump(ends, Direction.UPLINK, sent)
        stats = ends.relay.stats()["uplink"]
    assert [len(d) for d in got] == [len(d) for d in sent]
    flipped = [
        sum(a != b for a, b in zip(x, y, strict=True)) for x, y in zip(sent, got, strict=True)
    ]
    damaged = [n for n in flipped if n]
    assert len(damaged) == stats["corrupted"]
    assert 124 <= len(damaged) <= 236  # Binomial(600, 0.3): 180 +- 5 sigma
    assert all(1 <= n <= 4 for n in damaged)
    assert max(damaged) == 4


# ---------------------------------------------------------------------------------------
# Outages
# ---------------------------------------------------------------------------------------


def _send_at(ends: Ends, clock: Clock, t_s: float, count: int = 5) -> dict[Direction, int]:
    """At relay time ``t_s`` (the scripted clock held there until the relay has read them),
    ``count`` datagrams each way; returns how many of them each far end got."""
    clock.t = t_s
    return {d: len(pump(ends, d, stamped(count))) for d in Direction}


def test_that_an_outage_window_drops_what_arrives_inside_it_and_nothing_outside():
    """Over real sockets, on the relay's scripted clock (the window's edges to the
    microsecond, on many arrival times, are tests/mission/test_relay_schedule.py's): the
    uplink loses what arrives in its window [0.3, 0.6) s, counted; the downlink none."""
    clock = Clock()
    with relay_between(uplink=Impairment(outages=((0.3, 0.3),)), clock=clock) as ends:
        ends.send_uplink(b"hello")  # so that the downlink has a peer from the start
        assert _expect(ends.vehicle, 100)[0] == b"hello"
        got = {t_s: _send_at(ends, clock, t_s) for t_s in (0.1, 0.299, 0.3, 0.45, 0.599, 0.6, 0.8)}
        stats = ends.relay.stats()
    inside = (0.3, 0.45, 0.599)
    assert {t: n[Direction.UPLINK] for t, n in got.items()} == {
        t: 0 if t in inside else 5 for t in got
    }
    assert all(n[Direction.DOWNLINK] == 5 for n in got.values())  # the downlink stays up
    assert stats["uplink"]["dropped_outage"] == 5 * len(inside)
    assert stats["downlink"]["dropped_outage"] == 0


def test_that_outage_cuts_both_directions_from_now():
    clock = Clock()
    with relay_between(clock=clock) as ends:
        ends.send_uplink(b"hello")
        assert _expect(ends.vehicle, 100)[0] == b"hello"
        before = _send_at(ends, clock, 0.1)
        clock.t = 0.2
        ends.relay.outage(0.2)  # [0.2, 0.4) both ways: from now, not from the start
        during = [_send_at(ends, clock, t_s) for t_s in (0.2, 0.399)]
        after = _send_at(ends, clock, 0.4)
        stats = ends.relay.stats()
    for direction in Direction:
        assert before[direction] == after[direction] == 5
        assert [n[direction] for n in during] == [0, 0]
        assert stats[direction]["dropped_outage"] == 10


def test_that_an_outage_also_drops_what_would_be_delivered_during_it():
    clock = Clock()
    with relay_between(uplink=Impairment(delay_ms=100.0), clock=clock) as ends:
        for data in stamped(10):
            ends.send_uplink(data)  # due at 0.1 s
        wait_until(lambda: ends.relay.stats()["uplink"]["queued"] == 10)
        clock.t = 0.05
        ends.relay.outage(0.2, Direction.UPLINK)  # [0.05, 0.25): they fall due inside it
        clock.t = 0.1
        wait_until(lambda: ends.relay.stats()["uplink"]["queued"] == 0)
        got = drain(ends.vehicle)
        stats = ends.relay.stats()["uplink"]
    assert got == []
    assert stats["dropped_outage"] == 10


# ---------------------------------------------------------------------------------------
# With the SITL vehicle
# ---------------------------------------------------------------------------------------


def test_that_the_sitl_vehicle_and_an_offboard_peer_talk_through_a_target_first_relay(
    start_sitl, peers
):
    """As with PX4 SITL: the vehicle sends first, to the relay; the offboard side listens
    (udpin) on the relay's target port and answers the relay, which answers the vehicle."""
    (offboard_port,) = free_udp_ports(1)
    relay = Relay(
        target=(LOOPBACK, offboard_port),
        mode=Mode.TARGET_FIRST,
        uplink=Impairment(delay_ms=30.0),
        downlink=Impairment(loss=0.2),
        seed=2,
    )
    with relay:
        sitl = start_sitl("--no-gcs", "--api-port", str(relay.listen_address[1]))
        offboard = peers(offboard_port)  # has heard a HEARTBEAT through the relay
        sent_s = time.monotonic()
        # 20 % downlink loss drops the ACK one time in five: resent as a client would
        ack = offboard.command_until_acked(
            ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION
        )
        round_trip_s = time.monotonic() - sent_s
        stats = relay.stats()
    sitl.stop()
    assert ack.result == ml.MAV_RESULT_ACCEPTED
    assert round_trip_s >= 0.030  # the uplink delay is on the offboard -> vehicle leg
    assert relay.peer == (LOOPBACK, sitl.api_local_port)
    assert stats["uplink"]["forwarded"] >= 1 and stats["uplink"]["delayed"] >= 1
    down = stats["downlink"]
    assert down["received"] > 50 and down["dropped_loss"] > 0
    assert 0.1 < down["dropped_loss"] / down["received"] < 0.3


def test_that_an_offboard_client_reaches_the_sitl_vehicle_through_a_client_first_relay(
    start_sitl,
):
    """The client speaks first, to the relay, which forwards to the vehicle's API port;
    the vehicle answers the relay, which answers the client."""
    from pymavlink import mavutil

    sitl = start_sitl("--no-gcs")
    with Relay(
        target=(LOOPBACK, sitl.api_local_port), downlink=Impairment(delay_ms=20.0), seed=3
    ) as relay:
        conn = mavutil.mavlink_connection(
            f"udpout:{LOOPBACK}:{relay.listen_address[1]}", source_system=255, dialect="common"
        )
        try:
            conn.mav.heartbeat_send(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            heartbeat = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=5.0)
            conn.mav.command_long_send(
                1, 1, ml.MAV_CMD_REQUEST_MESSAGE, 0, ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                0, 0, 0, 0, 0, 0,
            )  # fmt: skip
            ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=5.0)
        finally:
            conn.close()
        stats = relay.stats()
    assert heartbeat is not None and heartbeat.get_srcSystem() == 1
    assert ack is not None and ack.result == ml.MAV_RESULT_ACCEPTED
    assert stats["uplink"]["forwarded"] == 2
    down = stats["downlink"]
    assert down["forwarded"] > 0 and down["delayed"] == down["forwarded"] + down["queued"]


# ---------------------------------------------------------------------------------------
# Lifecycle
# ---------------------------------------------------------------------------------------


def test_that_stop_returns_promptly_with_datagrams_queued_and_frees_the_port():
    with relay_between(uplink=Impairment(delay_ms=10_000.0)) as ends:
        for data in stamped(100):
            ends.send_uplink(data)
        wait_until(lambda: ends.relay.stats()["uplink"]["queued"] == 100)
        address = ends.relay.listen_address
        begin = time.monotonic()
        ends.relay.stop()
        took_s = time.monotonic() - begin
        assert not ends.relay.running
        ends.relay.stop()  # idempotent
    assert took_s < 5.0  # woken: not after the 10 s the queued datagrams wait
    rebound = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rebound.bind(address)
    rebound.close()
    print(f"\nstop() with 100 datagrams queued: {took_s * 1e3:.2f} ms")


def test_that_an_idle_relay_stops_promptly():
    relay = Relay(target=(LOOPBACK, 9)).start()
    relay.stop()  # raises if its thread is still alive after STOP_JOIN_S
    assert not relay.running
    with pytest.raises(RuntimeError):
        relay.start()


def test_that_bad_impairments_name_the_field():
    with pytest.raises(ValueError, match="loss"):
        Impairment(loss=1.5)
    with pytest.raises(ValueError, match="outages"):
        Impairment(outages=((1.0, 0.0),))


# ---------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="flmpc")
    add_relay_parser(parser.add_subparsers(dest="command", required=True))
    return parser.parse_args(["relay", *argv])


def test_that_per_direction_options_override_the_common_ones():
    args = _parse(
        ["--listen", "127.0.0.1:0", "--target", "localhost:14541", "--mode", "target-first",
         "--loss", "0.1", "--uplink-loss", "0.3", "--delay-ms", "5", "--downlink-jitter-ms", "2",
         "--outage", "1:2", "--outage", "5:0.5", "--downlink-outage", "3:1", "--seed", "4"]
    )  # fmt: skip
    relay = relay_from_args(args)
    up, down = relay.impairment("uplink"), relay.impairment("downlink")
    assert (up.loss, up.delay_ms, up.jitter_ms, up.outages) == (0.3, 5.0, 0.0, ((1, 2), (5, 0.5)))
    assert (down.loss, down.delay_ms, down.jitter_ms, down.outages) == (0.1, 5.0, 2.0, ((3, 1),))
    assert relay.mode is Mode.TARGET_FIRST and relay.target == ("127.0.0.1", 14541)
    assert relay.seed == 4


def test_that_a_bad_option_value_names_the_flag():
    args = _parse(["--listen", "127.0.0.1:0", "--target", "127.0.0.1:9", "--uplink-loss", "2"])
    with pytest.raises(ConfigError, match="--uplink-loss"):
        run_relay_command(args)


def test_that_the_command_runs_for_its_duration_and_prints_the_stats(capsys):
    args = _parse(
        ["--listen", "127.0.0.1:0", "--target", "127.0.0.1:9", "--duration", "0.2", "--json"]
    )
    begin = time.monotonic()
    assert run_relay_command(args) == 0
    assert time.monotonic() - begin >= 0.2  # it ran its duration (and then stopped)
    summary = json.loads(capsys.readouterr().out)
    assert set(summary["uplink"]) == set(COUNTERS)
    assert summary["mode"] == "client-first"


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_that_a_signal_stops_the_command_and_prints_the_stats(signum):
    target = _socket()
    try:
        process = subprocess.Popen(
            [sys.executable, "-m", "mission.relay", "--listen", "127.0.0.1:0",
             "--target", "{}:{}".format(*target.getsockname()), "--seed", "5"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )  # fmt: skip
        assert process.stderr is not None
        banner = process.stderr.readline()  # printed once the sockets are bound
        assert banner.startswith("relay: 127.0.0.1:")
        listen_port = int(banner.split()[1].rsplit(":", 1)[1])
        client = _socket()
        client.sendto(b"x", (LOOPBACK, listen_port))
        assert _expect(target, 10)[0] == b"x"
        client.close()
        process.send_signal(signum)
        out, _ = process.communicate(timeout=5)
    finally:
        target.close()
    assert process.returncode == 0
    assert "seed 5" in out
    forwarded = next(line for line in out.splitlines() if line.startswith("forwarded"))
    assert forwarded.split()[1:] == ["1", "0"]


def _unread_bytes(port: int) -> int | None:
    row = udp_socket_row(port)
    return None if row is None else row.rx_queue_bytes


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc/net/udp: Linux")
def test_that_sigusr1_cuts_the_link_for_the_outage_on_signal_duration():
    """``--outage-on-signal S``: SIGUSR1 cuts both ways from then; what arrives meanwhile
    is dropped and counted (the outage is 60 s so that no machine's load outlasts it)."""
    (target_port,) = free_udp_ports(1)
    target = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    target.bind((LOOPBACK, target_port))
    (listen_port,) = free_udp_ports(1)
    from tests.helpers.relay_process import RelayProcess

    client = _socket()
    try:
        with RelayProcess(listen_port, target_port, mode="client-first", outage_s=60.0) as relay:
            client.sendto(b"before", (LOOPBACK, listen_port))
            assert _expect(target, 10)[0] == b"before"
            relay.outage()
            assert relay.process.stderr is not None
            while "SIGUSR1 at" not in (line := relay.process.stderr.readline()):
                assert line, "the relay never reported the outage"
            for _ in range(3):
                client.sendto(b"during", (LOOPBACK, listen_port))
            # SIGINT once the relay's thread has read them (it counts each as it reads it)
            wait_until(lambda: _unread_bytes(listen_port) == 0, timeout_s=30.0)
        stats = relay.stats
    finally:
        client.close()
        target.close()
    assert relay.process.returncode == 0
    assert stats is not None
    assert stats["uplink"]["forwarded"] == 1
    assert stats["uplink"]["dropped_outage"] == 3


def test_that_a_non_positive_outage_on_signal_is_refused():
    args = _parse(["--listen", "127.0.0.1:0", "--target", "127.0.0.1:9", "--outage-on-signal", "0"])
    with pytest.raises(ConfigError, match="--outage-on-signal"):
        run_relay_command(args)
