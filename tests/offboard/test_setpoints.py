"""Setpoints from the law's output: level hover, hover thrust, propagated rates."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mission.trajectories import Waypoint
from offboard import frames
from offboard.controller import ControlOutput, FLMPCController
from offboard.controller_params import ControllerParams
from offboard.model import VehicleModel
from offboard.rotations import quat_angle_between
from offboard.setpoints import (
    AttitudeSetpoint,
    RatesSetpoint,
    SetpointMode,
    TorqueSetpoint,
    hover_setpoint,
    lead_time_s,
    make_setpoint,
    normalize_torque,
    propagate_attitude,
)
from offboard.state import VehicleState

MODEL = VehicleModel(
    mass_kg=2.0, inertia_kg_m2=(1.25, 1.25, 2.5), thrust_min_n=0.0, thrust_max_n=40.0,
    torque_max_n_m=(2.0, 2.0, 0.5),
)  # fmt: skip
PERIOD = 0.01


def _yawed(yaw_enu: float) -> np.ndarray:
    return np.array([math.cos(yaw_enu / 2), 0.0, 0.0, math.sin(yaw_enu / 2)])


def _hover_state(yaw_enu: float = 0.0) -> VehicleState:
    return VehicleState(0.0, np.zeros(3), np.zeros(3), _yawed(yaw_enu), np.zeros(3))


def _output(thrust_n: float, torque: np.ndarray) -> ControlOutput:
    nan = np.full(14, np.nan)
    return ControlOutput(
        t_s=0.0, thrust_n=thrust_n, torque_n_m=torque, V=np.zeros(4), W=nan, reference_W=nan, ref_pos_m=np.zeros(3),
        d_hat=np.zeros(3), xi1_n=thrust_n, xi2_n_s=0.0, mpc_status="ok", used_solver=False,
        solve_time_s=0.0, fault=None,
    )  # fmt: skip


@pytest.mark.parametrize("yaw_enu", [0.0, 0.7, -2.5])
def test_that_the_controller_at_hover_asks_for_the_level_attitude_with_ned_yaw(yaw_enu):
    controller = FLMPCController(
        MODEL,
        ControllerParams(),
        Waypoint(target_m=(0.0, 0.0, 0.0), yaw_rad=yaw_enu, duration_s=10.0),
    )
    output = controller.update(_hover_state(yaw_enu))
    sp = make_setpoint(SetpointMode.ATTITUDE, output, _hover_state(yaw_enu), MODEL, 0.2)
    assert isinstance(sp, AttitudeSetpoint)
    yaw_ned = frames.yaw_enu_to_ned(yaw_enu)
    level_ned = np.array([math.cos(yaw_ned / 2), 0.0, 0.0, math.sin(yaw_ned / 2)])
    assert quat_angle_between(sp.q_ned_frd, level_ned) < 1e-6
    assert_allclose(sp.body_rates_frd, 0.0, atol=1e-9)
    assert sp.thrust_norm == pytest.approx(MODEL.hover_thrust_normalized, abs=1e-6)


def test_that_hover_thrust_normalises_to_the_models_hover_fraction():
    out = _output(MODEL.hover_thrust_n, np.zeros(3))
    for mode in SetpointMode:
        sp = make_setpoint(mode, out, _hover_state(), MODEL, PERIOD)
        assert sp.thrust_norm == pytest.approx(MODEL.hover_thrust_normalized, abs=1e-12)


def test_that_a_known_torque_gives_the_expected_propagated_rate():
    # From rest, w x Jw = 0 on a single axis: w(T) = tau T / J exactly.
    torque_flu = np.array([0.5, 0.0, 0.0])
    out = _output(MODEL.hover_thrust_n, torque_flu)
    lead = 0.2
    sp = make_setpoint(SetpointMode.RATES, out, _hover_state(), MODEL, lead)
    assert isinstance(sp, RatesSetpoint)
    assert_allclose(sp.body_rates_frd, [0.5 * lead / 1.25, 0.0, 0.0], atol=1e-12)
    # Pitch in FLU (+y, nose down) is pitch in FRD with the sign flipped (nose up +y).
    out = _output(MODEL.hover_thrust_n, np.array([0.0, 0.25, 0.0]))
    sp = make_setpoint(SetpointMode.RATES, out, _hover_state(), MODEL, lead)
    assert_allclose(sp.body_rates_frd, [0.0, -0.25 * lead / 1.25, 0.0], atol=1e-12)


def test_that_the_propagated_attitude_is_the_integrated_rate_angle():
    # Constant roll acceleration a from rest: angle a T^2 / 2.
    q, w = propagate_attitude(
        np.array([1.0, 0, 0, 0]), np.zeros(3), np.array([0.5, 0, 0]), MODEL, 0.3
    )
    angle = 0.5 * (0.5 / 1.25) * 0.3**2
    assert_allclose(q, [math.cos(angle / 2), math.sin(angle / 2), 0.0, 0.0], atol=1e-10)
    assert_allclose(w, [0.5 / 1.25 * 0.3, 0.0, 0.0], atol=1e-12)


def test_that_a_spinning_free_body_conserves_its_angular_momentum():
    rng = np.random.default_rng(3)
    w0 = rng.normal(size=3)
    q, w = propagate_attitude(np.array([1.0, 0, 0, 0]), w0, np.zeros(3), MODEL, 1.0)
    inertia = np.array(MODEL.inertia_kg_m2)
    from offboard.rotations import quat_to_rotmat

    assert_allclose(quat_to_rotmat(q) @ (inertia * w), inertia * w0, atol=1e-8)


def test_that_torque_is_normalised_per_axis_in_frd_and_clipped():
    sp = make_setpoint(
        SetpointMode.TORQUE, _output(20.0, np.array([1.0, 1.0, 1.0])), _hover_state(), MODEL, 0.0
    )
    assert isinstance(sp, TorqueSetpoint)
    assert_allclose(sp.torque_norm_frd, [0.5, -0.5, -1.0])
    assert_allclose(normalize_torque(np.array([-0.25, 0.0, 0.1]), MODEL), [-0.125, 0.0, -0.2])


@pytest.mark.parametrize("mode", [SetpointMode.ATTITUDE, SetpointMode.RATES])
def test_that_the_thrust_sent_is_the_laws_for_the_coming_period_not_taken_ahead(mode):
    """The attitude is taken a lag ahead; the thrust, which the autopilot applies at once,
    is the step's mean over the period even while the thrust ramps."""
    ramping = dataclasses.replace(_output(20.0, np.zeros(3)), xi1_n=21.0, xi2_n_s=50.0)
    sp = make_setpoint(mode, ramping, _hover_state(), MODEL, 0.3)
    assert sp.thrust_norm == pytest.approx(20.0 / MODEL.thrust_max_n)


def test_that_lead_time_adds_the_inner_loop_lag_only_when_modelled():
    assert lead_time_s(SetpointMode.ATTITUDE, 0.01, 0.19, 0.06, True) == pytest.approx(0.2)
    assert lead_time_s(SetpointMode.RATES, 0.01, 0.19, 0.06, True) == pytest.approx(0.07)
    assert lead_time_s(SetpointMode.ATTITUDE, 0.01, 0.19, 0.06, False) == pytest.approx(0.01)
    assert lead_time_s(SetpointMode.TORQUE, 0.01, 0.19, 0.06, True) == 0.0


def test_that_the_hover_setpoint_keeps_the_heading_and_levels():
    yaw_ned = 1.1
    tilted = frames.quat_enu_flu_to_ned_frd(
        np.array([math.cos(0.1), math.sin(0.1), 0.0, 0.0])
    )  # some attitude; replace the heading below
    q = np.array([math.cos(yaw_ned / 2), 0.0, 0.0, math.sin(yaw_ned / 2)])
    sp = hover_setpoint(SetpointMode.ATTITUDE, q, MODEL)
    assert quat_angle_between(sp.q_ned_frd, q) < 1e-9
    assert hover_setpoint(SetpointMode.ATTITUDE, tilted, MODEL).thrust_norm == pytest.approx(0.4905)


def test_that_the_flat_rates_are_the_derivative_of_the_flat_attitude() -> None:
    from offboard.rotations import quat_to_rotmat
    from offboard.setpoints import flat_attitude_ahead

    W = np.array([0.0, 1.0, 1.5, -0.8, 0.0, -0.5, -2.0, 1.1, 0.0, 0.3, 0.7, 0.4, 0.6, 0.9])
    V = np.array([2.0, -1.0, 0.5, 0.3])
    output = ControlOutput(
        t_s=0.0, thrust_n=20.0, torque_n_m=np.zeros(3), V=V, W=W, reference_W=W, ref_pos_m=np.zeros(3), d_hat=np.zeros(3),
        xi1_n=20.0, xi2_n_s=0.0, mpc_status="fast_path", used_solver=False, solve_time_s=0.0, fault=None,
    )  # fmt: skip
    h, eps = 0.2, 1e-6
    q, rates = flat_attitude_ahead(output, MODEL, h)
    ahead = quat_to_rotmat(flat_attitude_ahead(output, MODEL, h + eps)[0])
    behind = quat_to_rotmat(flat_attitude_ahead(output, MODEL, h - eps)[0])
    omega_x = quat_to_rotmat(q).T @ (ahead - behind) / (2 * eps)
    assert_allclose([omega_x[2, 1], omega_x[0, 2], omega_x[1, 0]], rates, atol=1e-6)


@pytest.mark.parametrize("airframe_name", ["paper", "sih-quadx"])
def test_that_a_normalised_torque_comes_back_as_the_same_torque_through_the_sitls_mixer(
    airframe_name,
):
    """The law's torque, normalised for SET_ACTUATOR_CONTROL_TARGET, through the bundled
    SITL's PX4 allocator (motor commands), rotor speeds and the airframe's own mixer
    matrix: the body torque the rotors then give is the law's (a unit mismatch here had
    torque mode fly 2.3x the planned roll torque on the paper airframe)."""
    from mission.airframes import controller_model, load_airframe
    from sitl_plant.px4.allocation import ControlAllocator

    airframe = load_airframe(airframe_name)
    model = controller_model(airframe)
    allocator = ControlAllocator(airframe)
    hover = model.hover_thrust_normalized
    for torque_flu in ([0.2, 0.0, 0.0], [0.0, -0.3, 0.0], [0.0, 0.0, 0.05], [0.1, 0.15, -0.03]):
        scaled = np.asarray(torque_flu) * model.torque_max_n_m[0] / 3.0  # well inside saturation
        scaled[2] = torque_flu[2] * model.torque_max_n_m[2] / 0.2
        norm = normalize_torque(scaled, model)
        result = allocator.allocate_floats(tuple(norm.tolist()), (0.0, 0.0, -hover))
        assert min(result.motor_commands) > 0.0 and max(result.motor_commands) < 1.0
        speeds = np.array(allocator.rotor_speeds_floats(result.motor_commands))
        wrench = airframe.mixer_matrix() @ speeds**2  # [T, tau_frd]
        assert_allclose(frames.frd_to_flu(wrench[1:]), scaled, rtol=1e-9, atol=1e-9)
