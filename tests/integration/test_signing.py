"""MAVLink 2 signing end to end (docs/signing.md): the SITL vehicle and the offboard link
sign what they send and drop what is not signed with their key, by reason; a signed
flight flies as an unsigned one; a stranger on the vehicle's port (unsigned commands,
setpoints and parameters, frames signed with another key, replays of captured signed
frames) changes nothing and is counted exactly.

In-process tests drive ``SitlServer`` / ``MavLink`` over loopback UDP one datagram at a
time (exact counts, milliseconds); the flights run the SITL as a subprocess in lockstep.
Every wait is bounded.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import re
import select
import socket
import struct
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as ml

from mission.airframes import load_airframe
from mission.config import load_mission
from mission.offboard_run import run_offboard
from mission.signing import SigningKey, key_from_text
from mission.sitl_run import run_with_sitl, truth_figures
from offboard.link import LinkEvent, LinkSigning, MavLink
from offboard.telemetry import StateEstimator
from sitl_plant.mavlink.config import SitlWireConfig
from sitl_plant.mavlink.protocol import WireEvent
from sitl_plant.mavlink.server import SitlServer
from sitl_plant.mavlink.signing import SignatureCheck, signing_timestamp_now
from sitl_plant.truth_log import read_truth_log
from sitl_plant.vehicle import Vehicle
from tests.helpers.ports import free_udp_ports
from tests.helpers.scripted_clock import Clock

pytestmark = pytest.mark.integration

PASSPHRASE = "flmpc signing test passphrase"
KEY = key_from_text(PASSPHRASE, "test", "test")
WRONG_KEY = hashlib.sha256(b"a stranger's guess").digest()
OFFBOARD_IDS = (245, 191)  # the offboard process's system / component
GCS_IDS = (255, 190)
PX4_OFFBOARD_MAIN = 6
PX4_AUTO_LAND = (4 << 16) | (6 << 24)
LOOPBACK = "127.0.0.1"
FLIGHT_S = 8.0
RMSE_TOLERANCE = 0.10  # relative: signing must not change the flight


# -- frames ---------------------------------------------------------------------------------


def sender(
    key: bytes | None, ids: tuple[int, int] = OFFBOARD_IDS, link_id: int = 0, ts: int | None = None
) -> ml.MAVLink:
    """A pymavlink encoder as system / component ``ids``, signing with ``key`` if given."""
    mav = ml.MAVLink(None, *ids)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = signing_timestamp_now() if ts is None else ts
    return mav


def walk(datagram: bytes) -> Iterator[tuple[int, bytes, bytes]]:
    """``(msg_id, payload, frame)`` of each MAVLink 2 frame of a datagram (no CRC check:
    the sniffer only needs to find frames, cheaply)."""
    i = 0
    while i + 12 <= len(datagram) and datagram[i] == 0xFD:
        length, flags = datagram[i + 1], datagram[i + 2]
        end = i + 12 + length + (13 if flags & 1 else 0)
        msg_id = datagram[i + 7] | datagram[i + 8] << 8 | datagram[i + 9] << 16
        yield msg_id, datagram[i + 10 : i + 10 + length], datagram[i:end]
        i = end


def signature_ok(frame: bytes, key: bytes) -> bool:
    return hashlib.sha256(key + frame[:-6]).digest()[:6] == frame[-6:]


def frame_timestamp(frame: bytes) -> int:
    return int.from_bytes(frame[-12:-6], "little")


# -- the server in this process -----------------------------------------------------------


@dataclass
class Bench:
    """A signed ``SitlServer`` in this process with sockets where its links send, and a
    stranger's socket."""

    server: SitlServer
    api: socket.socket  # where the api link sends (the offboard side)
    gcs: socket.socket
    stranger: socket.socket
    warnings: list[str] = field(default_factory=list)
    clock: Clock = field(default_factory=Clock)

    def port(self, link: str) -> int:
        return self.server.local_ports[link]

    def send(self, data: bytes, link: str = "api", sock: socket.socket | None = None) -> None:
        """One datagram to the server's ``link`` port, handled before returning."""
        (sock or self.api).sendto(data, (LOOPBACK, self.port(link)))
        deadline = time.monotonic() + 2.0
        while not self.server.poll(0.05) and time.monotonic() < deadline:
            pass

    def drain(self, sock: socket.socket, wait_s: float = 0.1) -> list[bytes]:
        """Every frame that reached ``sock`` within ``wait_s`` (wall)."""
        out: list[bytes] = []
        deadline = time.monotonic() + wait_s
        while (left := deadline - time.monotonic()) > 0:
            ready, _, _ = select.select([sock], [], [], left)
            if not ready:
                break
            data, _ = sock.recvfrom(65535)
            out += [frame for _, _, frame in walk(data)]
        return out


def _socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((LOOPBACK, 0))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    return sock


@pytest.fixture
def bench(request: pytest.FixtureRequest) -> Iterator[Bench]:
    lockstep = bool(getattr(request, "param", False))
    vehicle = Vehicle(load_airframe("sih-quadx"), control_rate_hz=500.0)
    api, gcs, stranger = _socket(), _socket(), _socket()
    config = SitlWireConfig(
        api_local_port=0, gcs_local_port=0, api_port=api.getsockname()[1],
        gcs_port=gcs.getsockname()[1], lockstep=lockstep, signing_key=KEY.secret,
        gcs_quiet_in_lockstep=False,
    )  # fmt: skip
    warnings: list[str] = []
    clock = Clock()  # the drop warnings' rate limit counts on it
    server = SitlServer(vehicle, config, warn=warnings.append, clock=clock)
    try:
        yield Bench(server, api, gcs, stranger, warnings, clock)
    finally:
        server.close()
        vehicle.close()
        for sock in (api, gcs, stranger):
            sock.close()


def test_that_a_vehicle_with_a_key_signs_every_frame_with_one_link_id_per_link(bench):
    wall_now = signing_timestamp_now()
    for _ in range(20):
        bench.server.tick(4000)
    for sock, link_id in ((bench.api, 0), (bench.gcs, 1)):
        frames = bench.drain(sock)
        assert len(frames) > 30
        assert all(f[2] & ml.MAVLINK_IFLAG_SIGNED for f in frames)
        assert all(signature_ok(f, KEY.secret) for f in frames)
        assert {f[-13] for f in frames} == {link_id}
        stamps = [frame_timestamp(f) for f in frames]
        assert all(b > a for a, b in itertools.pairwise(stamps))  # per link
        # from the wall clock (10 us units): not before the test began, not after now
        assert wall_now - 2 * 100_000 < stamps[0] <= signing_timestamp_now()
    # an independent check: pymavlink with the key takes them as signed
    rx = sender(KEY.secret, (1, 1))
    for _ in range(10):
        bench.server.tick(4000)
    msgs = [rx.decode(bytearray(f)) for f in bench.drain(bench.api)]
    assert msgs and all(m._signed for m in msgs)


def test_that_unsigned_and_wrongly_signed_commands_are_dropped_and_counted_by_reason(bench):
    server, c = bench.server, bench.server.counters
    while server.t_us < 2_500_000:  # past the arming checks' settle time
        server.tick(4000)
    bench.drain(bench.api)
    thr_max = server.vehicle.params.get("MPC_THR_MAX")
    stranger, wrong = sender(None, GCS_IDS), sender(WRONG_KEY, GCS_IDS)
    arm = (1, 1, ml.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 21196, 0, 0, 0, 0, 0)
    for mav in (stranger, wrong):
        for msg in (
            mav.command_long_encode(*arm),
            mav.command_int_encode(1, 1, 0, ml.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 1, 21196, 0, 0, 0, 0, 0),
            mav.set_mode_encode(1, 1, PX4_AUTO_LAND),
            mav.param_set_encode(1, 1, b"MPC_THR_MAX", 0.0, ml.MAV_PARAM_TYPE_REAL32),
            mav.set_position_target_local_ned_encode(0, 1, 1, 1, 0, 0, 0, -5, 0, 0, 0, 0, 0, 0, 0, 0),
            mav.set_actuator_control_target_encode(0, 0, 1, 1, [0, 0, 0, 0.9, 0, 0, 0, 0]),
            mav.setup_signing_encode(1, 1, [0] * 32, 0),  # "turn signing off"
            mav.request_data_stream_encode(1, 1, 0, 10, 1),  # any other message
        ):  # fmt: skip
            bench.send(msg.pack(mav), sock=bench.stranger)
    assert c[WireEvent.UNSIGNED] == 8
    assert c[WireEvent.BAD_SIGNATURE] == 8
    assert c[WireEvent.MESSAGE] == 0  # nothing reached a handler
    assert not server.vehicle.status.armed
    assert server.vehicle.params.get("MPC_THR_MAX") == thr_max
    assert bench.drain(bench.stranger) == []  # no ACK, no PARAM_VALUE, no telemetry: silence
    assert server.peers["api"] is None  # still sending to the configured address
    # the same command signed with the key: armed, and the ACK goes out signed
    good = sender(KEY.secret)
    bench.send(good.command_long_encode(*arm).pack(good))
    assert server.vehicle.status.armed
    acks = [
        f
        for mid, _, f in walk(b"".join(bench.drain(bench.api)))
        if mid == ml.MAVLINK_MSG_ID_COMMAND_ACK
    ]
    assert acks and signature_ok(acks[0], KEY.secret)
    assert c[WireEvent.SIGNED] == 1


def test_that_unsigned_heartbeat_and_radio_status_pass_but_move_no_peer(bench):
    stranger = sender(None, GCS_IDS)
    bench.send(stranger.heartbeat_encode(6, 8, 0, 0, 4).pack(stranger), "gcs", bench.stranger)
    bench.send(
        stranger.radio_status_encode(200, 190, 100, 50, 40, 0, 0).pack(stranger),
        "gcs",
        bench.stranger,
    )
    c = bench.server.counters
    assert c[WireEvent.UNSIGNED_ALLOWED] == 2 and c[WireEvent.UNSIGNED] == 0
    assert bench.server.peers["gcs"] is None  # telemetry is not redirected to the stranger
    # MAVLink 1 frames cannot be signed: a MAVLink 1 command is unsigned
    v1 = sender(None, GCS_IDS)
    frame = v1.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(v1, force_mavlink1=True)
    bench.send(frame, "gcs", bench.stranger)
    assert c[WireEvent.UNSIGNED] == 1


def test_that_a_replayed_frame_is_dropped_and_a_forged_one_cannot_lock_the_stream(bench):
    c = bench.server.counters
    good = sender(KEY.secret)
    frame = good.command_long_encode(
        1, 1, ml.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0
    ).pack(good)
    bench.send(frame)
    bench.send(frame)  # the very same bytes again
    bench.send(frame, "gcs")  # on the other link: one stream table for the vehicle
    assert (c[WireEvent.SIGNED], c[WireEvent.REPLAYED]) == (1, 2)
    # a frame on the same stream (link 0, 245/191) signed with another key and a far
    # future timestamp: a bad signature, and the stream's next real frame still passes
    forger = sender(WRONG_KEY, ts=frame_timestamp(frame) + 10**12)
    bench.send(forger.heartbeat_encode(18, 8, 0, 0, 4).pack(forger))
    assert c[WireEvent.BAD_SIGNATURE] == 1
    bench.send(good.heartbeat_encode(18, 8, 0, 0, 4).pack(good))
    assert c[WireEvent.SIGNED] == 2
    # a new stream whose first frame is more than a minute old: stale, as a replay
    old = sender(KEY.secret, link_id=7, ts=signing_timestamp_now() - 61 * 100_000)
    bench.send(old.heartbeat_encode(18, 8, 0, 0, 4).pack(old))
    assert c[WireEvent.REPLAYED] == 3
    assert any("replayed" in w for w in bench.warnings)


def test_that_pymavlink_rejects_a_replay_on_its_own_too():
    """What the brief asked to verify: pymavlink's receive check (secret_key set) drops a
    frame whose timestamp is not newer than its stream's. (It records the timestamp
    before it checks the signature, so one forged frame with a far-future timestamp
    locks the stream out; hence our own check, tested above.)"""
    tx, rx = sender(KEY.secret), sender(KEY.secret, (1, 1))
    rx.robust_parsing = True
    frame = tx.heartbeat_encode(18, 8, 0, 0, 4).pack(tx)
    assert [m.get_type() for m in rx.parse_buffer(frame)] == ["HEARTBEAT"]
    (again,) = rx.parse_buffer(frame)
    assert again.get_type() == "BAD_DATA" and "signature" in again.reason


def test_that_the_signature_check_follows_the_c_library_order():
    """Signature first (a frame with a wrong key never touches the stream table), then
    the timestamp against the stream's last; only accepted frames raise the floor."""
    now_s = 1.7e9
    check = SignatureCheck(KEY.secret, wall=lambda: now_s)
    ts = signing_timestamp_now(now_s)
    good, bad = sender(KEY.secret, ts=ts), sender(WRONG_KEY, ts=ts + 10**9)
    hb = (18, 8, 0, 0, 4)
    assert check.check(bad.heartbeat_encode(*hb).pack(bad)) is WireEvent.BAD_SIGNATURE
    assert check.streams == {}
    first = good.heartbeat_encode(*hb).pack(good)
    assert check.check(first) is WireEvent.SIGNED
    assert check.check(first) is WireEvent.REPLAYED
    assert check.check(good.heartbeat_encode(*hb).pack(good)) is WireEvent.SIGNED
    assert check.streams == {(0, 245, 191): ts + 1}
    ahead = sender(KEY.secret, link_id=3, ts=ts + 500_000)  # a peer 5 s ahead of us
    assert check.check(ahead.heartbeat_encode(*hb).pack(ahead)) is WireEvent.SIGNED
    assert check.timestamp_floor() == ts + 500_000  # our next frames will not be older


@pytest.mark.parametrize("bench", [True], indirect=True)
def test_that_the_lockstep_gate_opens_only_for_a_signed_answer(bench):
    server = bench.server
    server.tick()
    t_ms = server.time_boot_ms
    assert not server.gate.answered

    def answer(mav: ml.MAVLink, stamp_ms: int = t_ms) -> bytes:
        return mav.set_attitude_target_encode(stamp_ms, 1, 1, 0, [1, 0, 0, 0], 0, 0, 0, 0.5).pack(
            mav
        )

    bench.send(answer(sender(None)))
    bench.send(answer(sender(WRONG_KEY)))
    assert not server.gate.answered
    good = sender(KEY.secret)
    captured = answer(good)
    bench.send(captured)
    assert server.gate.answered
    server.gate.end_wait()
    server.tick()
    bench.send(captured)  # last tick's signed answer, replayed: no answer to this tick
    bench.send(answer(sender(None), server.time_boot_ms))
    assert not server.gate.answered
    c = server.counters
    assert (c[WireEvent.UNSIGNED], c[WireEvent.BAD_SIGNATURE], c[WireEvent.REPLAYED]) == (2, 1, 1)


def test_that_drop_warnings_are_rate_limited_per_reason_and_never_show_the_key(bench):
    stranger, wrong = sender(None, GCS_IDS), sender(WRONG_KEY, GCS_IDS)
    disarm = stranger.command_long_encode(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
    for _ in range(30):
        bench.send(disarm.pack(stranger))
        bench.clock.t += 0.01  # 30 drops in 0.3 s
    bench.send(wrong.command_long_encode(1, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0).pack(wrong))
    unsigned = [w for w in bench.warnings if "dropped an unsigned frame" in w]
    bad = [w for w in bench.warnings if "dropped a frame with a bad signature" in w]
    assert len(unsigned) == 1  # at most one a second
    assert len(bad) == 1 and len(bench.warnings) == len(unsigned) + 1
    first = bench.warnings[0]
    assert "COMMAND_LONG from 127.0.0.1:" in first and "system 255 component 190, api link" in first
    bench.clock.t += 1.0
    bench.send(disarm.pack(stranger))
    unsigned = [w for w in bench.warnings if "dropped an unsigned frame" in w]
    suppressed = [int(m) for w in unsigned for m in re.findall(r"\((\d+) more since the last", w)]
    assert len(unsigned) == 2 and suppressed == [29]  # every drop warned or counted
    text = "\n".join(bench.warnings)
    assert KEY.as_hex() not in text and PASSPHRASE not in text


def test_that_signing_timestamps_never_go_back_across_a_restart(bench):
    for _ in range(10):
        bench.server.tick(4000)
    last = max(frame_timestamp(f) for f in bench.drain(bench.api) + bench.drain(bench.gcs))
    stored = bench.server.signing_timestamp
    assert stored > last
    # the next run starts past it even if the wall clock is behind (e.g. 10 s in the past)
    future = stored + 10 * 100_000
    vehicle = Vehicle(load_airframe("sih-quadx"), control_rate_hz=500.0)
    config = SitlWireConfig(
        api_local_port=0, gcs_enabled=False, api_port=bench.api.getsockname()[1],
        signing_key=KEY.secret, signing_initial_timestamp=future,
    )  # fmt: skip
    with SitlServer(vehicle, config) as again:
        again.tick(4000)
        first = min(frame_timestamp(f) for f in bench.drain(bench.api))
    vehicle.close()
    assert first >= future


def test_that_the_wire_config_and_the_link_config_never_show_the_key():
    config = SitlWireConfig(signing_key=KEY.secret)
    signing = LinkSigning(KEY.secret)
    for text in (repr(config), str(config), repr(signing), str(signing), repr(KEY), str(KEY)):
        assert KEY.as_hex() not in text and repr(KEY.secret) not in text and PASSPHRASE not in text
    with pytest.raises(ValueError, match="32 bytes") as info:
        SitlWireConfig(signing_key=b"short secret")
    assert "short secret" not in str(info.value)


# -- the offboard link -----------------------------------------------------------------------


def test_that_the_offboard_link_signs_and_drops_unsigned_or_forged_telemetry():
    """A fake vehicle on loopback: what the link sends is signed; what it receives is
    used only when signed with the key (``require_signed``), counted by reason."""
    link = MavLink(f"udpin://{LOOPBACK}:0", StateEstimator(), signing=LinkSigning(KEY.secret))
    port = link.local_port
    vehicle = _socket()
    try:
        vehicle_mav, stranger, wrong = (
            sender(KEY.secret, (1, 1)),
            sender(None, (1, 1)),
            sender(WRONG_KEY, (1, 1)),
        )

        def deliver(mav: ml.MAVLink, msg: Any) -> list[Any]:
            vehicle.sendto(msg.pack(mav), (LOOPBACK, port))
            return link.poll(0.5)

        hb = (2, 12, 0x1D, 0x3040000, 3, 3)
        assert deliver(stranger, stranger.heartbeat_encode(*hb)) == []
        assert deliver(wrong, wrong.heartbeat_encode(*hb)) == []
        assert link.target_system == 0  # no vehicle learnt from either
        (event,) = deliver(vehicle_mav, vehicle_mav.heartbeat_encode(*hb))
        assert event.system_id == 1 and link.target_system == 1
        odo = (
            0,
            1,
            1,
            0,
            0,
            -5,
            [1, 0, 0, 0],
            0,
            0,
            0,
            0,
            0,
            0,
            [math.nan] * 21,
            [math.nan] * 21,
            0,
            8,
            0,
        )
        replay = vehicle_mav.odometry_encode(1_000_000, *odo[1:]).pack(vehicle_mav)
        vehicle.sendto(replay, (LOOPBACK, port))
        assert len(link.poll(0.5)) == 1
        vehicle.sendto(replay, (LOOPBACK, port))
        assert deliver(stranger, stranger.odometry_encode(2_000_000, *odo[1:])) == []
        c = link.counters
        assert (c[LinkEvent.UNSIGNED], c[LinkEvent.BAD_SIGNATURE], c[LinkEvent.REPLAYED]) == (
            2,
            1,
            1,
        )
        assert c[LinkEvent.SIGNED] == 2
        # what the link sends is signed with the key, from link id 0
        link._next_heartbeat_s = -math.inf  # due now
        link.heartbeat_if_due()
        link.send_command_long(ml.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
        sent = []
        deadline = time.monotonic() + 2.0
        while len(sent) < 2 and time.monotonic() < deadline:
            if select.select([vehicle], [], [], 0.1)[0]:
                sent += [f for _, _, f in walk(vehicle.recvfrom(65535)[0])]
        assert len(sent) >= 2 and all(signature_ok(f, KEY.secret) and f[-13] == 0 for f in sent)
        assert "signing" in link.link_figures() and KEY.as_hex() not in repr(link.link_figures())
    finally:
        link.close()
        vehicle.close()


# -- flights -----------------------------------------------------------------------------------


def _no_key_material(directory: Path, key: SigningKey = KEY) -> None:
    """No file of a run holds the key (raw, hex) or the passphrase."""
    needles = (
        key.secret,
        key.as_hex().encode(),
        key.as_hex().upper().encode(),
        PASSPHRASE.encode(),
    )
    for path in directory.rglob("*"):
        if path.is_file():
            data = path.read_bytes()
            assert not any(n in data for n in needles), f"key material in {path}"


@pytest.fixture(scope="module")
def unsigned_flight(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("unsigned")
    code, summary = run_with_sitl(
        "helix", out, setpoint_mode="torque", duration_s=FLIGHT_S, land_at_end=False
    )
    assert code == 0
    return summary


@pytest.fixture(scope="module")
def signed_flight(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path]:
    out = tmp_path_factory.mktemp("signed")
    code, summary = run_with_sitl(
        "helix",
        out,
        setpoint_mode="torque",
        duration_s=FLIGHT_S,
        signing_key=KEY,
        land_at_end=False,
    )
    assert code == 0
    return summary, out


def test_that_a_signed_flight_flies_as_an_unsigned_one(unsigned_flight, signed_flight):
    signed, out = signed_flight
    assert signed["telemetry_source"] == unsigned_flight["telemetry_source"] == "truth"
    rmse, reference = signed["rmse_m"]["3d"], unsigned_flight["rmse_m"]["3d"]
    print(f"3D RMSE signed {rmse:.4f} m, unsigned {reference:.4f} m")
    assert abs(rmse - reference) <= RMSE_TOLERANCE * reference, (rmse, reference)
    # every frame both ways was signed and verified; nothing was dropped
    link = signed["link"]["counters"]
    sitl = signed["sitl_counters"]
    assert signed["link"]["signing"] == {
        "enabled": True,
        "require_signed_telemetry": True,
        "link_id": 0,
    }
    assert link["signed"] == link["message"] > 1000
    assert sitl["signed"] == sitl["message"] > 1000
    for counters in (link, sitl):
        assert counters.get("unsigned", 0) == counters.get("bad_signature", 0) == 0
        assert counters.get("replayed", 0) == 0
    assert unsigned_flight["sitl_counters"].get("signed", 0) == 0
    _no_key_material(out)


def test_that_flmpc_run_passes_the_key_in_the_environment_not_on_the_command_line(tmp_path):
    from mission.signing import CHILD_KEY_ENV
    from mission.sitl_run import sitl_child

    mission = load_mission("helix")
    cmd, env = sitl_child(mission, tmp_path / "m.yaml", 14540, tmp_path / "t.csv",
                          lockstep=True, signing_key=KEY, environ={"PATH": "/bin"})  # fmt: skip
    line = " ".join(cmd)
    assert KEY.as_hex() not in line and PASSPHRASE not in line
    assert cmd[-2:] == ["--signing-key-env", CHILD_KEY_ENV]
    assert env[CHILD_KEY_ENV] == KEY.as_hex()
    cmd, env = sitl_child(mission, tmp_path / "m.yaml", 14540, tmp_path / "t.csv",
                          lockstep=True, signing_key=None,
                          environ={CHILD_KEY_ENV: "stale", "FLMPC_SIGNING_KEY": "theirs"})  # fmt: skip
    assert "--signing-key-env" not in cmd
    assert CHILD_KEY_ENV not in env and "FLMPC_SIGNING_KEY" not in env  # unsigned, both sides


# -- a stranger during a signed flight ------------------------------------------------------------


class Sniffer:
    """A man in the middle on the api link: the vehicle sends to ``listen``, which
    forwards to the offboard process from ``upstream``, and back. Keeps the offboard's
    frames (to replay), watches the vehicle's mode and time, and can inject datagrams
    towards the offboard process from the vehicle's apparent address."""

    def __init__(self, offboard_port: int) -> None:
        self.listen, self.upstream = _socket(), _socket()
        self.offboard = (LOOPBACK, offboard_port)
        self.vehicle: tuple[str, int] | None = None
        self.uplink: list[tuple[int, bytes, bytes]] = []  # (msg_id, payload, frame)
        self.offboard_started = threading.Event()
        self.offboard_ended = threading.Event()
        self.odometry_ms = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    @property
    def port(self) -> int:
        return int(self.listen.getsockname()[1])

    def __enter__(self) -> Sniffer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.listen.close()
        self.upstream.close()

    def inject(self, data: bytes) -> None:
        self.upstream.sendto(data, self.offboard)

    def commands(self, command: int) -> list[bytes]:
        return [f for mid, p, f in self.uplink if mid == ml.MAVLINK_MSG_ID_COMMAND_LONG
                and struct.unpack_from("<H", p.ljust(33, b"\0"), 28)[0] == command]  # fmt: skip

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.listen, self.upstream], [], [], 0.05)
            for sock in ready:
                try:
                    data, addr = sock.recvfrom(65535)
                except OSError:
                    continue
                if sock is self.listen:  # vehicle -> offboard
                    self.vehicle = addr
                    self._watch(data)
                    self.upstream.sendto(data, self.offboard)
                elif self.vehicle is not None:  # offboard -> vehicle
                    self.uplink += list(walk(data))
                    self.listen.sendto(data, self.vehicle)

    def _watch(self, data: bytes) -> None:
        for msg_id, payload, _ in walk(data):
            if msg_id == ml.MAVLINK_MSG_ID_ODOMETRY:
                self.odometry_ms = struct.unpack_from("<Q", payload.ljust(8, b"\0"))[0] // 1000
            elif msg_id == ml.MAVLINK_MSG_ID_HEARTBEAT:
                main = (struct.unpack_from("<I", payload.ljust(4, b"\0"))[0] >> 16) & 0xFF
                if main == PX4_OFFBOARD_MAIN:
                    self.offboard_started.set()
                elif self.offboard_started.is_set():
                    self.offboard_ended.set()


@dataclass
class Attack:
    """What the stranger sent, by how the vehicle should count it."""

    unsigned: int = 0
    unsigned_allowed: int = 0
    bad_signature: int = 0
    replayed: int = 0
    telemetry_unsigned: int = 0  # injected towards the offboard process
    telemetry_bad_signature: int = 0
    done_before_offboard_ended: bool = False
    error: BaseException | None = None


def _attack(sniffer: Sniffer, vehicle_port: int, gcs_port: int, attack: Attack) -> None:
    """Once the vehicle is in OFFBOARD: unsigned commands, a zero-thrust tilted attitude
    setpoint answering the current tick, a parameter change; the same signed with a
    wrong key; replays of the offboard process's own signed commands and setpoints;
    forged telemetry towards the offboard process."""
    try:
        if not sniffer.offboard_started.wait(120.0):
            raise AssertionError("the flight never reached OFFBOARD")
        time.sleep(0.1)
        target = (LOOPBACK, vehicle_port)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rogue:

            def send(frame: bytes, where: tuple[str, int] = target) -> None:
                rogue.sendto(frame, where)
                time.sleep(0.005)

            tilt = [math.cos(0.5), math.sin(0.5), 0.0, 0.0]  # 57 deg roll

            def burst(mav: ml.MAVLink) -> list[bytes]:
                return [
                    mav.command_long_encode(1, 1, ml.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0).pack(mav),
                    mav.command_long_encode(1, 1, ml.MAV_CMD_DO_SET_MODE, 0, 1, 4, 6, 0, 0, 0, 0).pack(mav),
                    mav.command_long_encode(1, 1, ml.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav),
                    mav.set_attitude_target_encode(sniffer.odometry_ms, 1, 1, 0, tilt, 0, 0, 0, 0.0).pack(mav),
                    mav.param_set_encode(1, 1, b"MPC_THR_MAX", 0.0, ml.MAV_PARAM_TYPE_REAL32).pack(mav),
                    mav.set_mode_encode(1, 1, PX4_AUTO_LAND).pack(mav),
                ]  # fmt: skip

            for ids in (GCS_IDS, OFFBOARD_IDS):  # a ground station, then posing as the offboard
                for frame in burst(sender(None, ids)) * 2:
                    send(frame)
                    attack.unsigned += 1
            stranger = sender(None, GCS_IDS)
            for _ in range(2):
                send(stranger.heartbeat_encode(6, 8, 0, 0, 4).pack(stranger))
                attack.unsigned_allowed += 1
            # the offboard's own stream, another key, a far-future timestamp
            forger = sender(WRONG_KEY, OFFBOARD_IDS, ts=signing_timestamp_now() + 10**10)
            for frame in burst(forger):
                send(frame)
                attack.bad_signature += 1
            takeoff = sniffer.commands(ml.MAV_CMD_NAV_TAKEOFF)
            arm = sniffer.commands(ml.MAV_CMD_COMPONENT_ARM_DISARM)
            setpoints = [f for mid, _, f in sniffer.uplink[:400]
                         if mid == ml.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET][:3]  # fmt: skip
            assert takeoff and arm and len(setpoints) == 3, "nothing captured to replay"
            for frame in [takeoff[0], arm[0], *setpoints]:
                send(frame)
                attack.replayed += 1
            send(takeoff[0], (LOOPBACK, gcs_port))  # the other link shares the stream table
            attack.replayed += 1
            # forged telemetry to the offboard process, from the vehicle's address:
            # "landed and disarmed, in AUTO.LAND", and a position 30 m away
            fake = sender(None, (1, 1))
            odo = (sniffer.odometry_ms * 1000, 1, 1, 30, 30, -1, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0,
                   [math.nan] * 21, [math.nan] * 21, 0, 8, 0)  # fmt: skip
            for _ in range(3):
                sniffer.inject(fake.heartbeat_encode(2, 12, 1, PX4_AUTO_LAND, 3, 3).pack(fake))
                sniffer.inject(fake.odometry_encode(*odo).pack(fake))
                attack.telemetry_unsigned += 2
            wrong = sender(WRONG_KEY, (1, 1))
            sniffer.inject(wrong.heartbeat_encode(2, 12, 1, PX4_AUTO_LAND, 3, 3).pack(wrong))
            attack.telemetry_bad_signature += 1
        attack.done_before_offboard_ended = not sniffer.offboard_ended.is_set()
    except BaseException as exc:  # reported by the test, not lost in the thread
        attack.error = exc


def test_that_a_stranger_changes_nothing_in_a_signed_flight_and_is_counted(
    start_sitl, tmp_path, monkeypatch, signed_flight
):
    clean, _ = signed_flight
    mission = load_mission("helix")
    assert mission.wind.is_calm
    (offboard_port,) = free_udp_ports(1)
    truth = tmp_path / "truth.csv"
    monkeypatch.setenv("FLMPC_SIGNING_KEY", PASSPHRASE)  # the SITL child's key (conftest env)
    attack = Attack()
    with Sniffer(offboard_port) as sniffer:
        sitl = start_sitl(
            "--api-port", str(sniffer.port), "--lockstep", "--airframe", mission.airframe,
            "--physics-rate", f"{mission.physics_rate_hz:g}", "--truth-log", str(truth),
            "--accept-actuator-setpoints",  # the torque mode's
        )  # fmt: skip
        cmdline = Path(f"/proc/{sitl.proc.pid}/cmdline").read_bytes()
        assert PASSPHRASE.encode() not in cmdline and KEY.as_hex().encode() not in cmdline
        rogue = threading.Thread(
            target=_attack, args=(sniffer, sitl.api_local_port, sitl.gcs_local_port, attack), daemon=True
        )  # fmt: skip
        rogue.start()
        code, summary, process = run_offboard(
            mission, f"udpin://{LOOPBACK}:{offboard_port}", tmp_path / "run", setpoint_mode="torque",
            lockstep=True, duration_s=FLIGHT_S, signing=LinkSigning(KEY.secret), actuator_setpoints=True,
            land_at_end=False,
        )  # fmt: skip
        rogue.join(10.0)
    sitl.stop()
    if attack.error is not None:
        raise attack.error
    assert code == 0
    assert attack.done_before_offboard_ended, "the attack ended after the offboard phase"

    # the flight: as the clean signed one, armed and in OFFBOARD throughout
    judged = truth_figures(truth, process)
    assert judged is not None, "no offboard flight in the truth log"
    rmse, reference = judged.rmse.three_d_m, clean["rmse_m"]["3d"]
    print(f"3D RMSE attacked {rmse:.4f} m, clean signed {reference:.4f} m")
    assert abs(rmse - reference) <= RMSE_TOLERANCE * reference, (rmse, reference)
    log = read_truth_log(truth)
    t0 = process.offboard_t0_s
    window = (log["t_s"] >= t0 + 0.02) & (log["t_s"] <= t0 + FLIGHT_S)
    assert window.sum() > 0.9 * FLIGHT_S / 0.01
    assert np.all(log["armed"][window] == 1)
    assert np.all(log["custom_main"][window] == PX4_OFFBOARD_MAIN)

    # the vehicle counted every frame of the stranger, by reason, and nothing else
    counters = sitl.counters()
    print("vehicle counters:", counters, "attack:", attack)
    assert counters.get("unsigned", 0) == attack.unsigned == 24
    assert counters.get("unsigned_allowed", 0) == attack.unsigned_allowed == 2
    assert counters.get("bad_signature", 0) == attack.bad_signature == 6
    assert counters.get("replayed", 0) == attack.replayed == 6
    assert counters.get("lockstep_future_stamp", 0) == 0
    warnings = [line for line in sitl.stop().splitlines() if "signing: dropped" in line]
    assert 3 <= len(warnings) <= 6  # one per reason per second at most (the attack: < 1 s)
    # the offboard process ignored the forged telemetry, counted
    link = summary["link"]["counters"]
    assert link["unsigned"] == attack.telemetry_unsigned == 6
    assert link["bad_signature"] == attack.telemetry_bad_signature == 1
    _no_key_material(tmp_path)


def test_that_a_bad_key_file_exits_2_naming_the_option(tmp_path, capsys):
    from mission.cli import main
    from mission.sitl_launch import main as sitl_main

    missing = tmp_path / "no-such-key"
    secret = tmp_path / "big"
    secret.write_text("s3cret-passphrase " * 300)  # > 4 KiB
    for argv in (
        ["run", "helix", "--signing-key-file", str(missing)],
        [
            "offboard",
            "helix",
            "--connect",
            "udpin://127.0.0.1:9",
            "--signing-key-file",
            str(secret),
        ],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "--signing-key-file" in err and "s3cret" not in err
    assert sitl_main(["--signing-key-file", str(missing), "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--signing-key-file" in err


def test_that_flmpc_sitl_stores_its_signing_timestamp_and_starts_past_it(
    tmp_path, capsys, monkeypatch
):
    monkeypatch.delenv("FLMPC_SIGNING_KEY", raising=False)
    from mission.cli import main
    from mission.signing import read_timestamp_file, write_timestamp_file
    from mission.sitl_launch import main as sitl_main

    key, stamps = tmp_path / "key", tmp_path / "stamps"
    key.write_text(PASSPHRASE + "\n")
    ahead = signing_timestamp_now() + 3600 * 100_000  # as if the clock had stepped back 1 h
    write_timestamp_file(stamps, ahead)
    argv = ["--api-local-port", "0", "--gcs-local-port", "0", "--api-port", "9", "--gcs-port", "9",
            "--duration", "0.2", "--signing-key-file", str(key), "--signing-timestamp-file", str(stamps)]  # fmt: skip
    assert sitl_main(argv) == 0
    stored = read_timestamp_file(stamps)
    assert stored > ahead  # it started past the stored one, and stored where it got to
    err = capsys.readouterr().err
    assert f"signing on (key from file {key})" in err and PASSPHRASE not in err
    # a timestamp file without a key is a mistake
    assert main(["offboard", "helix", "--connect", "udpin://127.0.0.1:9",
                 "--signing-timestamp-file", str(stamps)]) == 2  # fmt: skip
    assert "--signing-timestamp-file" in capsys.readouterr().err
