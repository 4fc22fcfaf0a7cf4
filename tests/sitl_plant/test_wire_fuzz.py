"""Fuzzing the SITL's MAVLink receive path: mutated valid frames, absurd field values and
raw junk fed to ``Wire.on_datagram`` (what ``poll()`` calls once per received
datagram). The server's sockets are bound (port 0) but never read; what it sends goes to
the discard port.

Properties (``docs/sitl-wire.md``, "Robustness and counters"):

- nothing raises, and no handler raises on any frame pymavlink accepts
  (``handler_error`` stays 0);
- every datagram is counted once (``datagram``) and classified exactly as an
  independent, fresh pymavlink parser classifies it, whatever came before it (a cut
  frame never swallows the next datagram): each non-empty datagram adds at least one of
  ``bad_crc`` / ``bad_prefix`` / ``bad_data`` / ``truncated`` / ``unknown_message`` /
  ``message`` / ``parser_error``; an empty one only ``datagram``;
- mutations whose outcome is known by construction (a broken CRC, a cut, an unknown id,
  bad incompat flags, junk before a frame) are counted as exactly that;
- a vehicle in OFFBOARD flight that receives absurd setpoints, commands and parameters
  addressed to it stays finite: its true state, its motor outputs and the attitude /
  thrust it tracks.

The bugs the fuzzing found are pinned by the regression tests at the end.
"""

from __future__ import annotations

import copy
import math
from collections import Counter
from collections.abc import Iterator
from functools import cache
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as ml

from mission.airframes import load_airframe
from sitl_plant.mavlink.config import SitlWireConfig
from sitl_plant.mavlink.protocol import WireEvent
from sitl_plant.mavlink.server import SitlServer
from sitl_plant.modes import MainMode, ModeFlag, NavState
from sitl_plant.vehicle import Vehicle
from tests.helpers import mavlink_frames

SYSID = 1  # the SITL's system id (instance 0)
PEER = ("127.0.0.1", 14540)  # the offboard peer's address
STRANGER = ("127.0.0.1", 40404)
PARSE_EVENTS = (
    WireEvent.BAD_CRC,
    WireEvent.BAD_PREFIX,
    WireEvent.BAD_DATA,
    WireEvent.TRUNCATED,
    WireEvent.UNKNOWN_MESSAGE,
    WireEvent.MESSAGE,
    WireEvent.PARSER_ERROR,
)
HANDLED = (
    "HEARTBEAT", "COMMAND_LONG", "COMMAND_INT", "SET_ATTITUDE_TARGET",
    "SET_POSITION_TARGET_LOCAL_NED", "SET_ACTUATOR_CONTROL_TARGET", "PARAM_REQUEST_LIST",
    "PARAM_REQUEST_READ", "PARAM_SET", "TIMESYNC", "PING", "SET_MODE", "MISSION_REQUEST_LIST",
    "MISSION_CLEAR_ALL", "MISSION_COUNT", "FILE_TRANSFER_PROTOCOL",
)  # fmt: skip
HANDLED_IDS = tuple(getattr(ml, f"MAVLINK_MSG_ID_{name}") for name in HANDLED)
COMMANDS = (400, 176, 22, 21, 20, 511, 510, 512, 520, 519, 410, 11, 0, 31000, 65535)
STREAM_IDS = (30, 31, 32, 331, 0, 1, 24, 33, 74, 105, 147, 230, 245, 242, 148, 300, 9999)
SPECIAL_FLOATS = (
    math.nan, math.inf, -math.inf, 1e38, -1e38, 3.4028235e38, -3.4028235e38, 1e-45, 0.0, -0.0,
    1.0, -1.0, 0.5, 2.0**31, 2.0**32, 21196.0, 3.0e9,
)  # fmt: skip
UNKNOWN_IDS = st.integers(0, 2**24 - 1).filter(lambda i: i not in ml.mavlink_map)
SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# ---------------------------------------------------------------------------------------
# Frames
# ---------------------------------------------------------------------------------------


def frame(msg_id: int, payload: bytes, *, sys: int = 245, comp: int = 190, **header: int) -> bytes:
    """A MAVLink 2 frame from a ground station (by default) around ``payload``."""
    return mavlink_frames.frame(msg_id, payload, sys=sys, comp=comp, **header)


def classify(datagram: bytes) -> Counter[str]:
    """What a fresh pymavlink parser (robust parsing, as the server's) makes of one
    datagram, in ``WireEvent`` names: the reference the server's counters must match."""
    mav = ml.MAVLink(None)
    mav.robust_parsing = True
    out: Counter[str] = Counter()
    try:
        msgs = mav.parse_buffer(datagram) or []
    except Exception:
        out[WireEvent.PARSER_ERROR] += 1
        return out
    if mav.buf_len() > 0:
        out[WireEvent.TRUNCATED] += 1
    for msg in msgs:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            reason = str(getattr(msg, "reason", ""))
            if "CRC" in reason:
                out[WireEvent.BAD_CRC] += 1
            elif "prefix" in reason:
                out[WireEvent.BAD_PREFIX] += 1
            else:
                out[WireEvent.BAD_DATA] += 1
        elif kind.startswith("UNKNOWN_"):
            out[WireEvent.UNKNOWN_MESSAGE] += 1
        else:
            out[WireEvent.MESSAGE] += 1
    return out


def accepted_frames(datagram: bytes) -> list[Any]:
    """The frames of ``datagram`` that pymavlink accepts (known or unknown id)."""
    mav = ml.MAVLink(None)
    mav.robust_parsing = True
    try:
        return [m for m in mav.parse_buffer(datagram) or [] if m.get_type() != "BAD_DATA"]
    except Exception:
        return []


def _ints(ctype: str) -> st.SearchStrategy[int]:
    bits = int("".join(c for c in ctype if c.isdigit()))
    lo, hi = (
        (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1) if ctype.startswith("int") else (0, 2**bits - 1)
    )
    return st.one_of(
        st.sampled_from((lo, hi, 0, 1, max(lo, -1), 255 if hi >= 255 else hi)), st.integers(lo, hi)
    )


def _value(ctype: str, length: int) -> st.SearchStrategy[Any]:
    if ctype == "char":
        return st.binary(max_size=max(1, length))
    if ctype == "float":
        one: st.SearchStrategy[Any] = st.one_of(
            st.sampled_from(SPECIAL_FLOATS), st.floats(width=32)
        )
    elif ctype == "double":
        one = st.one_of(st.sampled_from(SPECIAL_FLOATS), st.floats())
    else:
        one = _ints(ctype)
    return st.lists(one, min_size=length, max_size=length) if length else one


@st.composite
def absurd_message(draw: st.DrawFn, msg_id: int, targeted: bool) -> Any:
    """A message of type ``msg_id`` with every field drawn from extremes (NaN, inf, 1e38,
    type limits) and anything else; ``targeted``: addressed to us (ids 1/1, 0/0, ...)."""
    cls = ml.mavlink_map[msg_id]
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    values = {}
    for name, ctype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        values[name] = draw(_value(ctype, lengths[name]))
    if "command" in values:
        values["command"] = draw(st.one_of(st.sampled_from(COMMANDS), _ints("uint16_t")))
        if "param1" in values:
            values["param1"] = draw(
                st.one_of(st.sampled_from(STREAM_IDS).map(float), _value("float", 0))
            )
    if "param_id" in values:
        values["param_id"] = draw(st.one_of(st.sampled_from(PARAM_NAMES), st.binary(max_size=16)))
    if "time_boot_ms" in values:
        now_ms = round(_template().t_s * 1000)  # the tick a lockstep answer would echo
        values["time_boot_ms"] = draw(
            st.one_of(st.sampled_from((0, now_ms, now_ms + 10, 2**32 - 1)), _ints("uint32_t"))
        )
    if targeted:
        system, component = draw(st.sampled_from([(SYSID, 1), (0, 0), (SYSID, 0), (0, 1)]))
        if "target_system" in values:
            values["target_system"] = system
        if "target_component" in values:
            values["target_component"] = component
    return cls(**values)


@st.composite
def raw_payload_message(draw: st.DrawFn, msg_id: int, targeted: bool) -> Any:
    """A message of type ``msg_id`` decoded from arbitrary payload bytes (every bit
    pattern, MAVLink 2 payload truncation included), retargeted if ``targeted``."""
    payload = draw(st.binary(max_size=255))
    msg = ml.MAVLink(None).decode(bytearray(frame(msg_id, payload)))
    if targeted:
        system, component = draw(st.sampled_from([(SYSID, 1), (0, 0)]))
        if hasattr(msg, "target_system"):
            msg.target_system = system
        if hasattr(msg, "target_component"):
            msg.target_component = component
    return msg


def handled_message(targeted: bool) -> st.SearchStrategy[Any]:
    return st.sampled_from(HANDLED_IDS).flatmap(
        lambda msg_id: st.one_of(
            absurd_message(msg_id, targeted), raw_payload_message(msg_id, targeted)
        )
    )


def packed(msg: Any, sys: int = 245, comp: int = 190) -> bytes:
    return bytes(msg.pack(ml.MAVLink(None, srcSystem=sys, srcComponent=comp)))


valid_frames = st.builds(packed, handled_message(targeted=False)) | st.builds(
    packed, handled_message(targeted=True)
)


def mutated(frames: st.SearchStrategy[bytes] = valid_frames) -> st.SearchStrategy[bytes]:
    return mavlink_frames.mutated(frames, UNKNOWN_IDS)


any_datagram = st.one_of(
    mutated(), st.binary(max_size=600), st.binary(max_size=80).map(lambda b: b"\xfd" + b)
)


def _offboard_vehicle() -> Vehicle:
    """Armed, 3 m up, in OFFBOARD with a level attitude setpoint stream (500 Hz control:
    lockstep's 10 ms period is a whole number of control ticks)."""
    vehicle = Vehicle(load_airframe("sih-quadx"), control_rate_hz=500.0)
    vehicle.run_until(2.1)
    assert vehicle.command_arm(True).accepted
    assert vehicle.command_takeoff(vehicle.origin.alt_m + 3.0).accepted
    while vehicle.status.nav_state is not NavState.AUTO_LOITER:
        vehicle.step(0.02)
        assert vehicle.t_s < 30.0, "takeoff did not finish"
    for _ in range(40):
        vehicle.set_attitude_target((1.0, 0.0, 0.0, 0.0), (math.nan,) * 3, 0.5)
        vehicle.step(0.01)
    assert vehicle.command_set_mode(
        int(ModeFlag.CUSTOM_MODE_ENABLED), MainMode.OFFBOARD, 0
    ).accepted
    vehicle.step(0.02)
    vehicle.pop_statustexts()
    return vehicle


_template = cache(_offboard_vehicle)
# every 7th parameter name of the table (alphabetical), and names it does not have
_PARAMS = Vehicle(load_airframe("sih-quadx")).params
PARAM_NAMES = (
    *(_PARAMS.name_at(i).encode("ascii") for i in range(0, len(_PARAMS), 7)),
    b"NOPE",
    b"\xff" * 16,
    b"",
)
CONFIG = SitlWireConfig(api_local_port=0, api_port=9, gcs_enabled=False, lockstep=True)


class _Served:
    """A fresh copy of the flying vehicle behind a fresh server (sockets bound to port 0,
    never read: datagrams go straight to ``Wire.on_datagram``)."""

    def __init__(self) -> None:
        self.vehicle = copy.deepcopy(_template())
        self.server = SitlServer(self.vehicle, CONFIG)

    def feed(self, datagram: bytes, addr: tuple[str, int] = PEER) -> Counter[str]:
        """Hand one datagram to the server; returns the counters it added."""
        before = Counter(self.server.counters)
        self.server.wire.on_datagram(self.server.api, datagram, addr)
        return Counter(self.server.counters) - before

    def close(self) -> None:
        self.server.close()


@pytest.fixture
def served() -> Iterator[_Served]:
    s = _Served()
    yield s
    s.close()


def _parse_counts(counters: Counter[str]) -> Counter[str]:
    return Counter({str(k): counters[k] for k in PARSE_EVENTS if counters[k]})


def _assert_finite_flight(vehicle: Vehicle) -> None:
    st_ = vehicle.plant_state
    for name in ("pos_ned_m", "vel_ned_m_s", "q_wxyz", "rates_frd_rad_s"):
        assert np.all(np.isfinite(getattr(st_, name))), f"plant {name} = {getattr(st_, name)}"
    motors = vehicle.motor_outputs
    assert np.all(np.isfinite(motors)) and np.all((motors >= 0.0) & (motors <= 1.0)), motors
    target = vehicle.attitude_target
    assert np.all(np.isfinite(target.q_wxyz)), target
    assert abs(float(np.linalg.norm(target.q_wxyz)) - 1.0) < 1e-6, target
    assert math.isfinite(target.thrust_norm) and 0.0 <= target.thrust_norm <= 1.0, target


# ---------------------------------------------------------------------------------------
# Properties
# ---------------------------------------------------------------------------------------


@SETTINGS
@given(datagram=any_datagram)
def test_that_every_datagram_is_counted_once_and_classified_as_a_fresh_parser_does(
    datagram: bytes,
) -> None:
    s = _Served()
    try:
        added = s.feed(datagram)
    finally:
        s.close()
    assert added[WireEvent.DATAGRAM] == 1
    assert _parse_counts(added) == classify(datagram)
    if datagram:
        assert sum(_parse_counts(added).values()) >= 1, "a datagram no counter accounts for"
    assert added[WireEvent.HANDLER_ERROR] == 0


@settings(SETTINGS, max_examples=100)
@given(datagrams=st.lists(any_datagram, min_size=2, max_size=8))
def test_that_a_cut_frame_never_swallows_the_next_datagram(datagrams: list[bytes]) -> None:
    s = _Served()
    try:
        added = Counter[str]()
        for datagram in datagrams:
            added += s.feed(datagram)
    finally:
        s.close()
    assert added[WireEvent.DATAGRAM] == len(datagrams)
    expected = Counter[str]()
    for datagram in datagrams:
        expected += classify(datagram)
    assert _parse_counts(added) == expected
    assert added[WireEvent.HANDLER_ERROR] == 0


@st.composite
def known_outcome(draw: st.DrawFn) -> tuple[bytes, dict[str, int]]:
    """A mutation of a valid handled frame whose outcome follows from how it was made."""
    msg = draw(handled_message(targeted=draw(st.booleans())))
    good = bytearray(packed(msg))
    kind = draw(
        st.sampled_from(
            ("valid", "crc", "cut", "unknown_id", "incompat", "junk_before", "glued", "signed_flag")
        )
    )
    if kind == "valid":
        return bytes(good), {WireEvent.MESSAGE: 1}
    if kind == "crc":
        good[-draw(st.integers(1, 2))] ^= draw(st.integers(1, 255))
        return bytes(good), {WireEvent.BAD_CRC: 1}
    if kind == "cut":
        return bytes(good[: draw(st.integers(1, len(good) - 1))]), {WireEvent.TRUNCATED: 1}
    if kind == "unknown_id":
        unknown = frame(draw(UNKNOWN_IDS), bytes(good[10:-2]), crc_extra=draw(st.integers(0, 255)))
        return unknown, {WireEvent.UNKNOWN_MESSAGE: 1}
    if kind == "incompat":
        good[2] = 2 * draw(st.integers(1, 127))  # unknown flags, MAVLINK_IFLAG_SIGNED clear
        return bytes(good), {WireEvent.BAD_DATA: 1}
    if kind == "signed_flag":  # signed, without the 13-byte signature: waits for more
        good[2] = 1
        return bytes(good), {WireEvent.TRUNCATED: 1}
    if kind == "junk_before":
        junk = draw(
            st.binary(min_size=1, max_size=40).map(
                lambda b: bytes(x for x in b if x not in (0xFD, 0xFE))
            )
        )
        assume(junk)
        return junk + bytes(good), {WireEvent.BAD_PREFIX: 1, WireEvent.MESSAGE: 1}
    others = draw(
        st.lists(st.builds(packed, handled_message(targeted=False)), min_size=1, max_size=5)
    )
    return bytes(good) + b"".join(others), {WireEvent.MESSAGE: 1 + len(others)}


@SETTINGS
@given(case=known_outcome())
def test_that_mutations_of_known_outcome_are_counted_as_exactly_that(
    case: tuple[bytes, dict[str, int]],
) -> None:
    datagram, expected = case
    s = _Served()
    try:
        added = s.feed(datagram)
    finally:
        s.close()
    assert _parse_counts(added) == Counter({str(k): v for k, v in expected.items()})
    assert added[WireEvent.DATAGRAM] == 1
    assert added[WireEvent.HANDLER_ERROR] == 0


@settings(SETTINGS, max_examples=120)
@given(
    datagrams=st.lists(
        st.one_of(
            st.builds(packed, handled_message(targeted=True)),
            mutated(st.builds(packed, handled_message(targeted=True))),
        ),
        min_size=1,
        max_size=6,
    )
)
def test_that_absurd_setpoints_commands_and_params_leave_the_flying_vehicle_finite(
    datagrams: list[bytes],
) -> None:
    s = _Served()
    try:
        for datagram in datagrams:
            s.feed(datagram)
            for _ in range(3):
                s.server.tick()
            _assert_finite_flight(s.vehicle)
        for _ in range(20):  # 0.2 s more under whatever the last message commanded
            s.server.tick()
        _assert_finite_flight(s.vehicle)
        counters = s.server.counters
        assert counters[WireEvent.HANDLER_ERROR] == 0
        assert counters[WireEvent.ENCODE_ERROR] == 0
    finally:
        s.close()


@SETTINGS
@given(datagram=any_datagram)
def test_that_a_datagram_without_any_accepted_frame_never_moves_the_telemetry_address(
    datagram: bytes,
) -> None:
    assume(not accepted_frames(datagram))
    s = _Served()
    try:
        s.feed(packed(ml.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)), PEER)
        s.feed(datagram, STRANGER)
        assert s.server.peers["api"] == PEER
    finally:
        s.close()


@pytest.mark.parametrize(
    "pattern",
    [
        pytest.param(bytes(65507), id="zeros"),
        pytest.param(b"\xfd" * 65507, id="v2-markers"),
        pytest.param(b"\xfe" * 65507, id="v1-markers"),
        pytest.param(
            np.random.default_rng(5).integers(0, 256, 65507, dtype=np.uint8).tobytes(), id="random"
        ),
        pytest.param(
            (packed(ml.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)) * 3000)[:65507],
            id="heartbeats-cut",
        ),
    ],
)
def test_that_a_maximal_datagram_is_classified_whole(served: _Served, pattern: bytes) -> None:
    added = served.feed(pattern)
    assert added[WireEvent.DATAGRAM] == 1
    assert _parse_counts(added) == classify(pattern)
    assert added[WireEvent.HANDLER_ERROR] == 0


def test_that_a_valid_frame_after_a_cut_one_is_handled(served: _Served) -> None:
    """The example behind the sequence property, spelled out."""
    ping = packed(ml.MAVLink_ping_message(1, 2, 0, 0))
    assert served.feed(ping[:9]) == Counter({WireEvent.DATAGRAM: 1, WireEvent.TRUNCATED: 1})
    assert served.feed(ping)[WireEvent.MESSAGE] == 1


# ---------------------------------------------------------------------------------------
# Regression tests for the bugs the fuzzing found (all fixed)
# ---------------------------------------------------------------------------------------


def test_that_a_frame_of_unknown_id_does_not_move_the_telemetry_address(served: _Served) -> None:
    served.feed(packed(ml.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)), PEER)
    heartbeat = bytearray(packed(ml.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)))
    heartbeat[9] ^= 0x01  # one flipped bit in the message id: 0 -> 65536, unknown to the dialect
    assert 65536 not in ml.mavlink_map
    assert served.feed(bytes(heartbeat), STRANGER)[WireEvent.UNKNOWN_MESSAGE] == 1
    assert served.server.peers["api"] == PEER


def test_that_a_strangers_frame_not_for_us_does_not_take_over_the_link(served: _Served) -> None:
    served.feed(packed(ml.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)), PEER)
    not_for_us = packed(ml.MAVLink_command_long_message(42, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0), sys=77)
    assert served.feed(not_for_us, STRANGER)[WireEvent.NOT_FOR_US] == 1
    assert served.server.peers["api"] == PEER


def test_that_get_message_interval_answers_after_a_huge_interval_was_set(served: _Served) -> None:
    mav = ml.MAVLink(None, 245, 190)
    attitude = float(ml.MAVLINK_MSG_ID_ATTITUDE)
    served.feed(mav.command_long_encode(SYSID, 1, 511, 0, attitude, 3.0e9, 0, 0, 0, 0, 0).pack(mav))
    added = served.feed(
        mav.command_long_encode(SYSID, 1, 510, 0, attitude, 0, 0, 0, 0, 0, 0).pack(mav)
    )
    assert added[WireEvent.HANDLER_ERROR] == 0
    replies = accepted_frames(bytes(served.server.api.out))
    assert [m.command for m in replies if m.get_type() == "COMMAND_ACK"] == [511, 510]
    assert any(m.get_type() == "MESSAGE_INTERVAL" for m in replies)
