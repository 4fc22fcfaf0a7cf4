"""Numerical faults: each has a defined fallback and a counter, and the loop goes on."""

import math

import numpy as np

from mission.trajectories import Helix
from offboard.controller import FLMPCController
from offboard.controller_params import ControllerParams
from offboard.faults import Fault
from offboard.model import VehicleModel
from offboard.mpc import NO_TIME_LIMIT_S
from offboard.rotations import rotmat_from_euler_zyx, rotmat_to_quat
from offboard.state import VehicleState

MODEL = VehicleModel(2.0, (1.25, 1.25, 2.5), 0.0, 64.0, (3.4, 3.4, 0.39))


def state(q=(1.0, 0.0, 0.0, 0.0), pos=(0.0, 0.0, 0.0), t=1.0) -> VehicleState:
    return VehicleState(t, np.array(pos, float), np.zeros(3), np.array(q, float), np.zeros(3))


def test_that_a_nan_state_gives_hover_thrust_and_is_counted() -> None:
    controller = FLMPCController(MODEL, ControllerParams(), Helix())
    out = controller.update(state(pos=(math.nan, 0.0, 0.0)))
    assert out.fault is Fault.NONFINITE_STATE
    assert out.thrust_n == MODEL.hover_thrust_n
    np.testing.assert_array_equal(out.torque_n_m, 0.0)
    assert controller.faults.count(Fault.NONFINITE_STATE) == 1
    # The loop goes on (the solver's wall-clock budget may run out on a loaded machine).
    assert controller.update(state()).fault is None


def test_that_an_extreme_tilt_levels_the_vehicle() -> None:
    controller = FLMPCController(MODEL, ControllerParams(), Helix())
    tilted = rotmat_to_quat(rotmat_from_euler_zyx(math.radians(80.0), 0.0, 0.0))
    out = controller.update(state(q=tilted))
    assert out.fault is Fault.TILT_LIMIT
    assert out.torque_n_m[0] < 0.0  # rolls back towards level
    assert controller.faults.count(Fault.TILT_LIMIT) == 1


def test_that_thrust_near_zero_is_refused() -> None:
    controller = FLMPCController(MODEL, ControllerParams(), Helix())
    controller.reset(xi1_n=0.0)
    assert controller.update(state()).fault is Fault.THRUST_LOW


def test_that_a_failed_qp_uses_the_shifted_plan_and_is_counted() -> None:
    controller = FLMPCController(MODEL, ControllerParams(), Helix())
    far = state(pos=(0.0, 0.0, -3.0), t=0.0)
    controller.update(far)
    for chain in controller.mpc.chains:
        chain._solver.update_settings(max_iter=1)
    controller.mpc.fast_path = False
    out = controller.update(state(pos=(0.0, 0.0, -3.0), t=0.01))
    assert out.fault is Fault.QP_FAILED
    assert controller.faults.count(Fault.QP_FAILED) == 1
    assert math.isfinite(out.thrust_n) and np.all(np.isfinite(out.torque_n_m))


def test_that_the_solver_has_a_wall_clock_budget_only_in_a_real_time_flight() -> None:
    budget = ControllerParams().mpc.solver_time_limit_s
    for wall_clock, limit in ((False, NO_TIME_LIMIT_S), (True, budget)):
        controller = FLMPCController(MODEL, ControllerParams(), Helix(), wall_clock=wall_clock)
        assert {chain._solver.settings.time_limit for chain in controller.mpc.chains} == {limit}


def test_that_a_qp_over_its_time_budget_uses_the_shifted_plan_and_is_counted() -> None:
    controller = FLMPCController(MODEL, ControllerParams(), Helix(), wall_clock=True)
    controller.update(state(pos=(0.0, 0.0, -3.0), t=0.0))
    before = controller.faults.count(Fault.QP_TIME_BUDGET)  # a loaded machine may already hit it
    for chain in controller.mpc.chains:
        chain._solver.update_settings(time_limit=1e-9)
    controller.mpc.fast_path = False
    out = controller.update(state(pos=(0.0, 0.0, -3.0), t=0.01))
    assert out.fault is Fault.QP_TIME_BUDGET
    assert controller.faults.count(Fault.QP_TIME_BUDGET) == before + 1
    assert math.isfinite(out.thrust_n) and np.all(np.isfinite(out.torque_n_m))


def test_that_a_non_finite_law_output_falls_back_to_hover_hold() -> None:
    controller = FLMPCController(MODEL, ControllerParams(), Helix())
    controller.xi2 = math.inf  # a corrupted thrust ramp makes the law's output non-finite
    out = controller.update(state())
    assert out.fault in (Fault.NONFINITE_OUTPUT, Fault.NONFINITE_STATE)
    assert math.isfinite(out.thrust_n) and np.all(np.isfinite(out.torque_n_m))
    assert controller.update(state(t=1.01)).fault is None  # the loop goes on
