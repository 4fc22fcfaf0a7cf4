"""The nonlinear MPC (``--controller nmpc``): an equilibrium at hover, the RTI's fixed
point is the full solve's, the helix tracked in process, the FL-MPC's faults and
fallbacks."""

import dataclasses
import math

import numpy as np
import pytest

pytest.importorskip("casadi")

from mission.airframes import controller_model, load_airframe
from mission.config import load_mission
from mission.sim import run_sim
from mission.trajectories import Helix
from offboard.controller_params import ControllerParams
from offboard.faults import Fault
from offboard.nmpc import NS, IpoptSolver, NmpcResult, RtiSolver
from offboard.nmpc_controller import NmpcController, NmpcPlanner
from offboard.nmpc_params import NmpcParams
from offboard.reference import FlatReference
from offboard.rotations import quat_angle_between
from offboard.state import VehicleState
from offboard.validation import InvalidValue

MODEL = controller_model(load_airframe("paper"))
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


class Still:
    """The origin, at rest, heading along x."""

    duration_s = 10.0

    def evaluate(self, t_s: np.ndarray) -> FlatReference:
        n = len(t_s)
        return FlatReference(np.asarray(t_s, float), np.zeros((n, 5, 3)), np.zeros((n, 3)))


def hovering(t: float = 0.0, pos=(0.0, 0.0, 0.0)) -> VehicleState:
    return VehicleState(t, np.array(pos, float), np.zeros(3), LEVEL.copy(), np.zeros(3))


def params(**nmpc: object) -> ControllerParams:
    return dataclasses.replace(ControllerParams(), nmpc=NmpcParams(**nmpc))  # type: ignore[arg-type]


@pytest.mark.parametrize("solver", ["rti", "ipopt"])
def test_that_hover_is_an_equilibrium(solver: str) -> None:
    law = NmpcController(MODEL, params(solver=solver), Still(), lead_s=0.2)
    for k in range(3):
        out = law.update(hovering(0.01 * k))
        assert out.fault is None and out.mpc_status == "solved"
        assert out.thrust_n == pytest.approx(MODEL.hover_thrust_n, abs=1e-4)
        np.testing.assert_allclose(out.torque_n_m, 0.0, atol=1e-6)
        assert out.attitude_ahead is not None
        q, rates = out.attitude_ahead
        assert quat_angle_between(q, LEVEL) < 1e-6
        np.testing.assert_allclose(rates, 0.0, atol=1e-6)


def test_that_the_rti_iterated_converges_to_the_ipopt_solution() -> None:
    """On one fixed problem (the helix's start, whose reference velocity the vehicle does
    not have), SQP steps from a cold start reach the full solve's optimum."""
    law = NmpcController(MODEL, params(), Helix())
    ocp = law.ocp
    state = hovering()
    nodes, _, _ = law._references(state, 0.0, np.zeros(3))
    x0 = np.concatenate([state.pos_m, state.vel_m_s, state.q_wxyz, state.rates_rad_s])
    par = ocp.parameters(x0, np.zeros(3), nodes)
    lower, upper = law._lower, law._upper
    cold = ocp.initial_guess(x0, MODEL.hover_thrust_n)
    full = IpoptSolver(ocp, tol=1e-10).solve(cold, par, lower, upper)
    assert full.status == "solved"
    rti = RtiSolver(ocp, eps=1e-9)
    z = cold
    costs = []
    for _ in range(12):
        z = rti.solve(z, par, lower, upper).z
        costs.append(float(ocp.cost(z, par)))
    _, inputs = ocp.split(z)
    _, reference = ocp.split(full.z)
    # thrust in N, torques in N m: a thousandth of a newton and better
    np.testing.assert_allclose(inputs, reference, atol=1e-3)
    assert costs[-1] == pytest.approx(float(ocp.cost(full.z, par)), rel=1e-6)
    assert abs(costs[-1] - costs[-2]) < 1e-6 * costs[-1]  # converged, not still moving


def test_that_the_nmpc_tracks_the_helix_in_process() -> None:
    """The paper's helix (No.3) for 10 s: the start transient (the reference starts with
    a velocity the vehicle does not have) within 6 cm RMS (0.051 m measured; the FL-MPC
    0.099 m), then on the reference."""
    result = run_sim(load_mission("no3"), duration_s=10.0, controller="nmpc")
    summary = result.summary
    assert summary["faults"] == {f.value: 0 for f in Fault}
    assert summary["rmse_m"]["3d"] < 0.06
    series = result.series
    late = series["t_s"] >= 8.0
    error = np.linalg.norm(series["pos_m"][late] - series["ref_pos_m"][late], axis=1)
    assert error.max() < 1e-3
    assert summary["mpc_solve_ms"]["median"] > 0.0 and summary["controller"] == "nmpc"


def _fly_with(mission_name: str, qp_solver: str, duration_s: float):  # type: ignore[no-untyped-def]
    mission = load_mission(mission_name)
    nmpc = dataclasses.replace(mission.controller.nmpc, qp_solver=qp_solver)
    mission = dataclasses.replace(
        mission, controller=dataclasses.replace(mission.controller, nmpc=nmpc)
    )
    return run_sim(mission, duration_s=duration_s, controller="nmpc")


@pytest.mark.parametrize("qp_solver", ["hpipm", "qrqp"])
def test_that_each_qp_solver_flies_the_helix_as_osqp(qp_solver: str) -> None:
    """The same RTI with another QP solver, 1 s of the helix-sih start: the same flight,
    within OSQP's own tolerance (1e-4)."""
    reference, other = _fly_with("helix-sih", "osqp", 1.0), _fly_with("helix-sih", qp_solver, 1.0)
    assert other.summary["faults"] == reference.summary["faults"] == {f.value: 0 for f in Fault}
    np.testing.assert_allclose(other.series["thrust_n"], reference.series["thrust_n"], atol=0.02)
    np.testing.assert_allclose(
        other.series["torque_n_m"], reference.series["torque_n_m"], atol=1e-3
    )
    np.testing.assert_allclose(other.series["pos_m"], reference.series["pos_m"], atol=1e-4)


def test_that_hpipm_flies_the_start_of_no1_as_osqp() -> None:
    """No.1's step to a waypoint 14 m away, the hardest QPs of the missions (qrqp breaks
    the input bounds there): HPIPM converges on each and flies OSQP's flight."""
    reference, other = _fly_with("no1", "osqp", 1.0), _fly_with("no1", "hpipm", 1.0)
    assert other.summary["faults"]["qp_failed"] == 0
    np.testing.assert_allclose(other.series["thrust_n"], reference.series["thrust_n"], atol=0.05)
    np.testing.assert_allclose(
        other.series["torque_n_m"], reference.series["torque_n_m"], atol=0.01
    )


@pytest.mark.parametrize("qp_solver", ["hpipm", "osqp"])
def test_that_a_tilt_bound_out_of_reach_is_dropped_for_the_step(qp_solver: str) -> None:
    """30 degrees of roll, turning further at 1 rad/s: the torque bound cannot bring the
    plan within the 45 degree tilt bound; the QP is solved again without it ("relaxed",
    as the FL-MPC's state box), no fault, and the law torques against the turn."""
    law = NmpcController(MODEL, params(qp_solver=qp_solver), Still())
    q = np.array([math.cos(math.radians(15.0)), math.sin(math.radians(15.0)), 0.0, 0.0])
    out = law.update(VehicleState(0.0, np.zeros(3), np.zeros(3), q, np.array([1.0, 0.0, 0.0])))
    assert out.mpc_status == "relaxed" and out.fault is None
    assert law.faults.total() == 0
    assert out.torque_n_m[0] == pytest.approx(
        -law._upper[NS + 1], rel=1e-3
    )  # full opposite roll torque


# the paper airframe's attitude loop (its inner_loop: 0.311 s) behind a 100 Hz law
ATTITUDE_LEAD_S = 0.01 + 0.311


def test_that_through_an_inner_loop_the_plan_s_rates_follow_its_commands_with_its_lag() -> None:
    law = NmpcController(MODEL, params(), Still(), lead_s=ATTITUDE_LEAD_S)
    assert law.ocp.problem.inner_loop_lag_s == pytest.approx(0.311)
    x0 = np.concatenate([np.zeros(6), LEVEL, np.zeros(3)])
    command = np.array([MODEL.hover_thrust_n, 0.5, -0.2, 0.1])
    end = np.asarray(law.ocp.propagate(x0, command, np.zeros(3), 0.05)).reshape(-1)
    # a first-order loop: w(h) = w_c (1 - exp(-h / tau)), RK4 within 1e-6
    np.testing.assert_allclose(end[10:13], command[1:] * -math.expm1(-0.05 / 0.311), atol=1e-6)
    # the torque such a command asks of the rotors, J (w_c - w) / tau from rest
    inertia = np.asarray(MODEL.inertia_kg_m2)
    z = law.ocp.join(np.tile(x0, (law.ocp.n + 1, 1)), np.tile(command, (law.ocp.n, 1)))
    np.testing.assert_allclose(law.ocp.first_torque(z), inertia * command[1:] / 0.311)


def test_that_a_turn_the_autopilot_began_is_planned_back_within_the_tilt_bound() -> None:
    """The state of the relaxed case above, through the autopilot's attitude loop (which
    turns the vehicle with all of its rotors' torque, not the plan's share of it): the
    plan stops the turn within the 45 degree bound, no relaxing, commanding against it."""
    law = NmpcController(MODEL, params(), Still(), lead_s=ATTITUDE_LEAD_S)
    q = np.array([math.cos(math.radians(15.0)), math.sin(math.radians(15.0)), 0.0, 0.0])
    out = law.update(VehicleState(0.0, np.zeros(3), np.zeros(3), q, np.array([1.0, 0.0, 0.0])))
    assert out.mpc_status == "solved" and out.fault is None
    assert law._plan is not None
    states, inputs = law.ocp.split(law._plan[1])
    cos_tilt = 1 - 2 * (states[:, 7] ** 2 + states[:, 8] ** 2)
    assert np.degrees(np.arccos(cos_tilt.min())) < 45.0 + 1e-3
    assert inputs[0, 1] < 0.0 and out.torque_n_m[0] < 0.0


def test_that_a_qp_plugin_missing_from_casadi_is_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    import casadi

    monkeypatch.setattr(casadi, "has_conic", lambda name: name != "hpipm")
    with pytest.raises(InvalidValue) as raised:
        NmpcPlanner(MODEL, params(qp_solver="hpipm"), wall_clock=False)
    message = str(raised.value)
    assert len(message.splitlines()) == 1
    assert message.startswith("controller.nmpc.qp_solver: got 'hpipm', expected a QP plugin")


def _failing(status: str):  # type: ignore[no-untyped-def]
    def solve(z, par, lower, upper):  # type: ignore[no-untyped-def]
        return NmpcResult(z, status, 1)

    return solve


def test_that_a_failed_solve_flies_the_shifted_plan_and_is_counted() -> None:
    law = NmpcController(MODEL, params(), Helix())
    first = law.update(hovering())
    plan = law._plan
    assert plan is not None
    # a step later than one interval (a stalled link): the plan's second input
    expected = law.ocp.shifted(plan[1], 0.06)
    law.solver.solve = _failing("failed")  # type: ignore[method-assign]
    out = law.update(hovering(0.06))
    assert out.fault is Fault.QP_FAILED and out.mpc_status == "failed"
    assert law.faults.count(Fault.QP_FAILED) == 1
    _, inputs = law.ocp.split(expected)
    assert out.thrust_n == pytest.approx(inputs[0, 0])
    np.testing.assert_allclose(out.torque_n_m, inputs[0, 1:])
    assert out.thrust_n != pytest.approx(first.thrust_n)  # the plan, not the last command


def test_that_a_failed_first_solve_flies_the_hover_plan() -> None:
    law = NmpcController(MODEL, params(), Still())
    law.solver.solve = _failing("failed")  # type: ignore[method-assign]
    out = law.update(hovering())
    assert out.fault is Fault.QP_FAILED
    assert out.thrust_n == pytest.approx(MODEL.hover_thrust_n)
    np.testing.assert_allclose(out.torque_n_m, 0.0)


def test_that_only_a_real_time_flight_limits_the_solve() -> None:
    assert NmpcController(MODEL, params(), Helix()).time_limit_s is None
    law = NmpcController(MODEL, params(), Helix(), wall_clock=True)
    assert law.time_limit_s == pytest.approx(0.8 * law.period_s)
    late = NmpcController(MODEL, params(solver_time_limit_s=1e-9), Helix(), wall_clock=True)
    out = late.update(hovering())
    assert out.fault is Fault.QP_TIME_BUDGET and out.mpc_status == "time_budget"
    assert late.faults.count(Fault.QP_TIME_BUDGET) == 1
    assert math.isfinite(out.thrust_n) and np.isfinite(out.torque_n_m).all()


def test_that_a_nan_state_gives_the_hover_hold_law_and_the_loop_goes_on() -> None:
    law = NmpcController(MODEL, params(), Still())
    out = law.update(hovering(pos=(math.nan, 0.0, 0.0)))
    assert out.fault is Fault.NONFINITE_STATE
    assert out.thrust_n == MODEL.hover_thrust_n
    assert law.faults.count(Fault.NONFINITE_STATE) == 1
    assert law.update(hovering(0.01)).fault is None


def test_that_a_planner_built_beforehand_serves_the_clock_it_was_built_for() -> None:
    planner = NmpcPlanner(MODEL, params(), wall_clock=True)
    real_time = NmpcController(MODEL, params(), Helix(), wall_clock=True, planner=planner)
    assert real_time.solver is planner.solver and real_time.time_limit_s == planner.time_limit_s
    lockstep = NmpcController(MODEL, params(), Helix(), planner=planner)
    assert lockstep.solver is not planner.solver and lockstep.time_limit_s is None


def test_that_a_planner_built_beforehand_serves_only_the_lead_it_models() -> None:
    planner = NmpcPlanner(MODEL, params(), wall_clock=False, lead_s=ATTITUDE_LEAD_S)
    same = NmpcController(MODEL, params(), Helix(), lead_s=ATTITUDE_LEAD_S, planner=planner)
    assert same.solver is planner.solver
    torque = NmpcController(MODEL, params(), Helix(), lead_s=0.0, planner=planner)
    assert torque.solver is not planner.solver
    assert torque.ocp.problem.inner_loop_lag_s == 0.0
