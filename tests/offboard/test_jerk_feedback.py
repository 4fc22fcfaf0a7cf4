"""Where the chains' jerk comes from: measured (torque mode) or the plan's own
(attitude and rates modes, ``inner_loop``), and how a bad value is refused."""

import numpy as np
import pytest

from mission.trajectories import Helix
from offboard.controller import JERK, ControllerParams, FLMPCController
from offboard.model import VehicleModel
from offboard.state import VehicleState
from offboard.validation import InvalidValue

MODEL = VehicleModel(2.0, (1.25, 1.25, 2.5), 0.0, 64.0, (3.4, 3.4, 0.39))
PERIOD = 0.01


def _spinning(t: float) -> VehicleState:
    # level, at rest, but rolling and pitching: a measured jerk far from the plan's
    return VehicleState(
        t, np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.array([0.8, -0.6, 0.0])
    )


def test_that_with_an_inner_loop_the_second_step_starts_from_the_plans_jerk() -> None:
    controller = FLMPCController(MODEL, ControllerParams(), Helix(), inner_loop=True)
    assert controller.planned_jerk
    first = controller.update(_spinning(0.0))
    second = controller.update(_spinning(PERIOD))
    # the first step has no plan yet: measured; the second: the first plan, one period on
    measured = FLMPCController(MODEL, ControllerParams(), Helix()).update(_spinning(0.0)).W[JERK]
    np.testing.assert_allclose(first.W[JERK], measured, atol=1e-12)
    np.testing.assert_allclose(second.W[JERK], first.W[JERK] + first.V[:3] * PERIOD, atol=1e-12)
    assert np.max(np.abs(second.W[JERK] - measured)) > 1.0  # it did ignore the rates


def test_that_torque_mode_feeds_back_the_measured_jerk() -> None:
    controller = FLMPCController(MODEL, ControllerParams(), Helix())
    assert not controller.planned_jerk
    controller.update(_spinning(0.0))
    again = controller.update(_spinning(PERIOD))
    fresh = FLMPCController(MODEL, ControllerParams(), Helix())
    fresh.update(_spinning(0.0))
    np.testing.assert_allclose(again.W[JERK], fresh.update(_spinning(PERIOD)).W[JERK], atol=1e-12)


@pytest.mark.parametrize(("feedback", "inner_loop", "planned"), [
    ("measured", True, False), ("planned", False, True), ("auto", True, True), ("auto", False, False),
])  # fmt: skip
def test_that_the_jerk_source_follows_the_parameter(
    feedback: str, inner_loop: bool, planned: bool
) -> None:
    params = ControllerParams(jerk_feedback=feedback)
    assert FLMPCController(MODEL, params, Helix(), inner_loop=inner_loop).planned_jerk is planned


def test_that_an_unknown_jerk_source_names_the_key() -> None:
    with pytest.raises(InvalidValue, match="jerk_feedback"):
        ControllerParams(jerk_feedback="rates")._validate()


def test_that_a_fallback_step_restarts_from_the_measured_jerk() -> None:
    controller = FLMPCController(MODEL, ControllerParams(), Helix(), inner_loop=True)
    controller.update(_spinning(0.0))
    nan_state = VehicleState(
        PERIOD, np.full(3, np.nan), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3)
    )
    assert controller.update(nan_state).fault is not None
    after = controller.update(_spinning(2 * PERIOD))
    measured = (
        FLMPCController(MODEL, ControllerParams(), Helix()).update(_spinning(2 * PERIOD)).W[JERK]
    )
    np.testing.assert_allclose(after.W[JERK], measured, atol=1e-12)
