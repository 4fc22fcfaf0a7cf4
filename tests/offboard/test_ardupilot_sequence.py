"""``flmpc offboard`` against a scripted ArduCopter-like vehicle over loopback UDP
(``tests/helpers/ardupilot_vehicle.py``; there is no ArduPilot SITL here): the profile
is chosen from the heartbeat, GUID_OPTIONS is checked before anything flies, and a short
flight goes GUIDED -> arm (refused at first, as ArduPilot does after boot) -> NAV_TAKEOFF
-> SET_ATTITUDE_TARGET in GUIDED -> BRAKE -> LAND -> disarm. What the vehicle received
is what is judged."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from mission.airframes import controller_model, load_airframe
from offboard.autopilot import ARDUPILOT
from offboard.link import MavLink
from offboard.process import ExitCode, OffboardConfig, OffboardProcess
from offboard.telemetry import StateEstimator
from tests.helpers.ardupilot_vehicle import BRAKE, GUIDED, LAND, ArduCopterLike
from tests.helpers.ports import free_udp_ports

pytestmark = pytest.mark.integration  # over loopback UDP

REPO = Path(__file__).resolve().parents[2]
HOVER = controller_model(load_airframe("sih-quadx")).hover_thrust_normalized
TAKEOFF_M = 1.5
FLY_S = 2.0
ARM, TAKEOFF, SET_MODE = 400, 22, 176  # MAV_CMD
MISSION = f"""name: ardupilot-hover
airframe: sih-quadx
duration_s: {FLY_S}
start: {{takeoff_altitude_m: {TAKEOFF_M}}}
trajectory: {{kind: waypoint, target_m: [0.0, 0.0, 0.0]}}
"""


@dataclass
class Flight:
    proc: subprocess.CompletedProcess[str]
    vehicle: ArduCopterLike
    run_dir: Path

    def lines_with(self, needle: str) -> list[str]:
        return [line for line in self.proc.stderr.splitlines() if needle in line]


def _fly(
    tmp: Path,
    *extra: str,
    interrupt_after_s: float | None = None,
    interrupt_signal: signal.Signals = signal.SIGINT,
    kill_in_flight_s: float | None = None,
    watch_after_kill_s: float = 30.0,
    **vehicle_options,
) -> Flight:
    """``flmpc offboard MISSION`` (a subprocess, as a user runs it; the mission file's
    ``connect:`` names the link) against the scripted vehicle; returns when the process
    has exited. ``interrupt_after_s``: ``interrupt_signal`` at this height; ``kill_in_flight_s``:
    SIGKILL this long (vehicle time) after the first setpoint, then the vehicle flies on
    alone until it disarms (or ``watch_after_kill_s`` of its time)."""
    (port,) = free_udp_ports(1)
    mission = tmp / "mission.yaml"
    mission.write_text(
        MISSION + f"connect: udpin://127.0.0.1:{port}\n"
    )  # the link without --connect
    vehicle = ArduCopterLike(port, hover_thrust=HOVER, heartbeat_s=0.25, **vehicle_options).start()
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("FLMPC_DEBUG", None)
    run_dir = tmp / "run"
    cmd = [
        sys.executable,
        "-m",
        "mission.cli",
        "offboard",
        str(mission),
        "--out",
        str(run_dir),
        *extra,
    ]
    t0 = time.monotonic()
    try:
        child = subprocess.Popen(
            cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        if interrupt_after_s is not None:
            while (
                vehicle.height_m() < interrupt_after_s
                and child.poll() is None
                and time.monotonic() - t0 < 20
            ):
                time.sleep(0.02)
            child.send_signal(interrupt_signal)
        if kill_in_flight_s is not None:
            while child.poll() is None and not (
                vehicle.setpoints and vehicle.now() - vehicle.setpoints[0].t_s >= kill_in_flight_s
            ):
                time.sleep(0.02)
            child.kill()
        # a hang guard: a real-time flight on a loaded machine takes long
        out, err = child.communicate(timeout=180)
        if kill_in_flight_s is not None:
            killed_at = vehicle.now()
            while vehicle.armed and vehicle.now() < killed_at + watch_after_kill_s:
                time.sleep(0.05)
    finally:
        vehicle.stop()
    proc = subprocess.CompletedProcess(cmd, child.returncode, out, err)
    return Flight(proc, vehicle, run_dir)


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Flight]:
    # GUID_OPTIONS 0 on the vehicle: --set-guid-options sets bit 3 and reads it back
    yield _fly(
        tmp_path_factory.mktemp("ardupilot"), "--set-guid-options", guid_options=0, arm_refusals=1
    )


def test_that_the_flight_ends_with_exit_0_and_the_ardupilot_profile_from_the_heartbeat(flight):
    assert flight.proc.returncode == 0, flight.proc.stderr
    assert flight.lines_with("autopilot profile: ardupilot (fly in GUIDED, hold in BRAKE)")
    summary = json.loads((flight.run_dir / "summary.json").read_text())
    assert summary["autopilot"] == "ardupilot"
    assert (
        summary["telemetry_streams"] == "local_position+attitude"
    )  # no quaternion on this vehicle
    assert summary["exit_code"] == 0
    assert summary["rmse_m"]["3d"] < 0.3  # a hover on a point mass, on the estimated state


def test_that_guid_options_was_set_and_read_back_before_arming(flight):
    assert flight.vehicle.param_sets == [("GUID_OPTIONS", 8.0)]
    assert flight.lines_with("GUID_OPTIONS set from 0 to 8 (read back)")
    first_arm = next(i for i, (c, _) in enumerate(flight.vehicle.commands) if c == ARM)
    assert flight.vehicle.events[0][1] == f"mode {GUIDED}"  # before any arming
    assert first_arm > 0


def test_that_the_modes_are_commanded_in_order_and_the_vehicle_disarms(flight):
    v = flight.vehicle
    assert v.modes_requested == [GUIDED, BRAKE, LAND]
    kinds = [e for _, e in v.events]
    assert kinds == [
        f"mode {GUIDED}",
        "armed",
        "takeoff",
        f"mode {BRAKE}",
        f"mode {LAND}",
        "disarmed",
    ]
    arms = [p for c, p in v.commands if c == ARM]
    assert len(arms) == 2 and all(
        p[0] == 1.0 for p in arms
    )  # refused once ("PreArm"), then accepted
    assert flight.lines_with("MOT_THST_HOVER")  # read once airborne; it matches the model here
    assert not flight.lines_with("warning: MOT_THST_HOVER")


def test_that_takeoff_asks_for_the_height_above_home(flight):
    (params,) = [p for c, p in flight.vehicle.commands if c == TAKEOFF]
    assert params[6] == pytest.approx(TAKEOFF_M)


def test_that_the_setpoints_are_attitude_and_normalised_thrust_only_in_the_flight(flight):
    v = flight.vehicle
    sps = v.setpoints
    takeoff_t = next(t for t, e in v.events if e == "takeoff")
    brake_t = next(t for t, e in v.events if e == f"mode {BRAKE}")
    assert sps, "no SET_ATTITUDE_TARGET arrived"
    # none during the takeoff (GUIDED would fly it instead) nor after the hold began
    assert takeoff_t < sps[0].t_s and sps[-1].t_s <= brake_t
    timing = json.loads((flight.run_dir / "summary.json").read_text())["timing"]
    t0 = timing["offboard_t0_s"]  # vehicle time, the scripted vehicle's clock
    # after the pilot is built (OSQP set-up); how long that takes is the machine's (real time)
    assert t0 <= sps[0].t_s < t0 + FLY_S
    # the flight lasted its FLY_S (the vehicle's clock is the wall's here: a loaded machine
    # may send the last one later, 0.36 s seen beside two busy loops, never sooner)
    assert sps[-1].t_s >= t0 + FLY_S - 0.3
    # one SET_ATTITUDE_TARGET a step; a loaded machine misses deadlines (2 cores, 4 workers)
    assert len(sps) >= 0.98 * timing["steps"]
    assert timing["steps"] > 0  # how many, in real time, is the machine's load (bench/)
    for sp in sps:
        assert sp.type_mask == 0  # attitude, body rates and thrust all used
        assert math.isclose(
            math.sqrt(sum(c * c for c in sp.q)), 1.0, abs_tol=1e-3
        )  # ArduCopter's check
        assert 0.0 <= sp.thrust <= 1.0
    mean_thrust = sum(sp.thrust for sp in sps) / len(sps)
    assert mean_thrust == pytest.approx(HOVER, rel=0.15)
    tilts = [2.0 * math.acos(min(1.0, abs(sp.q[0]))) for sp in sps]
    assert max(tilts) < math.radians(20.0)


def test_that_a_vehicle_without_guid_options_bit_3_is_refused_before_anything_moves(tmp_path):
    flight = _fly(tmp_path, guid_options=1)
    assert flight.proc.returncode == ExitCode.VEHICLE_SETUP == 8
    (line,) = flight.lines_with("GUID_OPTIONS is 1")
    assert "bit 3 (value 8) is not set" in line
    assert "set GUID_OPTIONS to 9" in line and "--set-guid-options" in line
    assert "Traceback" not in flight.proc.stderr
    assert flight.vehicle.param_sets == []  # the user's vehicle is not changed
    assert flight.vehicle.modes_requested == []
    assert not any(e == "armed" for _, e in flight.vehicle.events)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_that_ctrl_c_during_takeoff_brakes_lands_and_disarms(tmp_path, sig):
    flight = _fly(tmp_path, interrupt_after_s=0.5, interrupt_signal=sig, guid_options=8)
    assert flight.proc.returncode == ExitCode.INTERRUPTED
    # one line says what it does, whether or not stderr is a terminal (a pipe here)
    assert flight.lines_with(f"{sig.name}:") == [
        f"flmpc: {sig.name}: ending the flight: BRAKE, then LAND, waiting for the touchdown and "
        "the disarm (exit 130)"
    ]
    (end,) = flight.lines_with("end of offboard at")
    assert "asked for BRAKE (MAV_RESULT_ACCEPTED), then LAND (MAV_RESULT_ACCEPTED)" in end
    assert "landed and disarmed" in end
    v = flight.vehicle
    assert v.modes_requested == [GUIDED, BRAKE, LAND]
    assert [e for _, e in v.events][-1] == "disarmed"
    assert v.setpoints == []  # interrupted before the flight phase: nothing streamed
    assert v.height_m() == 0.0


def test_that_arming_refused_throughout_gives_the_vehicles_reason_and_the_window():
    link = MavLink("udpin://127.0.0.1:0", StateEstimator())
    port = link.local_port
    vehicle = ArduCopterLike(port, guid_options=8, arm_refused_s=1e9, heartbeat_s=0.1).start()
    said: list[str] = []
    cfg = OffboardConfig(setpoint_mode="attitude", rate_hz=50.0, duration_s=1.0, takeoff_altitude_m=1.5,
                         lead_s=0.02, lockstep=False, arm_retries=2)  # fmt: skip
    model = controller_model(load_airframe("sih-quadx"))
    profile = dataclasses.replace(ARDUPILOT, arm_window_s=1.5)  # 60 s on a real vehicle
    process = OffboardProcess(link, model, cfg, lambda s: None, say=said.append, autopilot=profile)  # type: ignore[arg-type,return-value]
    try:
        code = process.run()
    finally:
        link.close()
        vehicle.stop()
    assert code is ExitCode.ARM_DENIED
    (line,) = [s for s in said if s.startswith("arming denied")]
    assert "MAV_RESULT_FAILED" in line and "PreArm: Need Position Estimate" in line
    assert "tries over" in line and "EKF has a position" in line
    arms = [c for c, _ in vehicle.commands if c == ARM]
    assert 2 <= len(arms) <= 4  # one a second of vehicle time for 1.5 s
    assert not vehicle.armed and vehicle.modes_requested == [GUIDED]


def test_that_a_killed_process_leaves_its_records_and_the_gcs_failsafe_lands_the_vehicle(tmp_path):
    # FS_GCS_ENABLE 5 (Land) watching flmpc's system 245, 2 s (its least) after its last
    # heartbeat (flmpc sends one a second)
    # --duration 8: the kill comes well before the flight's end, however loaded the machine
    flight = _fly(tmp_path, "--duration", "8", kill_in_flight_s=1.4, guid_options=8, fs_gcs_enable=5,
                  gcs_sysid=245, fs_gcs_timeout_s=2.0)  # fmt: skip
    assert flight.proc.returncode == -signal.SIGKILL
    v = flight.vehicle
    kinds = [e for _, e in v.events]
    assert kinds[-3:] == ["gcs failsafe", f"mode {LAND}", "disarmed"]
    killed_t = v.setpoints[-1].t_s
    failsafe_t = next(t for t, e in v.events if e == "gcs failsafe")
    # FS_GCS_TIMEOUT (2 s) after the last heartbeat, which was up to 1 s before the last
    # setpoint; the upper bound leaves the scripted vehicle's thread room for a busy machine
    assert killed_t + 1.0 < failsafe_t < killed_t + 8.0
    assert v.height_m() == 0.0
    # the records of the flight so far: rows appended each second, the summary replaced
    rows = (flight.run_dir / "timeseries.csv").read_text().splitlines()
    assert rows[0].startswith("t_s,pos_m[0]") and len(rows) - 1 >= 20  # a second's, loaded
    summary = json.loads((flight.run_dir / "summary.json").read_text())
    assert summary["partial"] is True and summary["phase"] == "offboard"
    # rows are appended before the summary is replaced: a kill between the two leaves more
    # rows than the summary counts, never fewer (how many steps a wall second holds is the
    # machine's load: 37 in the first at load 20, so the lower bound is one)
    assert 1 <= summary["steps"] <= len(rows) - 1
    assert summary["max_error_m"] >= summary["rmse_m"]["3d"]
    assert summary["autopilot"] == "ardupilot" and summary["mission"] == "ardupilot-hover"
    assert not list(flight.run_dir.glob("*.part"))


def test_that_without_the_gcs_failsafe_a_killed_process_leaves_the_vehicle_holding_armed(tmp_path):
    flight = _fly(tmp_path, "--duration", "8", kill_in_flight_s=1.0, guid_options=8,
                  watch_after_kill_s=10.0)  # fmt: skip
    assert flight.proc.returncode == -signal.SIGKILL
    v = flight.vehicle
    assert flight.lines_with("warning: FS_GCS_ENABLE is 0")
    # the last setpoint for GUID_TIMEOUT (3 s), then its height held, GUIDED and armed
    # (10 s on: no failsafe of its own would ever end that)
    assert v.armed and v.mode == GUIDED and v.height_m() > 0.5
