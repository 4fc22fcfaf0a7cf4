"""Fuzzing the offboard side's receive path: the telemetry estimator without sockets, and
``MavLink.poll`` over a real loopback socket (the link's parser is pymavlink's
``mavutil`` UDP connection: only real datagrams exercise it) with mutated telemetry
frames, absurd field values and junk, from the vehicle's address and from a stranger's.

Properties:

- ``StateEstimator`` never yields a non-finite or implausible ``VehicleState`` and
  accounts for every sample (accepted, or exactly one rejection);
- ``MavLink.poll`` never raises, whatever arrives; no frame pymavlink accepts makes a
  decoder fail (``decode_error`` 0); every state it hands out is finite;
- whole frames from the vehicle are counted one each (``message`` or ``bad_data``).

The bugs the fuzzing found are pinned by the regression tests at the end.
"""

from __future__ import annotations

import math
import os
import select
import socket
from collections import Counter
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as ml

from offboard.link import Event, LinkEvent, MavLink, StateUpdate
from offboard.state import VehicleState
from offboard.telemetry import Limits, Rejection, StateEstimator
from tests.helpers import mavlink_frames

VEHICLE_SYSID = 1
TELEMETRY = (
    "ODOMETRY", "LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION", "HEARTBEAT",
    "COMMAND_ACK", "STATUSTEXT", "EXTENDED_SYS_STATE", "GLOBAL_POSITION_INT", "TIMESYNC",
)  # fmt: skip
TELEMETRY_IDS = tuple(getattr(ml, f"MAVLINK_MSG_ID_{name}") for name in TELEMETRY)
SPECIAL_FLOATS = (
    math.nan, math.inf, -math.inf, 1e38, -1e38, 3.4028235e38, 1e-45, 0.0, -0.0, 1.0, -1.0, 0.5,
    1e5, 100.0, 50.0,
)  # fmt: skip
FRAME_IDS = (0, 1, 8, 12, 20, 21, 255)
SETTINGS = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# ---------------------------------------------------------------------------------------
# Frames
# ---------------------------------------------------------------------------------------


def frame(
    msg_id: int, payload: bytes, *, sys: int = VEHICLE_SYSID, comp: int = 1, crc_extra: int = 0
) -> bytes:
    """A MAVLink 2 frame from the vehicle (by default) around ``payload``."""
    return mavlink_frames.frame(msg_id, payload, sys=sys, comp=comp, crc_extra=crc_extra)


def _ints(ctype: str) -> st.SearchStrategy[int]:
    bits = int("".join(c for c in ctype if c.isdigit()))
    lo, hi = (
        (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1) if ctype.startswith("int") else (0, 2**bits - 1)
    )
    return st.one_of(st.sampled_from((lo, hi, 0, 1)), st.integers(lo, hi))


def _value(ctype: str, length: int) -> st.SearchStrategy[Any]:
    if ctype == "char":
        return st.binary(max_size=max(1, length))
    if ctype in ("float", "double"):
        one: st.SearchStrategy[Any] = st.one_of(
            st.sampled_from(SPECIAL_FLOATS), st.floats(width=32 if ctype == "float" else 64)
        )
    else:
        one = _ints(ctype)
    return st.lists(one, min_size=length, max_size=length) if length else one


@st.composite
def telemetry_message(draw: st.DrawFn, msg_id: int) -> Any:
    """A telemetry message with every field drawn from extremes and anything else; frame
    ids from the interesting ones, quaternions sometimes unit."""
    cls = ml.mavlink_map[msg_id]
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    values = {
        name: draw(_value(ctype, lengths[name]))
        for name, ctype in zip(cls.fieldnames, cls.fieldtypes, strict=True)
    }
    for name in ("frame_id", "child_frame_id"):
        if name in values:
            values[name] = draw(st.one_of(st.sampled_from(FRAME_IDS), _ints("uint8_t")))
    if "q" in values and draw(st.booleans()):
        q = np.array(draw(st.lists(st.floats(-1, 1), min_size=4, max_size=4)))
        values["q"] = (
            list(q / np.linalg.norm(q)) if np.linalg.norm(q) > 1e-3 else [1.0, 0.0, 0.0, 0.0]
        )
    return cls(**values)


@st.composite
def raw_telemetry(draw: st.DrawFn, msg_id: int) -> Any:
    """A telemetry message decoded from arbitrary payload bytes (any bit pattern)."""
    return ml.MAVLink(None).decode(bytearray(frame(msg_id, draw(st.binary(max_size=255)))))


def packed(msg: Any, sys: int = VEHICLE_SYSID, comp: int = 1) -> bytes:
    return bytes(msg.pack(ml.MAVLink(None, srcSystem=sys, srcComponent=comp)))


telemetry = st.sampled_from(TELEMETRY_IDS).flatmap(
    lambda i: st.one_of(telemetry_message(i), raw_telemetry(i))
)
telemetry_frames = st.builds(
    packed, telemetry, sys=st.sampled_from([VEHICLE_SYSID, VEHICLE_SYSID, 2, 255])
)


# A valid telemetry frame mutated (as the SITL's fuzz test, less its incompat flags).
TELEMETRY_MUTATIONS = tuple(kind for kind in mavlink_frames.MUTATIONS if kind != "incompat")


def mutated() -> st.SearchStrategy[bytes]:
    return mavlink_frames.mutated(telemetry_frames, st.integers(0, 2**24 - 1), TELEMETRY_MUTATIONS)


def _assert_plausible(state: VehicleState, limits: Limits) -> None:
    assert state.is_finite(), state
    assert abs(float(np.linalg.norm(state.q_wxyz)) - 1.0) < 1e-9, state
    assert float(np.max(np.abs(state.pos_m))) <= limits.position_m, state
    assert float(np.linalg.norm(state.vel_m_s)) <= limits.speed_m_s, state
    assert float(np.max(np.abs(state.rates_rad_s))) <= limits.rate_rad_s, state


# ---------------------------------------------------------------------------------------
# The estimator, without sockets
# ---------------------------------------------------------------------------------------

plausible = st.floats(-20.0, 20.0)
floats = st.one_of(st.sampled_from(SPECIAL_FLOATS), st.floats(width=32), plausible)


def _mostly(usual: st.SearchStrategy[Any], rare: st.SearchStrategy[Any]) -> st.SearchStrategy[Any]:
    """``usual`` three times in four, ``rare`` otherwise."""
    return st.tuples(st.booleans(), st.booleans()).flatmap(lambda b: rare if all(b) else usual)


# a vector or quaternion is mostly plausible, sometimes absurd in any component,
# so that samples get accepted too
plausible3 = st.tuples(plausible, plausible, plausible)
vec3 = _mostly(plausible3, st.tuples(floats, floats, floats))
unit_quats = st.tuples(plausible, plausible, plausible, plausible).map(
    lambda q: (
        tuple(x / math.hypot(*q) for x in q) if math.hypot(*q) > 1e-3 else (1.0, 0.0, 0.0, 0.0)
    )
)
quats = _mostly(unit_quats, st.tuples(floats, floats, floats, floats))
frame_ids = _mostly(st.just(1), st.sampled_from(FRAME_IDS))
stamps_us = st.one_of(
    st.integers(0, 10**8),
    st.sampled_from((0, 1, 2**32 - 1, 2**63, 2**64 - 1)),
    st.integers(0, 2**64 - 1),
)
stamps_ms = st.one_of(
    st.integers(0, 10**5), st.sampled_from((0, 1, 2**32 - 1)), st.integers(0, 2**32 - 1)
)
sample = st.one_of(
    st.tuples(st.just("odometry"), stamps_us, frame_ids, frame_ids, vec3, vec3, quats, vec3),
    st.tuples(st.just("attitude_quaternion"), stamps_ms, quats, vec3),
    st.tuples(st.just("attitude"), stamps_ms, *([st.one_of(plausible, floats)] * 3), vec3),
    st.tuples(st.just("local_position_ned"), stamps_ms, vec3, vec3),
)


@settings(SETTINGS, max_examples=300)
@given(samples=st.lists(sample, min_size=1, max_size=30))
def test_that_the_estimator_never_yields_an_implausible_state_and_accounts_for_every_sample(
    samples: list[tuple],
) -> None:
    est = StateEstimator()
    for kind, *fields in samples:
        rejected, accepted = est.rejected, est.accepted
        out = getattr(est, f"on_{kind}")(*fields)
        if out is not None:
            event(f"{kind} accepted")
            _assert_plausible(out, est.limits)
            assert out is est.state
        if kind in ("odometry", "local_position_ned"):
            # a position sample is accepted, or rejected for exactly one reason
            assert (est.accepted - accepted, est.rejected - rejected) == (
                (1, 0) if out is not None else (0, 1)
            )
        else:
            # an attitude sample is kept for the next position, or rejected once
            assert est.accepted == accepted and est.rejected - rejected in (0, 1)
        if est.state is not None:
            _assert_plausible(est.state, est.limits)


# ---------------------------------------------------------------------------------------
# The link, over loopback
# ---------------------------------------------------------------------------------------


class Wire:
    """A ``MavLink`` listening on loopback (``udpin``), a socket playing the vehicle and
    one playing a stranger. ``pin()`` sends the vehicle's first heartbeat."""

    def __init__(self) -> None:
        self.link = MavLink("udpin://127.0.0.1:0", StateEstimator())
        self.port = self.link.local_port
        self.vehicle = self._socket()
        self.stranger = self._socket()

    @staticmethod
    def _socket() -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        return s

    def pin(self) -> None:
        self.send(packed(ml.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)))
        events = self.drain()
        assert self.link.target_system == VEHICLE_SYSID, events

    def send(self, datagram: bytes, *, stranger: bool = False) -> None:
        (self.stranger if stranger else self.vehicle).sendto(datagram, ("127.0.0.1", self.port))

    def drain(self) -> list[Event]:
        """Poll until the socket is empty and the parser has nothing complete left (after
        waiting up to 0.5 s for a first datagram: loopback delivers at once, but a loaded
        machine may not schedule it so)."""
        select.select([self.link.conn.fd], [], [], 0.5)
        events: list[Event] = []
        idle = 0
        while idle < 2:
            got = self.link.poll(0.0)
            events += got
            readable = select.select([self.link.conn.fd], [], [], 0.002)[0]
            idle = 0 if got or readable else idle + 1
        return events

    def received(self, sock: socket.socket) -> list[bytes]:
        out = []
        while True:
            try:
                out.append(sock.recv(65535))
            except BlockingIOError:
                return out

    def close(self) -> None:
        self.link.close()
        self.vehicle.close()
        self.stranger.close()


@pytest.fixture
def wire() -> Iterator[Wire]:
    w = Wire()
    w.pin()
    yield w
    w.close()


def _counts(link: MavLink) -> Counter[LinkEvent]:
    return Counter({k: v for k, v in link.counters.items() if v})


@pytest.mark.integration  # over loopback UDP
@SETTINGS
@given(datagrams=st.lists(st.one_of(mutated(), telemetry_frames), min_size=1, max_size=8))
def test_that_poll_never_raises_and_every_state_it_yields_is_plausible(
    datagrams: list[bytes],
) -> None:
    w = Wire()
    try:
        w.pin()
        events = []
        for datagram in datagrams:
            w.send(datagram)
            events += w.drain()
        for update in events:
            if isinstance(update, StateUpdate):
                _assert_plausible(update.state, w.link.estimator.limits)
        assert w.link.counters[LinkEvent.DECODE_ERROR] == 0
    finally:
        w.close()


@st.composite
def whole_frame(draw: st.DrawFn) -> tuple[bytes, dict[LinkEvent, int]]:
    """A frame from the vehicle that stays whole (no cut, no length change): counted as
    one message or one bad_data each, junk before it as one more bad_data."""
    good = bytearray(draw(telemetry_frames))
    kind = draw(st.sampled_from(("valid", "crc", "unknown_id", "incompat", "junk_before")))
    if kind == "valid":
        return bytes(good), {LinkEvent.MESSAGE: 1}
    if kind == "crc":
        good[-draw(st.integers(1, 2))] ^= draw(st.integers(1, 255))
        return bytes(good), {LinkEvent.BAD_DATA: 1}
    if kind == "unknown_id":
        msg_id = draw(st.integers(0, 2**24 - 1).filter(lambda i: i not in ml.mavlink_map))
        return frame(msg_id, bytes(good[10:-2]), sys=good[5]), {LinkEvent.MESSAGE: 1}
    if kind == "incompat":
        good[2] = 2 * draw(st.integers(1, 127))
        return bytes(good), {LinkEvent.BAD_DATA: 1}
    junk = draw(
        st.binary(min_size=1, max_size=40).map(
            lambda b: bytes(x for x in b if x not in (0xFD, 0xFE))
        )
    )
    assume(junk)
    return junk + bytes(good), {LinkEvent.BAD_DATA: 1, LinkEvent.MESSAGE: 1}


@pytest.mark.integration  # over loopback UDP
@SETTINGS
@given(frames=st.lists(whole_frame(), min_size=1, max_size=8))
def test_that_whole_frames_from_the_vehicle_are_counted_one_each(
    frames: list[tuple[bytes, dict[LinkEvent, int]]],
) -> None:
    w = Wire()
    try:
        w.pin()
        before = _counts(w.link)
        for datagram, _ in frames:
            w.send(datagram)
            w.drain()
        added = _counts(w.link) - before
        expected = Counter[LinkEvent]()
        for _, outcome in frames:
            expected.update(outcome)
        assert added[LinkEvent.MESSAGE] == expected[LinkEvent.MESSAGE]
        assert added[LinkEvent.BAD_DATA] == expected[LinkEvent.BAD_DATA]
        assert added[LinkEvent.PARSER_ERROR] == added[LinkEvent.DECODE_ERROR] == 0
        # and the parser is back in step: the vehicle's next heartbeat is heard
        w.send(packed(ml.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)))
        assert any(e.__class__.__name__ == "Heartbeat" for e in w.drain())
    finally:
        w.close()


@pytest.mark.integration  # over loopback UDP
def test_that_the_vehicles_heartbeat_pins_its_system_id_and_other_systems_are_not_heard(
    wire: Wire,
) -> None:
    other = packed(ml.MAVLink_attitude_message(1, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0), sys=7)
    wire.send(other)
    assert wire.drain() == []
    assert wire.link.counters[LinkEvent.NOT_FROM_VEHICLE] == 1


# ---------------------------------------------------------------------------------------
# Regression tests for the bugs the fuzzing found (all fixed)
# ---------------------------------------------------------------------------------------

STRANGER_DATAGRAMS = [
    b"",
    b"\x01\x02 not mavlink",
    packed(ml.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))[:-1] + b"\x00",  # bad CRC
    packed(ml.MAVLink_heartbeat_message(2, 12, 1, 0x3040000, 3, 3)),  # spoofed vehicle heartbeat
    packed(ml.MAVLink_command_ack_message(176, 4, 0, 0, 245, 191)),  # spoofed DENIED
    packed(ml.MAVLink_statustext_message(2, b"spoofed", 0, 0)),
]


@pytest.mark.integration  # over loopback UDP
def test_that_datagrams_from_a_stranger_are_counted_as_foreign_and_never_heard(wire: Wire) -> None:
    before = _counts(wire.link)
    for datagram in STRANGER_DATAGRAMS:
        wire.send(datagram, stranger=True)
    events = wire.drain()
    assert events == []
    added = _counts(wire.link) - before
    assert added == Counter({LinkEvent.FOREIGN_ADDRESS: len(STRANGER_DATAGRAMS)})


@pytest.mark.integration  # over loopback UDP
def test_that_a_cut_frame_does_not_swallow_the_vehicles_next_datagram(wire: Wire) -> None:
    odometry = packed(ml.MAVLink_odometry_message(
        2_000_000, 1, 1, 1.0, 2.0, -3.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        [0.0] * 21, [0.0] * 21, 0, 8, 0,
    ))  # fmt: skip
    wire.send(odometry[:20])  # e.g. a datagram cut short by a faulty radio bridge
    wire.send(odometry)
    states = [e for e in wire.drain() if isinstance(e, StateUpdate)]
    assert len(states) == 1 and states[0].time_boot_ms == 2000


@pytest.mark.integration  # over loopback UDP
def test_that_a_stranger_does_not_receive_our_setpoints(wire: Wire) -> None:
    wire.send(b"hello", stranger=True)
    wire.drain()
    wire.received(wire.stranger)
    wire.link.send_position_target_local_ned(1000, (0.0, 0.0, -3.0), 0.0)
    assert wire.received(wire.vehicle), "the vehicle did not get the setpoint"
    assert wire.received(wire.stranger) == []


def test_that_rejections_are_counted_by_reason_for_absurd_odometry() -> None:
    est = StateEstimator()
    q = (1.0, 0.0, 0.0, 0.0)
    assert est.on_odometry(1, 1, 1, (math.nan, 0, 0), (0, 0, 0), q, (0, 0, 0)) is None
    assert est.on_odometry(2, 1, 1, (1e38, 0, 0), (0, 0, 0), q, (0, 0, 0)) is None
    assert est.on_odometry(3, 1, 1, (0, 0, 0), (0, 0, 0), (2.0, 0, 0, 0), (0, 0, 0)) is None
    assert est.on_odometry(4, 99, 1, (0, 0, 0), (0, 0, 0), q, (0, 0, 0)) is None
    assert est.rejections_dict() == {
        **{r.value: 0 for r in Rejection},
        "nonfinite": 1,
        "absurd": 2,
        "unsupported_frame": 1,
    }
