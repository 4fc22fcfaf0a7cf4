"""The paper's experiments in process, against the accuracy the core issue asks for.

Runs are shortened where the assertion still means the same (the transient is over and
the figure is measured where the issue measures it)."""

import numpy as np
import pytest

from mission.config import load_mission
from mission.sim import run_sim


@pytest.fixture(scope="module")
def helix_runs() -> dict[str, dict]:
    return {name: run_sim(load_mission(name)).summary for name in ("no3", "no4")}


@pytest.mark.parametrize("name", ["no3", "no4"])
def test_that_the_helix_is_tracked_thirty_times_better_than_the_paper(
    helix_runs, name: str
) -> None:
    summary = helix_runs[name]
    assert summary["sim_s"] == pytest.approx(100.0)
    assert summary["rmse_m"]["3d"] <= 0.05
    assert summary["rmse_after_10s_m"]["3d"] <= 0.005
    # In process the solver has no wall-clock budget (a loaded machine changes nothing)
    assert all(count == 0 for count in summary["faults"].values()), summary["faults"]


def test_that_the_waypoint_is_reached_and_the_wind_estimated_by_ten_seconds() -> None:
    result = run_sim(load_mission("no1"), duration_s=30.0)
    assert result.summary["final_error_m"] <= 0.01
    series = result.series
    at_10 = int(np.searchsorted(series["t_s"], 10.0))
    wind = series["wind_m_s2"][at_10]
    estimate = series["d_hat_m_s2"][at_10]
    assert np.linalg.norm(estimate - wind) <= 0.05 * np.linalg.norm(wind)


def test_that_the_observer_cuts_the_varying_wind_error_at_least_threefold() -> None:
    mission = load_mission("no2")
    with_observer = run_sim(mission, duration_s=60.0).summary["max_error_after_20s_m"]
    without = run_sim(mission, observer=False, duration_s=60.0).summary["max_error_after_20s_m"]
    assert without >= 3.0 * with_observer


def test_that_the_realistic_airframe_flies_the_figure_eight() -> None:
    summary = run_sim(load_mission("figure-eight")).summary
    assert summary["rmse_m"]["3d"] <= 0.10


def test_that_a_shorter_flight_flies_the_beginning_of_the_mission() -> None:
    # no4-hover's 10 s entry does not fit in 2 s: the flight is the mission's first 2 s,
    # not a refusal and not a helix re-timed to end at 2 s.
    mission = load_mission("no4-hover")
    short = run_sim(mission, duration_s=2.0).series
    assert short["t_s"][-1] == pytest.approx(2.0)
    reference = mission.trajectory_for().evaluate(short["t_s"]).pos_derivs_m[:, 0, :]
    np.testing.assert_allclose(short["ref_pos_m"], reference, rtol=0, atol=1e-12)
