"""The paper airframe's helix on a noisy estimate (issue 11 item 5): the law measures the
estimate's noise and plans with the airframe's gentler snap weight on it. Lockstep, so
the flight is the same on any machine. About 9 CPU s (the two processes, 20 s of
simulation with the take-off)."""

from __future__ import annotations

from pathlib import Path

import pytest

from mission.campaign import load_campaign, write_mission
from mission.sitl_run import run_with_sitl

pytestmark = pytest.mark.integration

# The paper campaign's No.3 case with this seed (sensor noise and gusts of 0.05 m/s^2):
# with the clean law's snap weight it ends at the tracking guard at 5.6 s (exit 6).
SEED = 689592


def test_that_the_paper_helix_flies_the_campaigns_noisy_case_that_diverged(
    tmp_path: Path,
) -> None:
    campaign = load_campaign("paper", check_missions=False)
    (case,) = [
        c for c in campaign.cases if c.params["mission"] == "no3" and int(c.params["seed"]) == SEED
    ]
    mission = write_mission(case, campaign.path, tmp_path)
    code, summary = run_with_sitl(
        str(mission),
        tmp_path / "run",
        sensor_noise=True,
        seed=SEED,
        duration_s=8.0,
        land_at_end=False,
    )
    assert code == 0, summary
    # measured 0.22 m against the estimate it flew on, 0.29 m against the truth (8 s, the
    # start's transient included); without the noisy estimate's weight exit 6, 1.49 m
    assert summary["estimate_rmse_m"]["3d"] < 0.35
