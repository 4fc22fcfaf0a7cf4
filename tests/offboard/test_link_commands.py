"""``MavLink`` commands over a real loopback socket, against a scripted vehicle: what
arrives in the same batch as a COMMAND_ACK still reaches the caller, and the stream
requests carry the intervals the MAVLink spec gives them (-1 is off)."""

from __future__ import annotations

import itertools
import os
import socket
import threading
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as ml

from offboard.autopilot import ARDUPILOT, PX4
from offboard.link import (
    STATE_PAIR_STREAMS,
    UNUSED_STREAMS,
    Event,
    MavLink,
    StateUpdate,
)
from offboard.link_url import mavutil_address
from offboard.setpoints import AttitudeSetpoint
from offboard.telemetry import StateEstimator

pytestmark = pytest.mark.integration  # over loopback UDP


class ScriptedVehicle:
    """A UDP socket that speaks as system 1 / component 1 (a PX4 autopilot)."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.mav = ml.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser = ml.MAVLink(None)
        self.parser.robust_parsing = True

    def frame(self, msg: Any) -> bytes:
        return bytes(msg.pack(self.mav))

    def heartbeat(self) -> bytes:
        return self.frame(
            ml.MAVLink_heartbeat_message(ml.MAV_TYPE_QUADROTOR, ml.MAV_AUTOPILOT_PX4, 1, 0, 3, 3)
        )

    def odometry(self, time_usec: int) -> bytes:
        return self.frame(ml.MAVLink_odometry_message(
            time_usec, ml.MAV_FRAME_LOCAL_NED, ml.MAV_FRAME_BODY_FRD, 1.0, 2.0, -3.0,
            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0] * 21, [0.0] * 21, 0,
        ))  # fmt: skip

    def ack(self, command: int, result: int = ml.MAV_RESULT_ACCEPTED) -> bytes:
        return self.frame(ml.MAVLink_command_ack_message(command, result))

    def commands(self) -> Iterator[tuple[Any, tuple[str, int]]]:
        """COMMAND_LONGs as they arrive, with the sender's address."""
        while True:
            data, addr = self.sock.recvfrom(65535)
            for msg in self.parser.parse_buffer(data) or []:
                if msg.get_type() == "COMMAND_LONG":
                    yield msg, addr


@pytest.fixture
def pair() -> Iterator[tuple[MavLink, ScriptedVehicle]]:
    link = MavLink("udpin://127.0.0.1:0", StateEstimator())
    port = link.local_port
    vehicle = ScriptedVehicle()
    vehicle.sock.sendto(vehicle.heartbeat(), ("127.0.0.1", port))
    for _ in range(20):
        if link.target_system:
            break
        link.poll(0.1)
    assert link.target_system == 1
    yield link, vehicle
    link.close()
    vehicle.sock.close()


def _answer_in_thread(vehicle: ScriptedVehicle, replies: int, datagram_of: Any) -> list[Any]:
    """Answer the next ``replies`` commands with ``datagram_of(command)``; returns the
    list the commands are appended to as they arrive."""
    seen: list[Any] = []

    def run() -> None:
        for msg, addr in vehicle.commands():
            seen.append(msg)
            vehicle.sock.sendto(datagram_of(msg), addr)
            if len(seen) == replies:
                return

    threading.Thread(target=run, daemon=True).start()
    return seen


def test_that_a_telemetry_sample_after_the_ack_in_one_datagram_reaches_the_caller(pair) -> None:
    link, vehicle = pair
    _answer_in_thread(
        vehicle, 1, lambda msg: vehicle.ack(msg.command) + vehicle.odometry(2_340_000)
    )
    events: list[Event] = []
    result = link.command_long(
        ml.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), timeout_s=2.0, on_event=events.append
    )
    assert result == ml.MAV_RESULT_ACCEPTED
    # the sample may still be in the socket if the ACK came alone: take what is left
    events += [e for _ in range(5) for e in link.poll(0.05)]
    states = [e for e in events if isinstance(e, StateUpdate)]
    assert [s.time_boot_ms for s in states] == [2340]
    assert states[0].state.pos_m.tolist() == pytest.approx([2.0, 1.0, 3.0])  # NED (1, 2, -3) in ENU


def test_that_unused_streams_are_turned_off_with_interval_minus_one(pair) -> None:
    link, vehicle = pair
    expected = len(UNUSED_STREAMS) + len(STATE_PAIR_STREAMS) + 1  # + GLOBAL_POSITION_INT at 1 Hz
    seen = _answer_in_thread(vehicle, expected, lambda msg: vehicle.ack(msg.command))
    names = link.silence_unused_streams("odometry", timeout_s=2.0, retries=1)
    assert len(names) == expected - 1
    intervals = {int(m.param1): m.param2 for m in seen}
    assert all(m.command == ml.MAV_CMD_SET_MESSAGE_INTERVAL for m in seen)
    assert intervals.pop(ml.MAVLINK_MSG_ID_GLOBAL_POSITION_INT) == 1e6
    assert set(intervals) == set(UNUSED_STREAMS + STATE_PAIR_STREAMS)
    assert set(intervals.values()) == {-1.0}
    assert (
        ml.MAVLINK_MSG_ID_ODOMETRY not in intervals and ml.MAVLINK_MSG_ID_HEARTBEAT not in intervals
    )


def _texts(link: MavLink) -> list[str]:
    for _ in range(10):
        link.poll(0.02)
    return [t.text for t in link.statustexts]


def _statustext(vehicle: ScriptedVehicle, text: bytes, text_id: int, seq: int) -> bytes:
    return vehicle.frame(
        ml.MAVLink_statustext_message(ml.MAV_SEVERITY_CRITICAL, text, text_id, seq)
    )


REASON = b"Arming denied: current mode cannot run (no offboard signal)\t"


def test_that_a_chunked_statustext_is_put_back_together(pair) -> None:
    link, vehicle = pair
    chunks = [REASON[i : i + 50] for i in range(0, len(REASON), 50)]
    assert len(chunks) == 2
    addr = ("127.0.0.1", link.local_port)
    vehicle.sock.sendto(_statustext(vehicle, b"Takeoff detected", 0, 0), addr)
    for seq, chunk in enumerate(chunks):
        vehicle.sock.sendto(_statustext(vehicle, chunk, 7, seq), addr)
    assert _texts(link) == ["Takeoff detected", REASON.decode().rstrip("\t")]


def test_that_a_lost_chunk_leaves_a_marked_gap(pair) -> None:
    link, vehicle = pair
    text = b"x" * 50 + b"y" * 50 + b"end"
    addr = ("127.0.0.1", link.local_port)
    vehicle.sock.sendto(_statustext(vehicle, text[:50], 3, 0), addr)
    vehicle.sock.sendto(_statustext(vehicle, text[100:], 3, 2), addr)  # chunk 1 lost
    assert _texts(link) == ["x" * 50 + "[...]" + "end"]


def test_that_texts_never_finished_do_not_pile_up(pair) -> None:
    link, vehicle = pair
    addr = ("127.0.0.1", link.local_port)
    for text_id in range(1, 40):
        vehicle.sock.sendto(_statustext(vehicle, b"z" * 50, text_id, 0), addr)
    assert _texts(link) == []
    assert len(link._text_chunks) <= 8


def test_that_waiting_for_a_lost_ack_keeps_calling_while_waiting(pair) -> None:
    """A lost ACK must not stop what the caller streams meanwhile (PX4 drops OFFBOARD
    after COM_OF_LOSS_T without setpoints)."""
    link, _ = pair
    stamps: list[float] = []
    result = link.command_long(ml.MAV_CMD_DO_SET_MODE, (1.0, 6.0), timeout_s=0.3, retries=2,
                               while_waiting=lambda: stamps.append(link.clock()))  # fmt: skip
    assert result is None
    assert len(stamps) >= 0.6 / 0.05
    # never a whole try (0.3 s) without a call, as before; 20 ms apart on a quiet machine
    assert max(b - a for a, b in itertools.pairwise(stamps)) < 0.25


def test_that_a_spinning_poll_takes_a_sample_that_comes_within_the_spin_and_says_when_it_slept(
    pair,
) -> None:
    link, vehicle = pair
    address = ("127.0.0.1", link.local_port)
    # the sample is sent while the poll spins: taken without sleeping, nothing missed
    timer = threading.Timer(0.01, lambda: vehicle.sock.sendto(vehicle.odometry(5_000_000), address))
    timer.start()
    events = link.poll(1.0, spin_s=0.5)
    timer.join()
    assert [e.time_boot_ms for e in events if isinstance(e, StateUpdate)] == [5000]
    assert not link.spin_missed
    # nothing within the spin: the poll goes to sleep (and says so) until its timeout
    assert link.poll(0.05, spin_s=0.01) == []
    assert link.spin_missed
    link.poll(0.01)  # no spin asked for: nothing to miss
    assert not link.spin_missed


@pytest.mark.parametrize(
    ("url", "address"),
    [
        ("udpin://0.0.0.0:14540", ("udpin:0.0.0.0:14540", None)),
        ("udpin://127.0.0.1:0", ("udpin:127.0.0.1:0", None)),  # listen on a port the kernel picks
        ("udpout://192.168.1.2:14550", ("udpout:192.168.1.2:14550", None)),
        ("tcp://:5760", ("tcp:127.0.0.1:5760", None)),
        ("serial:///dev/ttyAMA0:921600", ("/dev/ttyAMA0", 921600)),
    ],
)
def test_that_link_urls_map_to_mavutil_devices(url: str, address: tuple[str, int | None]) -> None:
    assert mavutil_address(url) == address


@pytest.mark.parametrize("url", ["udpout://127.0.0.1:0", "tcp://127.0.0.1:0", "udpin://127.0.0.1:65536",
                                 "udpin://127.0.0.1:x", "serial:///dev/ttyS0", "ws://host:1", "127.0.0.1:14540"])  # fmt: skip
def test_that_a_bad_link_url_is_refused_with_the_forms_expected(url: str) -> None:
    with pytest.raises(ValueError, match="expected"):
        mavutil_address(url)


def test_that_a_link_listening_on_port_0_reports_the_port_it_got(pair) -> None:
    """``pair`` listens on udpin://127.0.0.1:0; its vehicle reached it at ``local_port``."""
    link, _ = pair
    assert link.local_port is not None and link.local_port > 0
    assert link.target_system == 1


@pytest.mark.parametrize(("profile", "mask"), [(PX4, 7), (ARDUPILOT, 0)], ids=["px4", "ardupilot"])
def test_that_attitude_setpoints_carry_their_body_rates_as_the_profile_decides(
    pair, profile, mask
) -> None:
    # PX4 makes sent body rates a rate setpoint racing its attitude controller's
    # (docs/controller-parameters.md, "Attitude setpoints: body rates sent or ignored")
    link, vehicle = pair
    link.attitude_body_rates = profile.attitude_body_rates
    sp = AttitudeSetpoint(np.array([1.0, 0.0, 0.0, 0.0]), np.array([0.1, -0.2, 0.3]), 0.5)
    assert link.send_setpoint(1234, sp)
    msgs: list[Any] = []
    while not msgs:  # past any heartbeat of ours
        data, _ = vehicle.sock.recvfrom(65535)
        msgs = [
            m
            for m in vehicle.parser.parse_buffer(data) or []
            if m.get_type() == "SET_ATTITUDE_TARGET"
        ]
    msg = msgs[0]
    assert msg.type_mask == mask
    assert msg.body_roll_rate == pytest.approx(0.1)  # the values go along either way


def test_that_once_odometry_is_chosen_a_local_position_stream_beside_it_is_not_read(pair) -> None:
    """PX4 streams LOCAL_POSITION_NED beside ODOMETRY on an onboard link: read too, each of
    its samples was a duplicate (the same time as the ODOMETRY before it), thousands a
    flight. After request_telemetry chose ODOMETRY only ODOMETRY carries the state."""
    link, vehicle = pair
    _answer_in_thread(vehicle, 1, lambda msg: vehicle.ack(msg.command))
    assert link.request_telemetry(100.0, timeout_s=2.0, retries=1) == "odometry"
    assert link.state_messages == {"ODOMETRY"}
    address = ("127.0.0.1", link.local_port)
    states = []
    for k in range(1, 6):
        t_us = 3_000_000 + 10_000 * k
        local = ml.MAVLink_local_position_ned_message(t_us // 1000, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0)
        vehicle.sock.sendto(vehicle.odometry(t_us) + vehicle.frame(local), address)
        for _ in range(20):
            got = [e for e in link.poll(0.05) if isinstance(e, StateUpdate)]
            if got:
                states += got
                break
    assert [s.time_boot_ms for s in states] == [3_000_000 // 1000 + 10 * k for k in range(1, 6)]
    assert link.estimator.rejections_dict()["duplicate"] == 0
