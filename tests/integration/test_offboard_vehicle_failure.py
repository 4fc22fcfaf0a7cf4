"""What the offboard process does when the vehicle fails under it: a GPS failure injected
(MAV_CMD_INJECT_FAILURE from a ground station) during a lockstep offboard helix. After
EKF2_NOAID_TOUT the vehicle has no local position: its ODOMETRY carries NaN position,
the offboard process has no state to fly on, stops commanding and ends with LINK_LOST
(exit 7, "telemetry lost in flight; the vehicle's failsafe took over") while the
vehicle's position-loss failsafe lands it; neither process crashes.

The failure goes out when the truth log shows 3 simulated seconds of OFFBOARD flight;
the wall clock only bounds a hang."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from mission.config import load_mission
from mission.offboard_run import run_offboard
from sitl_plant.truth_log import read_truth_log
from tests.helpers.truth_tail import TruthTail

from .conftest import open_peer

# long: the offboard process waits out its fixed 120 s (wall) for telemetry after the
# loss before it exits; 2-5 min wall in all
pytestmark = [pytest.mark.integration, pytest.mark.long]

GPS, OFF = 4, 1
PX4_AUTO, LAND = 4, 6


def _gps_off_when_flying(
    truth: Path, gcs_port: int, after_s: float
) -> tuple[threading.Thread, list]:
    """A ground station thread: GPS off once the truth log shows ``after_s`` of OFFBOARD;
    the list gets (vehicle time of the command, its COMMAND_ACK result)."""
    done: list[tuple[float, int]] = []
    tail = TruthTail(truth)

    def inject() -> None:
        peer = open_peer(gcs_port)
        try:
            peer.wait("HEARTBEAT", timeout_s=30.0)
            t_s = tail.wait_offboard_for(after_s, lambda: peer.recv(0.05), hang_guard_s=120.0)
            if t_s is not None:
                peer.command_long(mavutil.mavlink.MAV_CMD_INJECT_FAILURE, GPS, OFF, 0)
                done.append((t_s, int(peer.wait("COMMAND_ACK", timeout_s=10.0).result)))
        finally:
            peer.close()

    thread = threading.Thread(target=inject, daemon=True)
    thread.start()
    return thread, done


def test_that_a_gps_failure_in_offboard_flight_ends_link_lost_and_the_vehicle_lands(
    start_sitl, tmp_path: Path
) -> None:
    truth = tmp_path / "truth.csv"
    sitl = start_sitl("--lockstep", "--truth-log", str(truth), "--param", "SYS_FAILURE_EN=1")
    injector, injected = _gps_off_when_flying(truth, sitl.gcs_port, after_s=3.0)
    lines: list[str] = []
    code, summary, _ = run_offboard(
        load_mission("helix-sih"), f"udpin://127.0.0.1:{sitl.api_port}", tmp_path / "run",
        lockstep=True, duration_s=40.0, say=lines.append,
    )  # fmt: skip
    injector.join(timeout=10)
    log = sitl.stop()
    assert injected and injected[0][1] == 0, f"GPS failure not accepted: {injected}"
    assert code == 7, f"exit code {code}: {summary}\n{lines}"
    assert any("telemetry" in line for line in lines), lines
    assert sitl.proc.returncode in (0, -15), log
    data = read_truth_log(truth)
    after = data["t_s"] > injected[0][0]
    landing = (data["custom_main"] == PX4_AUTO) & (data["custom_sub"] == LAND) & after
    assert np.any(landing), "the vehicle did not land"
    # (in lockstep the vehicle only steps on its lockstep timeout once the process has
    # stopped answering: the landing is seen braking, then descending, not finished)
    down = data["pos_d_m"][landing]
    assert down[-1] > down.min() + 0.1
