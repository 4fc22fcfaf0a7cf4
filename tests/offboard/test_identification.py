"""The step plan `flmpc identify` flies and the checks on its fit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from offboard.identification import (
    CONTROL_MODE_REFRESH_S,
    MAX_FIT_RMS,
    StepPlan,
    fit_first_order,
    fit_plan,
)

RATE_S = 0.01  # the log's sample period in these tests


def first_order(t: np.ndarray, tau_s: float, delay_s: float) -> np.ndarray:
    return 1.0 - np.exp(-np.maximum(t - delay_s, 0.0) / tau_s)


def flown(plan: StepPlan, attitude, rate) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A log of the plan in which each step's response is ``attitude(t)`` / ``rate(t)``
    (normalised, t from the step), zero elsewhere."""
    t = np.arange(0.0, plan.duration_s, RATE_S)
    euler, rates = np.zeros((t.size, 3)), np.zeros((t.size, 3))
    for start, end, kind, axis in plan.segments():
        window = (t >= start) & (t < end)
        if kind == "attitude":
            euler[window, axis] = plan.angle_rad * attitude(t[window] - start)
        else:
            rates[window, axis] = plan.rate_rad_s * rate(t[window] - start)
    return t, euler, rates


def test_that_a_first_order_response_is_fitted_to_its_time_constant_and_delay():
    t = np.arange(0.0, 1.0, RATE_S)
    fit = fit_first_order(t, first_order(t, 0.2, 0.03))
    assert fit.tau_s == pytest.approx(0.2, rel=0.03)
    assert fit.delay_s == pytest.approx(0.03, abs=0.002)
    assert fit.rms_residual < 0.01


def test_that_each_rate_step_is_flown_rates_only_from_longer_before_than_the_mode_refresh():
    plan = StepPlan()
    for start, end, kind, axis in plan.segments():
        if kind != "rate":
            continue
        before = np.arange(start - plan.rate_lead_s, start, 0.01)
        assert plan.rate_lead_s > CONTROL_MODE_REFRESH_S
        assert all(np.array_equal(plan.rates_at(t), np.zeros(3)) for t in before)
        step = plan.rates_at(start)
        assert step is not None and step[axis] == plan.rate_rad_s
        back = plan.rates_at(end)
        assert back is not None and back[axis] == -plan.rate_rad_s  # to level again
        assert plan.rates_at(start - plan.rate_lead_s - 0.01) is None  # attitude setpoints
    with pytest.raises(ValueError, match="rate_lead_s"):
        StepPlan(rate_lead_s=0.25)


def test_that_a_good_fit_has_no_problems_and_its_figures():
    plan = StepPlan()
    result = fit_plan(
        plan,
        *flown(plan, lambda t: first_order(t, 0.2, 0.05), lambda t: first_order(t, 0.04, 0.02)),
    )
    assert result.problems == ()
    assert result.figures["attitude_time_constant_s"] == pytest.approx(0.25, rel=0.05)
    assert result.figures["rate_time_constant_s"] == pytest.approx(0.06, rel=0.05)
    t90 = 0.05 + 0.2 * math.log(10.0)
    assert_allclose(result.figures["attitude_roll_t90_s"], t90, atol=RATE_S)


def test_that_a_rate_step_that_never_reaches_90_percent_is_a_problem_named():
    # identify's rate steps on PX4 sent right after attitude setpoints: a rate command
    # for ~50 ms or not at all, the rest the attitude loop holding level
    plan = StepPlan()
    result = fit_plan(
        plan, *flown(plan, lambda t: first_order(t, 0.2, 0.05), lambda t: 0.35 * (t < 0.05))
    )
    assert math.isnan(result.figures["rate_roll_t90_s"])
    assert any(p.startswith("rate_roll step: never reached 90 %") for p in result.problems)
    assert any(p.startswith("rate_pitch step:") for p in result.problems)
    assert not any(p.startswith("attitude") for p in result.problems)


def test_that_a_response_no_first_order_lag_describes_is_a_poor_fit():
    plan = StepPlan()
    ringing = lambda t: 1.0 - np.cos(25.0 * t) * np.exp(-t)  # noqa: E731
    result = fit_plan(plan, *flown(plan, ringing, lambda t: first_order(t, 0.04, 0.02)))
    assert result.figures["attitude_fit_rms"] > MAX_FIT_RMS
    assert any("attitude_roll step: first-order fit residual" in p for p in result.problems)


def test_that_a_log_without_a_step_is_a_problem_not_a_nan_figure_written():
    plan = StepPlan()
    t, euler, rates = flown(plan, lambda t: first_order(t, 0.2, 0.05), lambda t: t * 0.0)
    rates[:, 1] = np.nan
    result = fit_plan(plan, t, euler, rates)
    assert any(p.startswith("rate_pitch step:") and "finite" in p for p in result.problems)
