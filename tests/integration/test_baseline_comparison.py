"""The FL-MPC against the PX4-style baseline (``flmpc run NAME --controller
px4-position``): the paper's helix in No.4's wind, entered from a hover (``no4-hover``),
both flown over loopback UDP in lockstep on the bundled SITL with the mission's defaults
(attitude setpoints for the FL-MPC) and judged on the vehicle's truth log. The issue asks
for at least 3x in whole-run 3D RMSE. Flown here for 30 s of the mission's 100 (3.4x; 9.5x
after the first 10 s, where the observer's wind estimate has converged and the baseline's
integrator still lags); the whole 100 s is bench/compare_baseline.py's (4.55x and 11x)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from mission.sitl_run import run_with_sitl

pytestmark = pytest.mark.integration

DURATION_S = 30.0


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for controller in ("flmpc", "px4-position"):
        run_dir: Path = tmp_path_factory.mktemp(controller)
        code, summary = run_with_sitl(
            "no4-hover", run_dir, controller=controller, duration_s=DURATION_S, land_at_end=False
        )
        assert code == 0, controller
        out[controller] = summary
    return out


def test_that_both_controllers_flew_the_whole_mission(flights):
    for controller, summary in flights.items():
        assert summary["controller"] == controller
        assert summary["mission"] == "no4-hover"
        assert summary["telemetry_source"] == "truth"
        assert summary["timing"]["steps"] == 3001  # 30 s at 100 Hz
    # what each sent, not what the command line's default setpoint mode says
    assert flights["flmpc"]["timing"]["setpoint_mode"] == "attitude"
    assert flights["flmpc"]["timing"]["setpoints_by_kind"] == {"attitude": 3001}
    assert flights["px4-position"]["timing"]["setpoint_mode"] == "position"
    assert flights["px4-position"]["timing"]["setpoints_by_kind"] == {"position": 3001}


def test_that_the_fl_mpc_beats_the_baseline_3x_over_the_whole_run(flights):
    flmpc, baseline = (flights[c]["rmse_m"]["3d"] for c in ("flmpc", "px4-position"))
    print(f"\nno4-hover whole-run 3D RMSE: FL-MPC {flmpc:.4f} m, baseline {baseline:.4f} m, "
          f"{baseline / flmpc:.2f}x")  # fmt: skip
    assert baseline >= 3.0 * flmpc
    assert flmpc < 0.01


def test_that_the_wind_is_what_separates_them_after_the_entry(flights):
    flmpc, baseline = (flights[c]["rmse_after_10s_m"] for c in ("flmpc", "px4-position"))
    assert baseline["3d"] >= 5.0 * flmpc["3d"]
    # the baseline's error is horizontal, where the wind blows (dx and dy); not in z
    assert max(baseline["x"], baseline["y"]) >= 5.0 * max(flmpc["x"], flmpc["y"])
    assert baseline["z"] < 0.1 * max(baseline["x"], baseline["y"])
