"""The SITL seen by a raw ground station (pymavlink): PX4 SITL's wire behaviour.

Reference figures: tests/data/px4-sih/px4-reference.json (PX4 v1.18 SIH capture).
Each test starts its own SITL on its own ports; every wait is bounded.
"""

from __future__ import annotations

import math
import signal
import socket
import struct
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as ml

from mission.airframes import load_airframe
from sitl_plant.lockstep import SPIN_BACKOFF_WAITS, GateEvent, LockstepGate
from sitl_plant.mavlink.config import SitlWireConfig
from sitl_plant.mavlink.server import SitlServer
from sitl_plant.truth_log import read_truth_log
from sitl_plant.vehicle import Vehicle

pytestmark = pytest.mark.integration

AUTO_LOITER = 0x3040000
OFFBOARD = 0x60000
HOVER_THRUST = load_airframe("sih-quadx").hover_thrust_normalized


def rate_hz(messages: list, msg_type: str, duration_s: float) -> float:
    """Messages per wall second."""
    return sum(1 for m in messages if m.get_type() == msg_type) / duration_s


def odometry_rate_hz(messages: list) -> float:
    """ODOMETRY per simulated second, from its own stamps (rates are simulated time; a
    loaded machine that falls behind real time does not change them)."""
    stamps = [m.time_usec for m in messages if m.get_type() == "ODOMETRY"]
    assert len(stamps) >= 10, f"only {len(stamps)} ODOMETRY"
    return (len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-6)


def test_heartbeat_is_a_px4_quadrotor_starting_in_auto_loiter(start_sitl, peers):
    sitl = start_sitl()
    gcs = peers(sitl.gcs_port)
    hb = gcs.wait("HEARTBEAT", condition=lambda m: m.get_srcSystem() == 1)
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert hb.type == ml.MAV_TYPE_QUADROTOR == 2
    assert hb.autopilot == ml.MAV_AUTOPILOT_PX4 == 12
    assert hb.custom_mode == AUTO_LOITER
    assert hb.base_mode == 29  # CUSTOM | AUTO | GUIDED | STABILIZE, disarmed (reference)
    assert hb.mavlink_version == 3
    assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2
    api = peers(sitl.api_port)
    assert api.wait("HEARTBEAT").custom_mode == AUTO_LOITER


def test_instance_n_has_system_id_n_plus_1(start_sitl, peers):
    sitl = start_sitl("--instance", "3")
    hb = peers(sitl.api_port).wait("HEARTBEAT")
    assert hb.get_srcSystem() == 4


def test_param_request_list_streams_every_parameter_and_param_set_reads_back(start_sitl, peers):
    sitl = start_sitl()
    gcs = peers(sitl.gcs_port)
    gcs.mav.param_request_list_send(1, 1)
    first = gcs.wait("PARAM_VALUE")
    count = first.param_count
    assert count > 50
    got = {first.param_index: first}
    deadline = time.monotonic() + 10.0
    while len(got) < count and time.monotonic() < deadline:
        msg = gcs.recv()
        if msg is not None and msg.get_type() == "PARAM_VALUE":
            assert msg.param_count == count
            got[msg.param_index] = msg
    assert sorted(got) == list(range(count))
    by_name = {m.param_id: m for m in got.values()}
    assert by_name["MIS_TAKEOFF_ALT"].param_type == ml.MAV_PARAM_TYPE_REAL32
    assert by_name["MIS_TAKEOFF_ALT"].param_value == pytest.approx(2.5)
    # INT32 values travel bytewise (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
    sys_id = by_name["MAV_SYS_ID"]
    assert sys_id.param_type == ml.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", sys_id.param_value))[0] == 1

    gcs.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 7.5, ml.MAV_PARAM_TYPE_REAL32)
    reply = gcs.wait("PARAM_VALUE", condition=lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert reply.param_value == pytest.approx(7.5)
    gcs.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
    assert gcs.wait(
        "PARAM_VALUE", condition=lambda m: m.param_id == "MIS_TAKEOFF_ALT"
    ).param_value == pytest.approx(7.5)
    index = by_name["MIS_TAKEOFF_ALT"].param_index
    gcs.mav.param_request_read_send(1, 1, b"", index)
    assert gcs.wait("PARAM_VALUE", condition=lambda m: m.param_index == index).param_value == (
        pytest.approx(7.5)
    )

    # an INT32, bytewise: 5 (hold) is an allowed COM_OBL_RC_ACT
    as_float = struct.unpack("<f", struct.pack("<i", 5))[0]
    gcs.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", as_float, ml.MAV_PARAM_TYPE_INT32)
    reply = gcs.wait("PARAM_VALUE", condition=lambda m: m.param_id == "COM_OBL_RC_ACT")
    assert struct.unpack("<i", struct.pack("<f", reply.param_value))[0] == 5

    # an out-of-range value is answered with the unchanged value (PX4 would store it)
    gcs.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", -3.0, ml.MAV_PARAM_TYPE_REAL32)
    reply = gcs.wait("PARAM_VALUE", condition=lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert reply.param_value == pytest.approx(7.5)


def test_set_message_interval_changes_the_measured_rate(start_sitl, peers):
    sitl = start_sitl()
    api = peers(sitl.api_port)
    before = odometry_rate_hz(api.collect(2.0))
    assert before == pytest.approx(30.0, rel=0.15)  # reference: 29.3 measured
    api.command_long(ml.MAV_CMD_SET_MESSAGE_INTERVAL, ml.MAVLINK_MSG_ID_ODOMETRY, 10_000)
    assert api.acks(ml.MAV_CMD_SET_MESSAGE_INTERVAL, 1) == [ml.MAV_RESULT_ACCEPTED]
    api.collect(0.05)
    after = odometry_rate_hz(api.collect(2.0))
    assert after == pytest.approx(100.0, rel=0.15)  # reference: 98.4 achieved

    api.command_long(ml.MAV_CMD_GET_MESSAGE_INTERVAL, ml.MAVLINK_MSG_ID_ODOMETRY)
    interval = api.wait("MESSAGE_INTERVAL", condition=lambda m: m.message_id == 331)
    assert interval.interval_us == 10_000
    assert api.acks(ml.MAV_CMD_GET_MESSAGE_INTERVAL, 1) == [ml.MAV_RESULT_ACCEPTED]

    api.command_long(ml.MAV_CMD_SET_MESSAGE_INTERVAL, ml.MAVLINK_MSG_ID_ODOMETRY, -1)
    assert api.acks(ml.MAV_CMD_SET_MESSAGE_INTERVAL, 1) == [ml.MAV_RESULT_ACCEPTED]
    api.collect(0.1)
    assert rate_hz(api.collect(1.0), "ODOMETRY", 1.0) == 0.0
    api.command_long(ml.MAV_CMD_SET_MESSAGE_INTERVAL, ml.MAVLINK_MSG_ID_ODOMETRY, 0)  # default
    assert api.acks(ml.MAV_CMD_SET_MESSAGE_INTERVAL, 1) == [ml.MAV_RESULT_ACCEPTED]
    assert odometry_rate_hz(api.collect(2.0)) == pytest.approx(30.0, rel=0.15)

    # ODOMETRY goes to the api link only by default (reference odometry_by_default)
    gcs = peers(sitl.gcs_port)
    assert rate_hz(gcs.collect(1.0), "ODOMETRY", 1.0) == 0.0


def test_odometry_is_local_ned_with_ned_velocity_like_px4(start_sitl, peers):
    sitl = start_sitl()
    odo = peers(sitl.api_port).wait("ODOMETRY")
    assert odo.frame_id == ml.MAV_FRAME_LOCAL_NED
    assert odo.child_frame_id == ml.MAV_FRAME_LOCAL_NED  # as the reference capture
    assert odo.estimator_type == ml.MAV_ESTIMATOR_TYPE_AUTOPILOT
    assert math.isclose(math.fsum(q * q for q in odo.q), 1.0, rel_tol=1e-5)
    assert odo.q[0] == pytest.approx(1.0, abs=1e-3)  # level, facing north, on the ground


def test_request_message_answers_autopilot_version_and_refuses_unknown_ids(start_sitl, peers):
    sitl = start_sitl()
    gcs = peers(sitl.gcs_port)
    gcs.command_long(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    version = gcs.wait("AUTOPILOT_VERSION")
    assert version.capabilities == 0xE8FF
    assert version.capabilities & ml.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert version.capabilities & ml.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert gcs.acks(ml.MAV_CMD_REQUEST_MESSAGE, 1) == [ml.MAV_RESULT_ACCEPTED]

    gcs.command_long(ml.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)  # legacy request
    assert gcs.wait("AUTOPILOT_VERSION").capabilities == 0xE8FF
    assert gcs.acks(ml.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == [ml.MAV_RESULT_ACCEPTED]

    gcs.command_long(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_ATTITUDE)  # any telemetry
    gcs.wait("ATTITUDE")
    assert gcs.acks(ml.MAV_CMD_REQUEST_MESSAGE, 1) == [ml.MAV_RESULT_ACCEPTED]

    gcs.command_long(ml.MAV_CMD_REQUEST_MESSAGE, 300)  # PROTOCOL_VERSION, not in pymavlink
    gcs.wait("UNKNOWN_300")
    assert gcs.acks(ml.MAV_CMD_REQUEST_MESSAGE, 1) == [ml.MAV_RESULT_ACCEPTED]

    gcs.mav.command_int_send(1, 1, 0, ml.MAV_CMD_REQUEST_MESSAGE, 0, 0, 148, 0, 0, 0, 0, 0, 0)
    assert gcs.wait("AUTOPILOT_VERSION").capabilities == 0xE8FF  # COMMAND_INT works too
    assert gcs.acks(ml.MAV_CMD_REQUEST_MESSAGE, 1) == [ml.MAV_RESULT_ACCEPTED]

    gcs.command_long(ml.MAV_CMD_REQUEST_MESSAGE, 12_345)
    assert gcs.acks(ml.MAV_CMD_REQUEST_MESSAGE, 1) == [ml.MAV_RESULT_DENIED]
    gcs.command_long(ml.MAV_CMD_SET_MESSAGE_INTERVAL, 12_345, 10_000)
    assert gcs.acks(ml.MAV_CMD_SET_MESSAGE_INTERVAL, 1) == [ml.MAV_RESULT_FAILED]
    gcs.command_long(ml.MAV_CMD_REQUEST_MESSAGE, math.nan)  # NaN params must not crash
    assert gcs.acks(ml.MAV_CMD_REQUEST_MESSAGE, 1) == [ml.MAV_RESULT_DENIED]
    gcs.command_long(ml.MAV_CMD_DO_SET_SERVO, 1, 1500)
    assert gcs.acks(ml.MAV_CMD_DO_SET_SERVO, 1) == [ml.MAV_RESULT_UNSUPPORTED]
    # MAVProxy's `land`: PX4's navigator has no mission landing to start
    gcs.command_long(ml.MAV_CMD_DO_LAND_START)
    assert gcs.acks(ml.MAV_CMD_DO_LAND_START, 1) == [
        6
    ]  # MAV_RESULT_CANCELLED (newer than pymavlink 2.4's enum)


def test_commands_for_another_system_or_component_are_ignored(start_sitl, peers):
    sitl = start_sitl()
    gcs = peers(sitl.gcs_port)
    gcs.command_long(ml.MAV_CMD_REQUEST_MESSAGE, 148, target_system=2)
    gcs.command_long(ml.MAV_CMD_REQUEST_MESSAGE, 148, target_component=100)
    later = gcs.collect(0.7)
    assert not [m for m in later if m.get_type() in ("COMMAND_ACK", "AUTOPILOT_VERSION")]
    gcs.command_long(ml.MAV_CMD_REQUEST_MESSAGE, 148, target_component=0)  # broadcast: ours
    assert gcs.acks(ml.MAV_CMD_REQUEST_MESSAGE, 1) == [ml.MAV_RESULT_ACCEPTED]


def _set_offboard(peer) -> None:
    peer.command_long(ml.MAV_CMD_DO_SET_MODE, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)


def _attitude_setpoint(peer, thrust: float, time_boot_ms: int = 0) -> None:
    ignore_rates = 0b111
    peer.mav.set_attitude_target_send(
        time_boot_ms, 1, 1, ignore_rates, [1, 0, 0, 0], 0, 0, 0, thrust
    )


def test_offboard_is_refused_without_a_setpoint_stream_and_accepted_with_one(start_sitl, peers):
    sitl = start_sitl("--speed", "2")
    api = peers(sitl.api_port)
    api.wait("SYS_STATUS", 10.0, lambda m: m.onboard_control_sensors_health & 0x10000000)
    _set_offboard(api)
    replies = [m for m in api.collect(1.0) if m.get_type() in ("COMMAND_ACK", "STATUSTEXT")]
    # PX4: ACCEPTED from the MAVLink receiver, then the commander's refusal and its text
    assert [(m.get_type(), getattr(m, "result", None)) for m in replies] == [
        ("COMMAND_ACK", ml.MAV_RESULT_ACCEPTED),
        ("COMMAND_ACK", ml.MAV_RESULT_TEMPORARILY_REJECTED),
        ("STATUSTEXT", None),
    ]
    assert replies[0].command == ml.MAV_CMD_DO_SET_MODE
    assert (replies[0].target_system, replies[0].target_component) == (255, 190)
    assert replies[2].text == "Switching to Offboard is currently not available\t"
    assert replies[2].severity == ml.MAV_SEVERITY_CRITICAL
    assert api.wait("HEARTBEAT").custom_mode == AUTO_LOITER

    for _ in range(10):  # 20 Hz for 0.5 s wall
        _attitude_setpoint(api, 0.0)
        time.sleep(0.05)
    _set_offboard(api)
    assert api.acks(ml.MAV_CMD_DO_SET_MODE, 2) == [ml.MAV_RESULT_ACCEPTED, ml.MAV_RESULT_ACCEPTED]
    assert api.wait("HEARTBEAT", condition=lambda m: m.custom_mode == OFFBOARD).base_mode == 17


def test_timesync_and_ping_requests_are_answered(start_sitl, peers):
    sitl = start_sitl()
    api = peers(sitl.api_port)
    request = api.wait("TIMESYNC", condition=lambda m: m.tc1 == 0)  # PX4 asks too, 10 Hz
    assert request.ts1 >= 0 and request.ts1 % 1000 == 0  # simulated time (us) in ns
    api.mav.timesync_send(0, 123_456_789)
    reply = api.wait("TIMESYNC", condition=lambda m: m.ts1 == 123_456_789)
    assert reply.tc1 > 0  # our (simulated) time, ns
    api.mav.ping_send(42_000, 7_000_007, 0, 0)
    # (the SITL's own PING requests, 1 Hz, are addressed to 0/0)
    pong = api.wait("PING", condition=lambda m: m.target_system != 0)
    assert pong.seq == 7_000_007
    assert (pong.time_usec, pong.target_system, pong.target_component) == (42_000, 255, 190)


def test_a_timesync_answer_at_boot_is_not_taken_for_a_request():
    # at t = 0 our simulated time is 0 ns; a tc1 of 0 would make the answer a request
    vehicle = Vehicle(load_airframe("sih-quadx"))
    config = SitlWireConfig(api_local_port=0, gcs_local_port=0, api_port=9, gcs_port=9)
    with (
        SitlServer(vehicle, config) as server,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw,
    ):
        raw.settimeout(2.0)
        mav = ml.MAVLink(None, 245, 190)
        raw.sendto(
            mav.timesync_encode(0, 123_456_789).pack(mav), ("127.0.0.1", server.local_ports["api"])
        )
        server.poll(1.0)
        assert server.t_us == 0
        parser = ml.MAVLink(None)
        replies = []
        while not replies:
            data, _ = raw.recvfrom(65535)
            replies = [m for m in parser.parse_buffer(data) or []
                       if m.get_type() == "TIMESYNC" and m.ts1 == 123_456_789]  # fmt: skip
        assert replies[0].tc1 > 0


def test_arm_takeoff_and_land_acks_as_px4(start_sitl, peers):
    sitl = start_sitl("--speed", "4")
    gcs = peers(sitl.gcs_port)
    gcs.wait("SYS_STATUS", 10.0, lambda m: m.onboard_control_sensors_health & 0x10000000)
    gcs.wait("HOME_POSITION", 5.0)
    gcs.command_long(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert gcs.acks(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1) == [ml.MAV_RESULT_ACCEPTED]
    nan = math.nan
    gcs.command_long(ml.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, nan)  # as the reference
    assert gcs.acks(ml.MAV_CMD_NAV_TAKEOFF, 1) == [ml.MAV_RESULT_ACCEPTED]
    gcs.wait("STATUSTEXT", condition=lambda m: m.text.startswith("Using default takeoff"))
    gcs.wait("EXTENDED_SYS_STATE", 10.0, lambda m: m.landed_state == ml.MAV_LANDED_STATE_IN_AIR)
    pos = gcs.wait("GLOBAL_POSITION_INT", 20.0, lambda m: m.relative_alt > 2200)
    assert pos.relative_alt < 2900
    gcs.command_long(ml.MAV_CMD_NAV_LAND, 0, 0, 0, nan, nan, nan, nan)
    assert gcs.acks(ml.MAV_CMD_NAV_LAND, 1) == [ml.MAV_RESULT_ACCEPTED]
    gcs.wait("HEARTBEAT", condition=lambda m: m.custom_mode == 0x6040000)  # AUTO.LAND
    gcs.wait("STATUSTEXT", 30.0, lambda m: m.text.startswith("Disarmed by landing"))


def test_garbage_datagrams_do_not_stop_the_sitl(start_sitl, peers):
    sitl = start_sitl()
    gcs = peers(sitl.gcs_port)
    valid = ml.MAVLink(None, 255, 190)
    frame = valid.command_long_encode(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0).pack(valid)
    bad_crc = frame[:-2] + bytes([frame[-2] ^ 0xFF, frame[-1]])
    # a well-formed frame of an id no dialect knows (its CRC cannot be checked)
    unknown = bytes([0xFD, 3, 0, 0, 0, 255, 190, 0x0F, 0x27, 0, 1, 2, 3, 0xAB, 0xCD])
    junk = [
        b"",
        b"\x00",
        b"hello, autopilot",
        bytes(range(256)) * 4,
        frame[: len(frame) // 2],
        bad_crc,
        unknown,
        b"\xfd" * 300,
        b"\xfe\x09" + bytes(20),  # a MAVLink 1 header with nonsense
        frame + b"\xfd\x01",  # a good frame followed by a cut one
    ]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        for _ in range(20):
            for datagram in junk:
                raw.sendto(datagram, ("127.0.0.1", sitl.gcs_local_port))
        # NaN in every parameter of every command we handle
        for command in (400, 176, 22, 21, 511, 510, 512, 520, 519, 410, 20):
            nan_cmd = valid.command_long_encode(1, 1, command, 0, *[math.nan] * 7).pack(valid)
            raw.sendto(nan_cmd, ("127.0.0.1", sitl.gcs_local_port))
    time.sleep(0.5)
    assert sitl.proc.poll() is None
    gcs.collect(0.3)
    gcs.command_long(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    gcs.wait("AUTOPILOT_VERSION")
    sitl.stop()
    counters = sitl.counters()
    assert counters.get("bad_crc", 0) >= 20
    assert counters.get("truncated", 0) >= 20
    assert counters.get("unknown_message", 0) >= 20
    assert counters.get("bad_prefix", 0) >= 20
    assert counters.get("handler_error", 0) == 0
    assert counters.get("encode_error", 0) == 0


def test_malformed_input_is_counted_by_reason_in_process(tmp_path):
    """The same, with the server in this process: exact counts, one datagram at a time."""
    vehicle = Vehicle(load_airframe("sih-quadx"))
    config = SitlWireConfig(api_local_port=0, gcs_local_port=0, api_port=9, gcs_port=9)
    with (
        SitlServer(vehicle, config) as server,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw,
    ):
        port = server.local_ports["gcs"]
        mav = ml.MAVLink(None, 255, 190)
        frame = mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav)

        def send(datagram: bytes) -> None:
            raw.sendto(datagram, ("127.0.0.1", port))
            deadline = time.monotonic() + 2.0
            while not server.poll(0.05) and time.monotonic() < deadline:
                pass

        send(frame[:-2] + b"\x00\x00")
        send(frame[:7])
        send(b"\x01\x02\x03 not mavlink")
        send(mav.command_long_encode(1, 1, 400, 0, *[math.nan] * 7).pack(mav))
        send(mav.command_long_encode(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav))
        c = server.counters
        assert c["datagram"] == 5
        assert c["bad_crc"] == 1
        assert c["truncated"] == 1
        assert c["bad_prefix"] >= 1
        assert c["not_for_us"] == 1
        assert c["handler_error"] == 0
        assert server.peers["gcs"] is not None  # the valid frames taught it the peer
    vehicle.close()


def _lockstep_flight(peer, until_s: float) -> int:
    """A scripted lockstep peer: answer every ODOMETRY at once with an attitude setpoint
    stamped with its time; arm at 2.2 s, OFFBOARD at 2.4 s, climb, then tilt. Returns the
    number of ticks answered."""
    armed = offboard = False
    answered = 0
    while True:
        odo = peer.wait("ODOMETRY", 10.0)
        t_ms = odo.time_usec // 1000
        t = t_ms / 1000.0
        if t >= until_s:
            return answered
        if t >= 2.2 and not armed:
            peer.command_long(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            armed = True
        if t >= 2.4 and not offboard:
            _set_offboard(peer)
            offboard = True
        thrust = HOVER_THRUST * (1.3 if t < 3.5 else 1.0)
        roll = math.radians(8.0) if t > 4.0 else 0.0
        q = [math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0]
        peer.mav.set_attitude_target_send(t_ms, 1, 1, 0b111, q, 0, 0, 0, thrust)
        answered += 1


def test_lockstep_runs_with_the_same_seed_and_peer_give_identical_truth_logs(
    start_sitl, peers, tmp_path
):
    logs = []
    for run in range(2):
        log = tmp_path / f"truth-{run}.csv"
        sitl = start_sitl(
            "--lockstep", "--seed", "7", "--duration", "5.5", "--truth-log", str(log),
            "--wind", "constant:0.3,-0.2,0", "--no-gcs",
        )  # fmt: skip
        api = peers(sitl.api_port)
        ticks = _lockstep_flight(api, until_s=5.5)
        assert ticks >= 540  # one answer per 10 ms tick
        sitl.proc.wait(timeout=30)  # --duration: it stops by itself
        sitl.stop()
        counters = sitl.counters()
        assert counters.get("lockstep_timeout", 0) == 0
        logs.append(log.read_bytes())
    assert logs[0] == logs[1]
    truth = read_truth_log(tmp_path / "truth-0.csv")
    assert truth["armed"][-1] == 1.0
    assert truth["custom_main"][-1] == 6.0  # OFFBOARD
    assert truth["pos_d_m"][-1] < -0.5  # it flew


def test_lockstep_waits_for_the_peer_and_times_out_once_it_has_answered(start_sitl, peers):
    sitl = start_sitl("--lockstep", "--lockstep-timeout", "0.4", "--no-gcs")
    api = peers(sitl.api_port)
    first = api.wait("ODOMETRY")
    # before any answer it waits: the same tick is re-sent every 0.5 s wall
    stamps = {m.time_usec for m in api.collect(1.2) if m.get_type() == "ODOMETRY"}
    assert stamps == {first.time_usec}
    _attitude_setpoint(api, 0.0, first.time_usec // 1000)
    second = api.wait("ODOMETRY", condition=lambda m: m.time_usec > first.time_usec)
    assert second.time_usec - first.time_usec == 10_000  # one tick of 10 ms
    # no answer now: after the timeout (0.4 s wall) it advances anyway
    later = api.wait("ODOMETRY", 30.0, lambda m: m.time_usec > second.time_usec)  # hang guard
    assert later.time_usec == second.time_usec + 10_000
    sitl.stop()
    assert sitl.counters().get("lockstep_timeout", 0) >= 1


class _RecordingVehicle:
    """The real vehicle, with every setpoint call recorded (name, args)."""

    def __init__(self, vehicle: Vehicle) -> None:
        self._vehicle = self.wrapped = vehicle
        self.calls: list[tuple[str, tuple]] = []

    def __getattr__(self, name: str):
        attr = getattr(self._vehicle, name)
        if name.startswith("set_"):

            def record(*args):
                self.calls.append((name, args))
                return attr(*args)

            return record
        return attr


def test_setpoints_reach_the_vehicle_decoded_with_px4_semantics():
    vehicle = _RecordingVehicle(Vehicle(load_airframe("sih-quadx")))
    config = SitlWireConfig(api_local_port=0, gcs_local_port=0, api_port=9, gcs_port=9)
    with (
        SitlServer(vehicle, config) as server,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw,
    ):
        port = server.local_ports["api"]
        mav = ml.MAVLink(None, 245, 190)

        def send(msg) -> list:
            vehicle.calls.clear()
            raw.sendto(msg.pack(mav) if not isinstance(msg, bytes) else msg, ("127.0.0.1", port))
            deadline = time.monotonic() + 2.0
            while not server.poll(0.05) and time.monotonic() < deadline:
                pass
            return list(vehicle.calls)

        # attitude + thrust, and a yaw rate (roll / pitch rates ignored)
        (name, (q, rates, thrust)), = send(
            mav.set_attitude_target_encode(10, 1, 1, 0b011, [1, 0, 0, 0], 0, 0, 0.3, 0.55)
        )  # fmt: skip
        assert name == "set_attitude_target" and q == (1, 0, 0, 0)
        assert math.isnan(rates[0]) and math.isnan(rates[1]) and rates[2] == pytest.approx(0.3)
        assert thrust == pytest.approx(0.55)
        # rates + thrust when the attitude is ignored
        (_, (q, rates, thrust)), = send(
            mav.set_attitude_target_encode(20, 1, 0, 128, [1, 0, 0, 0], 0.1, -0.2, 0.3, 0.4)
        )  # fmt: skip
        assert q is None and rates == pytest.approx((0.1, -0.2, 0.3))
        # MAVLink 2 extension thrust_body (type_mask bit 32): multicopter thrust = -z
        base = mav.set_attitude_target_encode(30, 1, 1, 32 | 7, [1, 0, 0, 0], 0, 0, 0, 0.0)
        payload = struct.pack("<I4f4fBBB", 30, 1, 0, 0, 0, 0, 0, 0, 0.0, 1, 1, 32 | 7)
        frame = base._pack(mav, base.crc_extra, payload + struct.pack("<3f", 0, 0, -0.6))
        ((_, (_, _, thrust)),) = send(frame)
        assert thrust == pytest.approx(0.6)
        # neither attitude nor rates: dropped, as PX4
        assert (
            send(mav.set_attitude_target_encode(40, 1, 1, 128 | 1, [1, 0, 0, 0], 0, 0, 0, 0.5))
            == []
        )
        assert server.counters["invalid_setpoint"] == 1
        # another system's setpoint is not ours
        assert send(mav.set_attitude_target_encode(50, 2, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5)) == []
        assert server.counters["not_for_us"] == 1

        # position + yaw in MAV_FRAME_LOCAL_NED, velocity / acceleration / yaw rate ignored
        mask = 8 | 16 | 32 | 64 | 128 | 256 | 2048
        (name, (pos, vel, acc, yaw, yaw_rate)), = send(
            mav.set_position_target_local_ned_encode(60, 1, 1, 1, mask, 1, 2, -3, 0, 0, 0, 0, 0, 0, 0.5, 0)
        )  # fmt: skip
        assert name == "set_position_target_local_ned"
        assert pos == (1, 2, -3) and all(math.isnan(v) for v in (*vel, *acc, yaw_rate))
        assert yaw == pytest.approx(0.5)
        # an unsupported frame is refused with PX4's statustext
        assert (
            send(
                mav.set_position_target_local_ned_encode(
                    70, 1, 1, 6, 0, 1, 2, -3, 0, 0, 0, 0, 0, 0, 0, 0
                )
            )
            == []
        )
        # actuator controls: no handler on PX4 1.14 and later, ignored as there
        actuator = mav.set_actuator_control_target_encode(
            80_000, 0, 1, 1, [0.1, -0.1, 0.05, 0.6, 0, 0, 0, 0]
        )
        assert send(actuator) == [] and server.counters["ignored"] == 1
        # taken when asked for (`--accept-actuator-setpoints`, the torque mode): group 0 is
        # roll, pitch, yaw torque and thrust (PX4 < 1.14)
        vehicle.wrapped.accept_actuator_setpoints = True
        (name, (torque, thrust)), = send(
            mav.set_actuator_control_target_encode(80_000, 0, 1, 1, [0.1, -0.1, 0.05, 0.6, 0, 0, 0, 0])
        )  # fmt: skip
        assert name == "set_actuator_control_target"
        assert torque == pytest.approx((0.1, -0.1, 0.05)) and thrust == pytest.approx(0.6)
        assert server.counters["handler_error"] == 0
    vehicle.close()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_the_sitl_cleanly_with_its_truth_log_closed(
    start_sitl, peers, tmp_path, sig
):
    log = tmp_path / "truth.csv"
    sitl = start_sitl("--truth-log", str(log), "--speed", "4")
    peers(sitl.api_port).wait("ODOMETRY", condition=lambda m: m.time_usec > 1_000_000)
    sitl.proc.send_signal(sig)
    assert sitl.proc.wait(timeout=10) == 0
    truth = read_truth_log(log)
    assert truth["t_s"][-1] > 1.0
    assert log.read_text().endswith("\n")  # flushed and closed: no cut row


def test_a_stop_request_ends_a_lockstep_wait_for_the_peer_at_once():
    # waiting in select() for an answer that never comes: the request (what the SIGINT
    # handler calls) must wake it, not the re-send (30 s here) or the lockstep timeout
    vehicle = Vehicle(load_airframe("sih-quadx"))
    config = SitlWireConfig(api_local_port=0, gcs_local_port=0, api_port=9, gcs_port=9,
                            lockstep=True, lockstep_timeout_s=60.0, lockstep_resend_s=30.0)  # fmt: skip
    with SitlServer(vehicle, config) as server:
        serving = threading.Thread(target=server.run)
        serving.start()
        time.sleep(0.1)  # in its wait: no peer answers
        server.request_stop()
        serving.join(timeout=10.0)  # a third of the re-send: woken, however busy the machine
        assert not serving.is_alive()


class _TickingClock:
    """Each reading 1 ms after the one before: how long a loop spun is how often it read."""

    def __init__(self) -> None:
        self.t = 0.0
        self.reads = 0

    def __call__(self) -> float:
        self.t += 0.001
        self.reads += 1
        return self.t


def test_a_lockstep_vehicle_stops_spinning_for_a_while_after_a_wait_outlasts_its_spin():
    """A peer that does not answer within ``lockstep_spin_s``: that wait spins, then the
    next SPIN_BACKOFF_WAITS waits do not spin at all (a starved peer gets the CPU back),
    then waits spin again."""
    vehicle = Vehicle(load_airframe("sih-quadx"))
    config = SitlWireConfig(api_local_port=0, gcs_local_port=0, api_port=9, gcs_port=9,
                            lockstep=True, lockstep_spin_s=0.005)  # fmt: skip
    clock = _TickingClock()
    with SitlServer(vehicle, config, clock=clock) as server:
        server.tick()

        def spun_reads() -> int:
            server.gate.end_wait()
            now = clock()
            server.gate.start_wait(now)
            before = clock.reads
            assert server._spin_for_answer(now) is False  # nothing comes from port 9
            return clock.reads - before

        assert spun_reads() >= 4  # spun until 5 ms after the wait began
        assert [spun_reads() for _ in range(SPIN_BACKOFF_WAITS)] == [0] * SPIN_BACKOFF_WAITS
        assert spun_reads() >= 4  # spins again once the backoff is over


def test_lockstep_gate_waits_for_an_echo_of_the_awaited_tick():
    """The pure handshake (sitl_plant.lockstep), no sockets: wall times are passed in."""
    gate = LockstepGate(timeout_s=2.0, resend_s=0.5)
    gate.sent(0, awaits_answer=True)
    assert not gate.answered
    gate.start_wait(100.0)
    assert not gate.timed_out(200.0)  # no timeout before the peer's first answer
    assert gate.due_resend(100.6) and not gate.due_resend(100.7)
    assert gate.answer(10) is GateEvent.FUTURE  # later than any tick sent: not an echo
    assert gate.answer(0) is GateEvent.ANSWERED and gate.answered
    gate.end_wait()
    gate.sent(10, awaits_answer=False)  # a tick without ODOMETRY needs no answer
    assert gate.answered
    gate.sent(20, awaits_answer=True)
    assert gate.answer(0) is GateEvent.STALE and not gate.answered
    gate.start_wait(300.0)
    assert gate.deadline_s() == pytest.approx(300.5)
    assert not gate.timed_out(301.9)
    assert gate.timed_out(302.0) and gate.answered and gate.timeouts == 1
