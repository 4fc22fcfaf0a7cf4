"""Where the chains' jerk comes from: measured (torque mode) or the plan's own
(attitude and rates modes, ``inner_loop``), and how a bad value is refused."""

import numpy as np
import pytest

from mission.trajectories import Helix
from offboard.controller import PLANNED_JERK, FLMPCController
from offboard.controller_params import ControllerParams
from offboard.model import VehicleModel
from offboard.state import VehicleState
from offboard.validation import InvalidValue

MODEL = VehicleModel(2.0, (1.25, 1.25, 2.5), 0.0, 64.0, (3.4, 3.4, 0.39))
PERIOD = 0.01
JERK = [3, 7, 11]  # the jerk entries of W (offboard.linearization)


def _spinning(t: float) -> VehicleState:
    # level, at rest, but rolling and pitching: a measured jerk far from the plan's
    return VehicleState(
        t, np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.array([0.8, -0.6, 0.0])
    )


def _still(t: float) -> VehicleState:
    return VehicleState(t, np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3))


def _measured_jerk(state: VehicleState) -> np.ndarray:
    return FLMPCController(MODEL, ControllerParams(), Helix()).update(state).W[JERK]


def test_that_with_an_inner_loop_the_second_step_starts_from_the_plans_jerk() -> None:
    controller = FLMPCController(MODEL, ControllerParams(), Helix(), inner_loop=True)
    assert controller.planned_jerk
    first = controller.update(_spinning(0.0))
    # the rates stop (the autopilot's doing): the measured jerk drops, the plan's does not
    second = controller.update(_still(PERIOD))
    np.testing.assert_allclose(first.W[JERK], _measured_jerk(_spinning(0.0)), atol=1e-12)
    expected = first.W[PLANNED_JERK] + first.V[:2] * PERIOD
    np.testing.assert_allclose(second.W[PLANNED_JERK], expected, atol=1e-12)
    assert np.min(np.abs(second.W[PLANNED_JERK] - _measured_jerk(_still(PERIOD))[:2])) > 1.0
    # vertical jerk is the law's own thrust rate: measured, as in torque mode
    torque_mode = FLMPCController(MODEL, ControllerParams(), Helix())
    torque_mode.update(_spinning(0.0))
    assert second.W[11] == torque_mode.update(_still(PERIOD)).W[11]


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
