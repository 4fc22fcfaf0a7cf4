"""What an in-process flight records, and what a campaign's case leaves out."""

import json

import numpy as np

from mission.config import load_mission
from mission.sim import COLUMNS, run_sim

WALL_CLOCK_KEYS = ("wall_s", "real_time_factor", "mpc_solve_ms")


def test_that_a_flight_without_the_attitude_series_has_the_same_summary_and_other_series() -> None:
    mission = load_mission("no4")  # gusts and the observer: every summary figure is there
    full = run_sim(mission, duration_s=2.0)
    lean = run_sim(mission, duration_s=2.0, attitude=False)
    assert set(full.series) == {name for name, _ in COLUMNS}
    assert set(full.series) - set(lean.series) == {"euler_rad", "att_ref_euler_rad"}
    for name, values in lean.series.items():
        if name != "solve_time_s":  # the solver's wall clock
            assert values.tobytes() == full.series[name].tobytes(), name
    figures = [
        json.dumps(
            {k: v for k, v in run.summary.items() if k not in WALL_CLOCK_KEYS}, sort_keys=True
        )
        for run in (lean, full)
    ]  # as text: NaN figures (nothing after 10 s) compare equal
    assert figures[0] == figures[1]
    # the attitude series are the vehicle's and the reference's, every step
    assert full.series["euler_rad"].shape == (201, 3)
    assert np.isfinite(full.series["att_ref_euler_rad"]).all()
