"""``flmpc run`` in lockstep is deterministic end to end: the same mission gives the same
truth log, byte for byte, whatever the wall clock did (commands act at the tick they were
decided on: the vehicle waits for the tick's answer, which follows them)."""

from __future__ import annotations

from pathlib import Path

import pytest

from mission.offboard_run import run_with_sitl

pytestmark = pytest.mark.integration


def test_that_two_runs_of_a_mission_write_identical_truth_logs(tmp_path: Path) -> None:
    logs = []
    for name in ("first", "second"):
        code, summary = run_with_sitl("helix", tmp_path / name, duration_s=4.0)
        assert code == 0, summary
        logs.append((tmp_path / name / "truth.csv").read_bytes())
    assert len(logs[0]) > 100_000  # arming, takeoff, 4 s of helix, landing
    assert logs[0] == logs[1]
