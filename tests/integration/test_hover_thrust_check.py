"""The hover-thrust check end to end: the vehicle's MPC_THR_HOVER against the airframe
model's hover thrust. A vehicle whose parameter disagrees by more than 10 % (here 0.7
against sih-quadx's 0.4905) gets a warning naming both values, and the flight goes on
(the observer takes a constant thrust error up); the summary records what was read."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mission.airframes import load_airframe

from .conftest import REPO, launch_sitl

pytestmark = pytest.mark.integration

VEHICLE_HOVER = 0.7


def test_that_a_hover_thrust_parameter_off_the_model_is_warned_about(tmp_path: Path) -> None:
    model = load_airframe("sih-quadx").hover_thrust_normalized
    assert abs(VEHICLE_HOVER - model) > 0.1 * model
    sitl = launch_sitl(tmp_path, "--lockstep", "--param", f"MPC_THR_HOVER={VEHICLE_HOVER}")
    try:
        env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        cmd = [
            sys.executable, "-m", "mission.cli", "offboard", "--connect",
            f"udpin://127.0.0.1:{sitl.api_port}", "step", "--lockstep", "--duration", "5", "--no-land",
            "--out", str(tmp_path / "run"),
        ]  # fmt: skip
        proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    finally:
        sitl.stop()
    assert proc.returncode == 0, proc.stderr
    warnings = [line for line in proc.stderr.splitlines() if "warning: MPC_THR_HOVER" in line]
    assert len(warnings) == 1, proc.stderr
    assert f"MPC_THR_HOVER {VEHICLE_HOVER:.3f}" in warnings[0]
    assert f"hover thrust {model:.3f}" in warnings[0]
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["hover_thrust"]["param"] == "MPC_THR_HOVER"
    assert summary["hover_thrust"]["vehicle"] == pytest.approx(VEHICLE_HOVER, abs=1e-6)
    assert summary["hover_thrust"]["file"] == pytest.approx(model)
