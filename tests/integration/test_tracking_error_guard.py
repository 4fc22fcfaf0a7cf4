"""A law that stops tracking is not flown on: beyond ``safety.max_tracking_error_m`` over
the start's distance, offboard ends, the vehicle's own hold mode takes over and it lands
(exit 6, the message names the error and the key). Here the bound is set below the
helix's start transient (0.24 m in torque mode), so it trips within the first second."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import yaml

from mission.config import load_mission, mission_path
from mission.sitl_run import run_with_sitl
from offboard.process import ExitCode

pytestmark = pytest.mark.integration

LIMIT_M = 0.05


def test_that_a_tracking_error_beyond_the_bound_ends_offboard_and_lands(
    tmp_path: Path, capsys
) -> None:
    document = yaml.safe_load(mission_path("helix").read_text())
    document["safety"] = {"max_tracking_error_m": LIMIT_M}
    path = tmp_path / "tight.yaml"
    path.write_text(yaml.safe_dump(document))
    assert load_mission(path).safety.max_tracking_error_m == LIMIT_M

    code, summary = run_with_sitl(
        str(path), tmp_path / "run", setpoint_mode="torque", duration_s=20.0
    )

    assert code == ExitCode.FLIGHT_FAILED
    err = capsys.readouterr().err
    assert "exceeds the start's" in err and "safety.max_tracking_error_m (0.05 m)" in err
    steps = summary["timing"]["steps"]
    assert 1 <= steps < 100  # ended within the first second of 20, at 100 Hz
    with (tmp_path / "run" / "truth.csv").open() as f:
        rows = list(csv.DictReader(f))
    # the vehicle held and landed: disarmed on the ground at the end, never left armed
    assert rows[-1]["armed"] in ("0", "False")
    assert rows[-1]["landed_state"] == "1"  # MAV_LANDED_STATE_ON_GROUND
