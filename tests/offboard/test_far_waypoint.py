"""A far waypoint is approached through a reference shifted to within reach of the vehicle:
``mpc.max_position_error_m`` on the rotors, ``max_position_error_inner_loop_m`` through an
autopilot's attitude or rate loop (No.1's 14 m steps on a noisy estimate, docs/results.md)."""

import dataclasses

import numpy as np
import pytest

from mission.trajectories import Waypoint
from offboard.controller import FLMPCController
from offboard.controller_params import ControllerParams, MpcParams
from offboard.model import VehicleModel
from offboard.state import VehicleState
from offboard.validation import InvalidValue

W_POSITION = slice(0, 9, 4)  # x, y, z of W (per axis: position, velocity, acceleration, jerk)
MODEL = VehicleModel(2.0, (1.25, 1.25, 2.5), 0.0, 64.0, (3.4, 3.4, 0.39))
FAR = Waypoint(target_m=(6.0, -8.0, 10.0))  # No.1's step, one axis the other way


def _hover_offset(inner_loop: bool, params: ControllerParams) -> np.ndarray:
    law = FLMPCController(MODEL, params, FAR, inner_loop=inner_loop)
    hover = VehicleState(0.0, np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3))
    out = law.update(hover)
    return out.reference_W[W_POSITION] - out.W[W_POSITION]


def test_that_through_an_inner_loop_a_far_waypoint_is_shifted_to_the_shorter_reach() -> None:
    np.testing.assert_allclose(_hover_offset(True, ControllerParams()), [0.7, -0.7, 0.7])
    np.testing.assert_allclose(_hover_offset(False, ControllerParams()), [1.0, -1.0, 1.0])


def test_that_each_reach_is_its_own_parameter() -> None:
    mpc = MpcParams(max_position_error_m=2.0, max_position_error_inner_loop_m=0.5)
    params = dataclasses.replace(ControllerParams(), mpc=mpc)
    np.testing.assert_allclose(_hover_offset(True, params), [0.5, -0.5, 0.5])
    np.testing.assert_allclose(_hover_offset(False, params), [2.0, -2.0, 2.0])


def test_that_a_reach_of_zero_names_the_key() -> None:
    with pytest.raises(InvalidValue, match="max_position_error_inner_loop_m"):
        MpcParams(max_position_error_inner_loop_m=0.0)._validate()
