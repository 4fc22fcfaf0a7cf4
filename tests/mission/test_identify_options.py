"""``flmpc identify --rate-step``: longer rate steps for a slow rate loop, at a rate
lowered so that a step tilts no more than the default's, and a bad value refused."""

from __future__ import annotations

import pytest

from mission.cli import main
from mission.identify import MAX_RATE_STEP_TILT_RAD, rate_step_plan
from offboard.identification import StepPlan


def test_that_the_default_rate_step_is_the_default_plan() -> None:
    assert rate_step_plan(StepPlan.rate_step_s) == StepPlan()


@pytest.mark.parametrize("step_s", [0.4, 0.6, 1.5])
def test_that_a_longer_rate_step_tilts_no_more_than_the_default(step_s: float) -> None:
    plan = rate_step_plan(step_s)
    assert plan.rate_step_s == step_s
    assert plan.rate_rad_s * step_s == pytest.approx(MAX_RATE_STEP_TILT_RAD)
    assert plan.rate_rad_s * step_s <= StepPlan().rate_rad_s * StepPlan().rate_step_s + 1e-12
    # the rate segments still start more than the control-mode refresh before the step
    starts = [s for s, _, kind, _ in plan.segments() if kind == "rate"]
    assert all(plan.rates_at(s - 0.6) is not None for s in starts)


@pytest.mark.parametrize("value", ["0.05", "2", "nan"])
def test_that_a_rate_step_out_of_range_is_refused_before_anything_starts(value, capsys) -> None:
    code = main(["identify", "--connect", "udpin://127.0.0.1:9", "--rate-step", value])
    err = capsys.readouterr().err
    assert code == 2
    assert "--rate-step" in err and "0.1 to 1.5 s" in err
