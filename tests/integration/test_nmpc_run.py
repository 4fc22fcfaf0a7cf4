"""``flmpc run helix-sih --controller nmpc``: the nonlinear MPC over MAVLink in lockstep on
the bundled SITL, attitude setpoints from its plan, judged on the truth log; and a
campaign case that flies it in process."""

from __future__ import annotations

from pathlib import Path

import pytest

from mission.sitl_run import run_with_sitl

pytest.importorskip("casadi")
pytestmark = pytest.mark.integration


def test_that_the_nmpc_flies_the_helix_over_mavlink_in_lockstep(tmp_path: Path) -> None:
    code, summary = run_with_sitl(
        "helix-sih", tmp_path / "run", duration_s=3.0, controller="nmpc", land_at_end=False
    )
    assert code == 0
    assert summary["controller"] == "nmpc" and summary["telemetry_source"] == "truth"
    assert summary["timing"]["setpoint_mode"] == "attitude"
    assert summary["timing"]["steps"] == 301  # 3 s at 100 Hz, every sample answered
    assert sum(summary["faults"].values()) == 0
    assert summary["mpc_solve_ms"]["median"] > 0.0
    # the helix's ramped entry from a hover: the FL-MPC flies it within 1 mm here
    assert summary["rmse_m"]["3d"] < 0.02


def test_that_the_nmpc_completes_the_step_of_no1_over_mavlink_in_lockstep(tmp_path: Path) -> None:
    """The 14 m step to (6, 8, 10) m through the autopilot's attitude loop: the plan models
    that loop's lag, so no plan tilts the vehicle into the guard (before: tilt_limit from
    2.2 s on, exit 6). 8 s: 0.19 m from the waypoint measured, the approach at the
    reference's 1 m reach (controller.mpc.max_position_error_m) still ending."""
    code, summary = run_with_sitl(
        "no1", tmp_path / "run", duration_s=8.0, controller="nmpc", land_at_end=False
    )
    assert code == 0
    assert sum(summary["faults"].values()) == 0
    assert summary["final_error_m"] < 0.5
    assert summary["max_error_m"] < 14.5  # never further than the step itself


def test_that_a_campaign_case_flies_the_nmpc_in_process(tmp_path: Path) -> None:
    import csv

    from mission.campaign import load_campaign
    from mission.campaign_run import run_campaign

    path = tmp_path / "c.yaml"
    path.write_text(
        "name: c\nmission: no3\nfixed: {duration_s: 1.0}\ngrid: {controller: [flmpc, nmpc]}\n",
        encoding="utf-8",
    )
    outcome = run_campaign(load_campaign(path), tmp_path / "out", workers=1)
    assert outcome.counts["ok"] == 2
    with (tmp_path / "out" / "results.csv").open(encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert [r["param.controller"] for r in rows] == ["flmpc", "nmpc"]
    assert [r["controller"] for r in rows] == ["flmpc", "nmpc"]  # what flew: the summary's
