"""Refusals end to end over loopback UDP: the bundled SITL (subprocess, lockstep) refuses
what ``flmpc offboard`` (subprocess, as a user runs it) asks, for a reason a ground
station set up beforehand through the vehicle's own protocols (PARAM_SET, a setpoint and
DO_SET_MODE on the gcs link), as one could on a real PX4. The tests check what the user
sees (the exit code, one line naming the refusal and the vehicle's reason, no
traceback) and what the vehicle did (its truth log): never armed without a mode that
flies it.

- arming refused: a ground station left the vehicle in OFFBOARD, disarmed, and then set
  the offboard signal timeout ``COM_OF_LOSS_T`` to 0 s. PX4 counts a signal as valid
  while ``now < last setpoint + COM_OF_LOSS_T`` (``offboardCheck.cpp``), so never with 0:
  the current mode cannot run and arming is refused (exit 4). The SITL's other arming
  refusals cannot be reached from a ground station: its battery is full while disarmed
  (as PX4's simulated battery) and ``BAT_CRIT_THR`` stops at 0.5, and its geofence is
  measured from home, which is where the vehicle stands.
- OFFBOARD rejected: the same timeout, the vehicle in its boot mode. The offboard process
  arms, takes off, streams setpoints and asks for OFFBOARD; the vehicle answers ACCEPTED
  then TEMPORARILY_REJECTED with "Switching to Offboard is currently not available"
  (PX4's answer without a valid signal: ``px4-reference.json``,
  ``offboard_without_setpoints``). The process must then land the airborne vehicle
  (exit 5).

Each scenario runs once per module (``--dist loadfile`` keeps the file on one worker);
the tests split what it must show.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as ml

from sitl_plant.truth_log import read_truth_log

from .conftest import REPO, Peer, launch_sitl, open_peer

pytestmark = pytest.mark.integration

PX4_OFFBOARD_MAIN = 6
OFFBOARD_CUSTOM_MODE = PX4_OFFBOARD_MAIN << 16
AUTO_TAKEOFF, AUTO_LOITER, AUTO_LAND = (4, 2), (4, 3), (4, 6)
MAV_LANDED_STATE_ON_GROUND = 1
ARM_DENIED, OFFBOARD_REJECTED = 4, 5  # offboard.process.ExitCode
MISSION = "step"  # bundled: sih-quadx, takeoff to 5 m
TAKEOFF_ALT_M = 5.0
OFFBOARD_WALL_LIMIT_S = 60.0  # a run takes about 3 s; this only bounds a hang
ARM_REASON = "Arming denied: current mode cannot run (no offboard signal)"  # 59 characters
OFFBOARD_REASON = "Switching to Offboard is currently not available"  # 48 characters


@dataclass
class Outcome:
    proc: subprocess.CompletedProcess[str]
    wall_s: float  # of the offboard process
    truth: dict[str, Any]  # the SITL's truth log
    run_dir: Path

    def lines_with(self, needle: str) -> list[str]:
        return [line for line in self.proc.stderr.splitlines() if needle in line]


def _set_param(gcs: Peer, name: str, value: float) -> float:
    """PARAM_SET a REAL32 from the ground station; the value the vehicle now stores."""
    gcs.mav.param_set_send(1, 1, name.encode(), value, ml.MAV_PARAM_TYPE_REAL32)
    reply = gcs.wait("PARAM_VALUE", condition=lambda m: m.param_id == name)
    return float(reply.param_value)


def _leave_in_offboard(gcs: Peer) -> None:
    """What a ground station does to leave the vehicle in OFFBOARD, disarmed: a setpoint
    first (PX4's rule), then the mode switch (PX4 ACKs it twice)."""
    gcs.mav.set_attitude_target_send(0, 1, 1, 0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0)
    gcs.command_long(
        ml.MAV_CMD_DO_SET_MODE, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_OFFBOARD_MAIN, 0
    )
    assert gcs.acks(ml.MAV_CMD_DO_SET_MODE, 2) == [ml.MAV_RESULT_ACCEPTED] * 2
    hb = gcs.wait("HEARTBEAT", condition=lambda m: m.custom_mode == OFFBOARD_CUSTOM_MODE)
    assert not hb.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED


def _scenario(out: Path, *, left_in_offboard: bool) -> Outcome:
    """A SITL whose ground station sets ``COM_OF_LOSS_T`` to 0 (after leaving it in
    OFFBOARD if asked), then ``flmpc offboard --connect udpin://...:API_PORT step
    --lockstep`` run to its end; the SITL stopped, its truth log read."""
    sitl = launch_sitl(out, "--lockstep", "--truth-log", str(out / "truth.csv"))
    gcs = open_peer(sitl.gcs_port)
    try:
        gcs.wait("HEARTBEAT", timeout_s=10.0)
        if left_in_offboard:
            _leave_in_offboard(gcs)
        assert _set_param(gcs, "COM_OF_LOSS_T", 0.0) == 0.0
        env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        env.pop("FLMPC_DEBUG", None)  # what a user sees: no traceback on request
        run_dir = out / "run"
        cmd = [
            sys.executable, "-m", "mission.cli", "offboard",
            "--connect", f"udpin://127.0.0.1:{sitl.api_port}", MISSION,
            "--lockstep", "--out", str(run_dir),
        ]  # fmt: skip
        t0 = time.monotonic()
        proc = subprocess.run(
            cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=OFFBOARD_WALL_LIMIT_S
        )
        wall_s = time.monotonic() - t0
    finally:
        gcs.close()
        sitl.stop()  # flushes and closes the truth log
    return Outcome(proc, wall_s, read_truth_log(out / "truth.csv"), run_dir)


def _assert_no_traceback(outcome: Outcome) -> None:
    for stream in (outcome.proc.stdout, outcome.proc.stderr):
        assert "Traceback" not in stream, stream
        assert "internal error" not in stream, stream


def _modes(data: dict[str, Any], rows: Any) -> set[tuple[int, int]]:
    main, sub = data["custom_main"][rows].astype(int), data["custom_sub"][rows].astype(int)
    return set(zip(main.tolist(), sub.tolist(), strict=True))


# ---------------------------------------------------------------------------------------
# Arming refused
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def arm_refused(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Outcome]:
    yield _scenario(tmp_path_factory.mktemp("arm-refused"), left_in_offboard=True)


def test_that_refused_arming_exits_4_with_one_line_and_no_traceback(arm_refused):
    assert arm_refused.proc.returncode == ARM_DENIED, arm_refused.proc.stderr
    _assert_no_traceback(arm_refused)
    lines = arm_refused.lines_with("arming denied")
    assert len(lines) == 1, arm_refused.proc.stderr
    assert "\t" not in lines[0]  # PX4's trailing tab is not shown


def test_that_the_arming_line_carries_the_vehicles_whole_reason(arm_refused):
    (line,) = arm_refused.lines_with("arming denied")
    assert ARM_REASON in line, line


def test_that_refused_arming_leaves_the_vehicle_disarmed_with_rotors_still(arm_refused):
    data = arm_refused.truth
    assert data["t_s"][-1] > 4.0  # the vehicle ran through the process's arming attempts
    assert not data["armed"].any(), "armed although arming was refused"
    # OFFBOARD (the ground station's switch, at t = 0 after the boot row) and nothing else
    assert _modes(data, data["t_s"] > 0.0) == {(PX4_OFFBOARD_MAIN, 0)}
    assert float(np.max(np.abs(data["rotor_speeds_rad_s"]))) == 0.0


# ---------------------------------------------------------------------------------------
# OFFBOARD rejected
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def offboard_rejected(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Outcome]:
    yield _scenario(tmp_path_factory.mktemp("offboard-rejected"), left_in_offboard=False)


def test_that_rejected_offboard_exits_5_with_the_vehicles_reason(offboard_rejected):
    assert offboard_rejected.proc.returncode == OFFBOARD_REJECTED, offboard_rejected.proc.stderr
    _assert_no_traceback(offboard_rejected)
    lines = offboard_rejected.lines_with("OFFBOARD rejected")
    assert len(lines) == 1, offboard_rejected.proc.stderr
    assert OFFBOARD_REASON in lines[0], lines[0]
    assert "\t" not in lines[0]


def test_that_the_offboard_line_gives_the_rejecting_result(offboard_rejected):
    (line,) = offboard_rejected.lines_with("OFFBOARD rejected")
    assert "MAV_RESULT 0" not in line and "ACCEPTED" not in line, line


def test_that_the_vehicle_answered_accepted_then_temporarily_rejected(offboard_rejected):
    tlog = mavutil.mavlink_connection(
        str(offboard_rejected.run_dir / "mavlink.tlog"), dialect="common"
    )
    results = []
    try:
        while (msg := tlog.recv_match(type="COMMAND_ACK")) is not None:
            if msg.command == ml.MAV_CMD_DO_SET_MODE:
                results.append(msg.result)
    finally:
        tlog.close()
    # the OFFBOARD request's pair (PX4's), then the process's HOLD: ACCEPTED twice
    assert results[:2] == [ml.MAV_RESULT_ACCEPTED, ml.MAV_RESULT_TEMPORARILY_REJECTED], results


def test_that_after_the_rejection_the_vehicle_holds_lands_and_disarms(offboard_rejected):
    data = offboard_rejected.truth
    armed = data["armed"] != 0
    assert armed.any(), "never armed: not the rejection this test is about"
    height = -(data["pos_ned_m"][:, 2] - data["pos_ned_m"][0, 2])
    assert float(np.max(height)) > TAKEOFF_ALT_M - 0.5  # airborne when rejected
    assert PX4_OFFBOARD_MAIN not in set(data["custom_main"].astype(int).tolist())
    # armed only in modes that fly it: takeoff, hold, land
    assert _modes(data, armed) <= {AUTO_TAKEOFF, AUTO_LOITER, AUTO_LAND}, _modes(data, armed)
    last_armed = int(np.flatnonzero(armed)[-1])
    assert _modes(data, slice(last_armed, last_armed + 1)) == {AUTO_LAND}
    # ... and it ends disarmed, on the ground, rotors spun down
    assert not armed[-1]
    assert int(data["landed_state"][-1]) == MAV_LANDED_STATE_ON_GROUND
    assert abs(float(height[-1])) < 0.1
    assert float(np.max(np.abs(data["rotor_speeds_rad_s"][-1]))) < 1.0
