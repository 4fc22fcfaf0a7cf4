"""Tests of the PX4 control cascade port (sitl_plant.px4).

Unit tests of the pure parts, then closed-loop tests on the real Plant with the
sih-quadx airframe, compared with step responses measured on PX4 SITL (SIH, v1.18
development, default gains; ../tests/data/px4-sih/):

    attitude 10 deg roll/pitch step: 90 % at 0.434 s, 10-90 % rise 0.33 s, no overshoot
    attitude 30 deg yaw step:        90 % at 0.804 s, rise 0.505 s, 22.8 % overshoot
    rate 60 deg/s roll/pitch step:   10 % at 0.037-0.045 s, 90 % at 0.143-0.173 s,
                                     peak 1.12-1.18
    rate 60 deg/s yaw step:          68.4 % of the step after 0.5 s

The tolerance asked of the port is +-30 % on these times. PX4's figures include
the MAVLink setpoint latency (about 10-15 ms: PX4's 10 % times are that much later than
the port's), which the port, fed directly, does not have.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mission.airframes import load_airframe
from sitl_plant.airframe import Airframe
from sitl_plant.physics import Plant
from sitl_plant.px4.allocation import (
    ControlAllocator,
    rotor_effectiveness,
    rotor_speeds_from_commands,
)
from sitl_plant.px4.attitude import AttitudeController
from sitl_plant.px4.control_params import Px4Params
from sitl_plant.px4.inner_loop import InnerLoop
from sitl_plant.px4.position import G_M_S2, PositionController, thrust_to_attitude
from sitl_plant.px4.rate import RateController
from sitl_plant.quat import (
    quat_angle_between,
    quat_from_axis_angle,
    quat_from_euler_zyx,
    quat_multiply,
    quat_rotate,
    quat_to_euler_zyx,
)

PX4_PARAMS_JSON = Path(__file__).resolve().parents[1] / "data" / "px4-sih" / "px4-params.json"
NAN3 = [math.nan, math.nan, math.nan]
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def airframe() -> Airframe:
    return load_airframe("sih-quadx")


@pytest.fixture
def params() -> Px4Params:
    return Px4Params.defaults()


# ---------------------------------------------------------------------------------------
# Parameters
# ---------------------------------------------------------------------------------------


def test_that_defaults_equal_the_px4_parameter_dump() -> None:
    dump = json.loads(PX4_PARAMS_JSON.read_text())
    defaults = Px4Params.defaults()
    compared = 0
    for f in fields(Px4Params):
        key = f.name.upper()
        if key in dump:
            # the dump holds float32 values
            assert getattr(defaults, f.name) == pytest.approx(dump[key], rel=1e-6), key
            compared += 1
    assert compared == len(fields(Px4Params)) - 2  # all but IMU_GYRO_CUTOFF, IMU_DGYRO_CUTOFF


def test_that_from_dict_takes_px4_names_in_any_case_and_ignores_others() -> None:
    p = Px4Params.from_dict({"MC_ROLL_P": 6.5, "mpc_xy_p": 1.2, "SIH_MASS": 2.0, "MC_AIRMODE": 1})
    assert p.mc_roll_p == 6.5
    assert p.mpc_xy_p == 1.2
    assert p.mc_airmode == 1
    assert p.mc_pitch_p == Px4Params.defaults().mc_pitch_p


def test_that_from_dict_raises_naming_a_bad_value() -> None:
    with pytest.raises(ValueError, match="MC_ROLL_P"):
        Px4Params.from_dict({"MC_ROLL_P": "fast"})
    with pytest.raises(ValueError, match="MC_AIRMODE"):
        Px4Params.from_dict({"MC_AIRMODE": 3})


# ---------------------------------------------------------------------------------------
# Attitude controller
# ---------------------------------------------------------------------------------------


def test_that_small_tilt_errors_give_p_times_the_error(params: Px4Params) -> None:
    att = AttitudeController(params)
    angle = math.radians(2.0)
    rates = att.update(quat_from_euler_zyx(angle, 0.0, 0.0), LEVEL)
    assert_allclose(rates, [params.mc_roll_p * 2 * math.sin(angle / 2), 0.0, 0.0], atol=1e-12)
    rates = att.update(quat_from_euler_zyx(0.0, -angle, 0.0), LEVEL)
    assert_allclose(rates, [0.0, -params.mc_pitch_p * 2 * math.sin(angle / 2), 0.0], atol=1e-12)


def test_that_a_small_yaw_error_gives_the_yaw_gain(params: Px4Params) -> None:
    # the yaw weight scales the angle and divides the gain: small errors see MC_YAW_P
    att = AttitudeController(params)
    angle = math.radians(1.0)
    rates = att.update(quat_from_euler_zyx(0.0, 0.0, angle), LEVEL)
    assert rates[2] == pytest.approx(params.mc_yaw_p * angle, rel=1e-3)
    assert_allclose(rates[:2], 0.0, atol=1e-12)


def test_that_rate_setpoints_are_clamped_to_the_rate_limits(params: Px4Params) -> None:
    att = AttitudeController(params)
    rates = att.update(quat_from_euler_zyx(math.radians(150), 0.0, math.radians(170)), LEVEL)
    limits = np.radians([params.mc_rollrate_max, params.mc_pitchrate_max, params.mc_yawrate_max])
    assert np.all(np.abs(rates) <= limits + 1e-12)
    assert abs(rates[0]) == pytest.approx(limits[0])


def test_that_yaw_rate_feed_forward_is_the_world_down_axis_in_body(params: Px4Params) -> None:
    att = AttitudeController(params)
    q = quat_from_euler_zyx(math.radians(30.0), 0.0, 0.3)
    base = att.update(q, q)
    ff = att.update(q, q, yaw_rate_ff_rad_s=0.5)
    assert_allclose(base, 0.0, atol=1e-12)
    # world down in body FRD for a 30 deg roll: (0, sin 30, cos 30)
    assert_allclose(ff, 0.5 * np.array([0.0, 0.5, math.sqrt(3) / 2]), atol=1e-12)
    assert_allclose(att.update(q, q, yaw_rate_ff_rad_s=math.nan), 0.0, atol=1e-12)


def tilt_error_after(params: Px4Params, q_sp: np.ndarray, duration_s: float) -> float:
    """Angle (rad) between actual and desired thrust axes after flying the rate setpoint
    kinematically (q_dot = 0.5 q [0, w_sp]) from level for ``duration_s``."""
    att = AttitudeController(params)
    q = LEVEL.copy()
    for _ in range(round(duration_s / 0.01)):
        w = att.update(q_sp, q)
        angle = float(np.linalg.norm(w)) * 0.01
        if angle > 0.0:
            q = quat_multiply(q, quat_from_axis_angle(w, angle))
    down = [0.0, 0.0, 1.0]
    cos = float(np.dot(quat_rotate(q, down), quat_rotate(q_sp, down)))
    return math.acos(min(max(cos, -1.0), 1.0))


def test_that_tilt_is_corrected_before_yaw() -> None:
    # 30 deg roll with a 150 deg heading change: the yaw weight lets the tilt lead
    q_sp = quat_from_euler_zyx(math.radians(30.0), 0.0, math.radians(150.0))
    weighted = tilt_error_after(Px4Params.from_dict({"MC_YAW_WEIGHT": 0.4}), q_sp, 0.3)
    full = tilt_error_after(Px4Params.from_dict({"MC_YAW_WEIGHT": 1.0}), q_sp, 0.3)
    assert weighted < 0.7 * full  # measured: 9.8 deg against 16.2 deg


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_that_integrating_the_rate_setpoint_converges_from_any_attitude(
    params: Px4Params, seed: int
) -> None:
    # kinematic loop q_dot = 0.5 q [0, w_sp], as PX4's AttitudeControlTest
    rng = np.random.default_rng(seed)
    att = AttitudeController(params)
    for _ in range(10):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q_sp = rng.normal(size=4)
        q_sp /= np.linalg.norm(q_sp)
        for _ in range(800):
            w = att.update(q_sp, q)
            angle = float(np.linalg.norm(w)) * 0.01
            if angle > 0.0:
                q = quat_multiply(q, quat_from_axis_angle(w, angle))
        assert quat_angle_between(q, q_sp) < math.radians(0.1)


def test_that_an_upside_down_setpoint_still_produces_a_rotation(params: Px4Params) -> None:
    att = AttitudeController(params)
    flipped = quat_from_euler_zyx(math.pi, 0.0, 0.0)
    assert np.linalg.norm(att.update(flipped, LEVEL)) > 1.0


# ---------------------------------------------------------------------------------------
# Rate controller
# ---------------------------------------------------------------------------------------


def test_that_the_first_output_is_proportional_with_the_yaw_torque_filtered(
    params: Px4Params,
) -> None:
    rc = RateController(params)
    dt = 0.004
    torque = rc.update([0.5, -0.4, 0.3], np.zeros(3), np.zeros(3), dt, landed=False)
    tau_yaw = 1.0 / (2 * math.pi * params.mc_yaw_tq_cutoff)
    alpha = dt / (dt + tau_yaw)
    assert_allclose(
        torque,
        [
            params.mc_rollrate_p * 0.5,
            -params.mc_pitchrate_p * 0.4,
            alpha * params.mc_yawrate_p * 0.3,
        ],
        atol=1e-12,
    )


def test_that_k_multiplies_p_i_and_d_but_not_ff() -> None:
    base = Px4Params.from_dict({"MC_ROLLRATE_FF": 0.1})
    doubled = Px4Params.from_dict({"MC_ROLLRATE_FF": 0.1, "MC_ROLLRATE_K": 2.0})
    sp, rate, accel = [1.0, 0.0, 0.0], [0.2, 0.0, 0.0], [3.0, 0.0, 0.0]
    a = RateController(base).update(sp, rate, accel, 0.004, landed=True)[0]
    b = RateController(doubled).update(sp, rate, accel, 0.004, landed=True)[0]
    pid = base.mc_rollrate_p * 0.8 - base.mc_rollrate_d * 3.0
    assert a == pytest.approx(pid + 0.1)
    assert b == pytest.approx(2 * pid + 0.1)


def test_that_d_acts_on_the_measured_rate_derivative(params: Px4Params) -> None:
    rc = RateController(params)
    torque = rc.update(np.zeros(3), np.zeros(3), [10.0, 0.0, 0.0], 0.004, landed=True)
    assert torque[0] == pytest.approx(-params.mc_rollrate_d * 10.0)


def test_that_the_d_term_differentiates_the_rate_when_no_acceleration_is_given(
    params: Px4Params,
) -> None:
    rc = RateController(params)
    dt = 0.004
    # constant angular acceleration of 5 rad/s^2: the filtered derivative settles on it
    for k in range(200):
        rate = 5.0 * k * dt
        torque = rc.update([rate, 0.0, 0.0], [rate, 0.0, 0.0], None, dt, landed=True)
    assert torque[0] == pytest.approx(-params.mc_rollrate_d * 5.0, rel=1e-3)


def test_that_the_integrator_is_frozen_when_landed_and_limited_in_flight(
    params: Px4Params,
) -> None:
    rc = RateController(params)
    for _ in range(100):
        rc.update([1.0, 1.0, 1.0], np.zeros(3), np.zeros(3), 0.004, landed=True)
    assert_allclose(rc.integral, 0.0)
    for _ in range(5000):
        rc.update([1.0, -1.0, 1.0], np.zeros(3), np.zeros(3), 0.004, landed=False)
    assert_allclose(
        rc.integral, [params.mc_rr_int_lim, -params.mc_pr_int_lim, params.mc_yr_int_lim]
    )
    rc.reset()
    assert_allclose(rc.integral, 0.0)


def test_that_saturation_stops_the_integrator_growing_in_that_direction(
    params: Px4Params,
) -> None:
    rc = RateController(params)
    rc.set_saturation(positive=[True, False, False], negative=[False, True, False])
    for _ in range(50):
        rc.update([1.0, -1.0, 1.0], np.zeros(3), np.zeros(3), 0.004, landed=False)
    i = rc.integral
    assert i[0] == 0.0 and i[1] == 0.0 and i[2] > 0.0
    # unwinding (error of the other sign) is still allowed
    for _ in range(50):
        rc.update([-1.0, 1.0, 0.0], np.zeros(3), np.zeros(3), 0.004, landed=False)
    assert rc.integral[0] < 0.0 and rc.integral[1] > 0.0


def test_that_a_nan_rate_setpoint_holds_the_current_rate(params: Px4Params) -> None:
    rc = RateController(params)
    torque = rc.update([math.nan, 0.0, 0.0], [0.7, 0.0, 0.0], np.zeros(3), 0.004, landed=True)
    assert torque[0] == 0.0


# ---------------------------------------------------------------------------------------
# Allocator
# ---------------------------------------------------------------------------------------


def physical_wrench(airframe: Airframe, u: np.ndarray) -> np.ndarray:
    """[T (N, up), tau (N m, FRD)] the plant makes for motor commands ``u``."""
    w = rotor_speeds_from_commands(u, airframe.rotor_speed_max_rad_s)
    return airframe.mixer_matrix() @ (w**2)


def test_that_the_effectiveness_follows_px4s_rotor_convention(airframe: Airframe) -> None:
    e = rotor_effectiveness(airframe)
    ct = airframe.max_rotor_thrust_n
    # rotor 0: front right (0.2, 0.2), counter-clockwise (KM > 0)
    km = airframe.torque_coeff_n_m_s2 / airframe.thrust_coeff_n_s2
    assert_allclose(e[:, 0], [-0.2 * ct, 0.2 * ct, km * ct, 0.0, 0.0, -ct], atol=1e-12)
    # and it is the plant's own mixer, rows reordered and per unit command
    mixer = airframe.mixer_matrix() * airframe.rotor_speed_max_rad_s**2
    assert_allclose(e[:3], mixer[1:], atol=1e-12)
    assert_allclose(-e[5], mixer[0], atol=1e-12)


def test_that_px4_normalisation_gives_the_known_quad_x_mix(airframe: Airframe) -> None:
    alloc = ControlAllocator(airframe)
    s = 1.0 / math.sqrt(2.0)
    # roll +: left rotors (1 rear-left, 2 front-left) up; pitch +: front up; yaw +: CCW up
    assert_allclose(alloc.mix[:, 0], [-s, s, s, -s], atol=1e-9)
    assert_allclose(alloc.mix[:, 1], [s, -s, s, -s], atol=1e-9)
    assert_allclose(alloc.mix[:, 2], [1.0, 1.0, -1.0, -1.0], atol=1e-9)
    assert_allclose(alloc.mix[:, 5], [-1.0, -1.0, -1.0, -1.0], atol=1e-9)
    assert_allclose(alloc.mix[:, 3:5], 0.0)


def test_that_thrust_only_commands_are_equal_on_all_motors(airframe: Airframe) -> None:
    alloc = ControlAllocator(airframe)
    for thrust in (0.0, 0.25, 0.4905, 0.9, 1.0):
        u, sat = alloc.allocate(np.zeros(3), [0.0, 0.0, -thrust])
        assert_allclose(u, thrust, atol=1e-12)
        assert sat.torque_achieved
    u, _ = alloc.allocate(np.zeros(3), [0.0, 0.0, -1.4])
    assert_allclose(u, 1.0)


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_that_pure_torques_produce_that_torque_only(
    airframe: Airframe, axis: int, sign: float
) -> None:
    alloc = ControlAllocator(airframe)
    torque = np.zeros(3)
    torque[axis] = 0.2 * sign
    u, sat = alloc.allocate(torque, [0.0, 0.0, -0.5])
    assert sat.torque_achieved
    wrench = physical_wrench(airframe, u)
    assert wrench[0] == pytest.approx(0.5 * airframe.max_thrust_n, rel=1e-9)
    tau = wrench[1:]
    assert np.sign(tau[axis]) == sign
    others = [i for i in range(3) if i != axis]
    assert_allclose(tau[others], 0.0, atol=1e-9)


def test_that_a_unit_roll_command_uses_the_normalised_lever(airframe: Airframe) -> None:
    # PX4 scale: roll 1 moves each motor by 1/sqrt(2): torque = 4 l T_max / sqrt(2)
    alloc = ControlAllocator(airframe)
    u, _ = alloc.allocate([0.5, 0.0, 0.0], [0.0, 0.0, -0.5])
    tau = physical_wrench(airframe, u)[1]
    assert tau == pytest.approx(0.5 * 4 * 0.2 * airframe.max_rotor_thrust_n / math.sqrt(2))


def test_that_saturation_gives_up_yaw_and_keeps_roll_and_pitch(airframe: Airframe) -> None:
    alloc = ControlAllocator(airframe)
    command = np.array([0.2, -0.15, 0.5])
    u, sat = alloc.allocate(command, [0.0, 0.0, -0.3])
    assert np.all((u >= 0.0) & (u <= 1.0))
    achieved = command - sat.unallocated_torque
    assert_allclose(achieved[:2], command[:2], atol=1e-9)
    assert 0.0 < achieved[2] < command[2]
    assert sat.positive.tolist() == [False, False, True]
    assert not sat.negative.any()
    assert physical_wrench(airframe, u)[0] == pytest.approx(0.3 * airframe.max_thrust_n)


def test_that_yaw_is_cut_first_near_full_throttle(airframe: Airframe) -> None:
    # PX4 lets yaw use 15 % headroom above full throttle, then lowers thrust: the final
    # clip costs roll/pitch a little, yaw a lot
    alloc = ControlAllocator(airframe)
    command = np.array([0.2, -0.15, 0.8])
    u, sat = alloc.allocate(command, [0.0, 0.0, -0.5])
    assert np.all((u >= 0.0) & (u <= 1.0))
    relative_loss = np.abs(sat.unallocated_torque) / np.abs(command)
    assert relative_loss[2] > 0.5
    assert relative_loss[:2].max() < 0.2
    assert physical_wrench(airframe, u)[0] < 0.5 * airframe.max_thrust_n


def test_that_airmode_off_cuts_roll_rather_than_raise_thrust(airframe: Airframe) -> None:
    alloc = ControlAllocator(airframe)
    # roll 0.6 moves motors by +-0.42: below zero at thrust 0.1
    u, sat = alloc.allocate([0.6, 0.0, 0.0], [0.0, 0.0, -0.1])
    assert np.all((u >= 0.0) & (u <= 1.0))
    assert u.mean() <= 0.1 + 1e-9
    assert sat.positive[0] and not sat.torque_achieved
    # with airmode (MC_AIRMODE 1) thrust rises to give the full roll
    u_air, sat_air = ControlAllocator(airframe, airmode=1).allocate(
        [0.6, 0.0, 0.0], [0.0, 0.0, -0.1]
    )
    assert u_air.mean() == pytest.approx(0.6 / math.sqrt(2))
    assert sat_air.torque_achieved


def test_that_commands_above_full_throttle_lower_thrust_to_keep_the_torque(
    airframe: Airframe,
) -> None:
    alloc = ControlAllocator(airframe)
    u, sat = alloc.allocate([0.2, 0.0, 0.0], [0.0, 0.0, -0.95])
    assert u.max() == pytest.approx(1.0)
    assert sat.torque_achieved


def test_that_rotor_speeds_follow_the_linear_thrust_model(airframe: Airframe) -> None:
    u = np.array([0.0, 0.25, 1.0, 1.5])
    w = rotor_speeds_from_commands(u, airframe.rotor_speed_max_rad_s)
    thrust = airframe.thrust_coeff_n_s2 * w**2
    assert_allclose(thrust, np.clip(u, 0, 1) * airframe.max_rotor_thrust_n)


# ---------------------------------------------------------------------------------------
# Position controller (pure)
# ---------------------------------------------------------------------------------------


def test_that_thrust_to_attitude_points_body_up_along_the_thrust() -> None:
    q, t = thrust_to_attitude([0.0, 0.0, -0.5], 0.0)
    assert_allclose(q, LEVEL, atol=1e-12)
    assert t == pytest.approx(0.5)
    thr = np.array([0.1, -0.05, -0.45])
    q, t = thrust_to_attitude(thr, 0.7)
    assert_allclose(quat_rotate(q, [0.0, 0.0, -t]), thr, atol=1e-12)
    # heading: body x projected on the horizontal plane points at yaw 0.7
    x = quat_rotate(q, [1.0, 0.0, 0.0])
    assert math.atan2(x[1], x[0]) == pytest.approx(0.7, abs=1e-9)
    # forward thrust is a nose-down pitch
    q, _ = thrust_to_attitude([0.1, 0.0, -0.5], 0.0)
    assert quat_to_euler_zyx(q)[1] < 0.0


def test_that_zero_error_gives_hover_thrust_level(params: Px4Params) -> None:
    pc = PositionController(params)
    out = pc.update([1.0, 2.0, -3.0], NAN3, NAN3, 0.5, [1.0, 2.0, -3.0], np.zeros(3), 0.02)
    assert out.thrust_norm == pytest.approx(params.mpc_thr_hover)
    assert_allclose(out.q_sp_wxyz, quat_from_euler_zyx(0.0, 0.0, 0.5), atol=1e-12)
    assert out.yaw_sp_rad == 0.5


def test_that_the_first_step_is_the_p_cascade(params: Px4Params) -> None:
    pc = PositionController(params)
    pc.update([0.5, 0.0, -0.2], NAN3, NAN3, 0.0, np.zeros(3), np.zeros(3), 0.02)
    vel_sp = np.array([0.5 * params.mpc_xy_p, 0.0, -0.2 * params.mpc_z_p])
    assert_allclose(pc.vel_sp_ned_m_s, vel_sp)
    acc = vel_sp * [params.mpc_xy_vel_p_acc, params.mpc_xy_vel_p_acc, params.mpc_z_vel_p_acc]
    assert_allclose(pc.acc_sp_ned_m_s2, acc)
    # thrust vector: -(g - a_z) along the tilted body z, scaled by hover / g
    body_z = np.array([-acc[0], -acc[1], G_M_S2]) / np.linalg.norm([-acc[0], -acc[1], G_M_S2])
    collective = (acc[2] * params.mpc_thr_hover / G_M_S2 - params.mpc_thr_hover) / body_z[2]
    assert_allclose(pc.thrust_sp_ned, body_z * collective, atol=1e-12)


def test_that_velocity_setpoints_are_limited(params: Px4Params) -> None:
    pc = PositionController(params)
    pc.update([100.0, 100.0, -100.0], NAN3, NAN3, 0.0, np.zeros(3), np.zeros(3), 0.02)
    assert np.linalg.norm(pc.vel_sp_ned_m_s[:2]) == pytest.approx(params.mpc_xy_vel_max)
    assert pc.vel_sp_ned_m_s[2] == pytest.approx(-params.mpc_z_vel_max_up)
    pc.update([0.0, 0.0, 100.0], NAN3, NAN3, 0.0, np.zeros(3), np.zeros(3), 0.02)
    assert pc.vel_sp_ned_m_s[2] == pytest.approx(params.mpc_z_vel_max_dn)


def test_that_position_has_priority_over_velocity_feed_forward_in_the_limit(
    params: Px4Params,
) -> None:
    pc = PositionController(params)
    pc.update([10.0, 0.0, 0.0], [0.0, 20.0, 0.0], NAN3, 0.0, np.zeros(3), np.zeros(3), 0.02)
    vel_sp = pc.vel_sp_ned_m_s
    assert np.linalg.norm(vel_sp[:2]) == pytest.approx(params.mpc_xy_vel_max)
    assert vel_sp[0] == pytest.approx(10.0 * params.mpc_xy_p)


def test_that_tilt_and_thrust_are_limited(params: Px4Params) -> None:
    pc = PositionController(params)
    pc.update(NAN3, NAN3, [50.0, 0.0, 0.0], 0.0, np.zeros(3), np.zeros(3), 0.02)
    thr = pc.thrust_sp_ned
    tilt = math.atan2(float(np.linalg.norm(thr[:2])), -thr[2])
    assert tilt == pytest.approx(math.radians(params.mpc_tiltmax_air))
    out = pc.update(NAN3, NAN3, [0.0, 0.0, 50.0], 0.0, np.zeros(3), np.zeros(3), 0.02)
    assert out.thrust_norm == pytest.approx(params.mpc_thr_min)
    out = pc.update(NAN3, NAN3, [0.0, 0.0, -50.0], 0.0, np.zeros(3), np.zeros(3), 0.02)
    assert out.thrust_norm == pytest.approx(params.mpc_thr_max)


def test_that_horizontal_thrust_keeps_its_margin_at_full_thrust(params: Px4Params) -> None:
    pc = PositionController(params)
    pc.update(NAN3, NAN3, [3.0, 0.0, -40.0], 0.0, np.zeros(3), np.zeros(3), 0.02)
    thr = pc.thrust_sp_ned
    assert np.linalg.norm(thr) == pytest.approx(params.mpc_thr_max)
    assert np.linalg.norm(thr[:2]) == pytest.approx(params.mpc_thr_xy_marg)


def test_that_nan_position_means_velocity_control(params: Px4Params) -> None:
    pc = PositionController(params)
    pos = np.array([5.0, -3.0, -2.0])  # far from any position: must not matter
    pc.update([math.nan, math.nan, -2.0], [1.0, 0.0, math.nan], NAN3, 0.0, pos, np.zeros(3), 0.02)
    assert_allclose(pc.vel_sp_ned_m_s, [1.0, 0.0, 0.0])


def test_that_acceleration_only_setpoints_are_feed_through(params: Px4Params) -> None:
    pc = PositionController(params)
    pc.update(NAN3, NAN3, [1.0, -0.5, 0.0], 0.0, np.zeros(3), [3.0, 0.0, 0.0], 0.02)
    assert_allclose(pc.acc_sp_ned_m_s2, [1.0, -0.5, 0.0])
    assert np.all(np.isnan(pc.vel_sp_ned_m_s))


def test_that_invalid_setpoints_raise(params: Px4Params) -> None:
    pc = PositionController(params)
    z = np.zeros(3)
    with pytest.raises(ValueError, match="axis z"):
        pc.update([0.0, 0.0, math.nan], NAN3, NAN3, 0.0, z, z, 0.02)
    with pytest.raises(ValueError, match="x and y"):
        pc.update([0.0, math.nan, 0.0], [math.nan, 0.0, math.nan], NAN3, 0.0, z, z, 0.02)
    with pytest.raises(ValueError, match="yaw"):
        pc.update(z, NAN3, NAN3, math.nan, z, z, 0.02)
    out = pc.update(z, NAN3, NAN3, math.nan, z, z, 0.02, yaw_rad=1.0)
    assert out.yaw_sp_rad == 1.0


def test_that_changing_hover_thrust_does_not_jump_the_thrust(params: Px4Params) -> None:
    pc = PositionController(params)
    z = np.zeros(3)
    before = pc.update(z, NAN3, NAN3, 0.0, z, z, 0.02).thrust_norm
    pc.update_hover_thrust(0.4)
    after = pc.update(z, NAN3, NAN3, 0.0, z, z, 0.02).thrust_norm
    assert after == pytest.approx(before, rel=1e-3)


# ---------------------------------------------------------------------------------------
# Closed loop on the Plant (sih-quadx)
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StepResponse:
    t10_s: float
    t90_s: float
    peak: float  # fraction of the step
    final: float  # fraction of the step at the end of the run


def step_figures(t: np.ndarray, y: np.ndarray) -> StepResponse:
    def first(level: float) -> float:
        above = np.nonzero(y >= level)[0]
        return float(t[above[0]]) if above.size else math.nan

    return StepResponse(first(0.1), first(0.9), float(y.max()), float(y[-1]))


def hovering_plant(airframe: Airframe, physics_rate_hz: float = 1000.0) -> Plant:
    plant = Plant(airframe, physics_rate_hz=physics_rate_hz, ground_down_m=None)
    plant.reset(plant.hover_state([0.0, 0.0, -10.0]))
    return plant


def attitude_step(
    airframe: Airframe, axis: int, angle_rad: float, duration_s: float, rate_hz: float = 250.0
) -> StepResponse:
    plant = hovering_plant(airframe)
    inner = InnerLoop(airframe, rate_hz=rate_hz)
    euler = [0.0, 0.0, 0.0]
    euler[axis] = angle_rad
    q_sp = quat_from_euler_zyx(*euler)
    t, y = [], []
    for k in range(round(duration_s * rate_hz)):
        state = plant.state
        t.append(k * inner.period_s)
        y.append(quat_to_euler_zyx(state.q_wxyz)[axis] / angle_rad)
        w = inner.step_attitude(q_sp, airframe.hover_thrust_normalized, 0.0, state, inner.period_s)
        plant.step(w, inner.period_s)
    return step_figures(np.array(t), np.array(y))


def rate_step(
    airframe: Airframe, axis: int, rate_rad_s: float, duration_s: float, rate_hz: float = 250.0
) -> StepResponse:
    plant = hovering_plant(airframe)
    inner = InnerLoop(airframe, rate_hz=rate_hz)
    rates_sp = np.zeros(3)
    rates_sp[axis] = rate_rad_s
    t, y = [], []
    for k in range(round(duration_s * rate_hz)):
        state = plant.state
        t.append(k * inner.period_s)
        y.append(state.rates_frd_rad_s[axis] / rate_rad_s)
        w = inner.step_rates(rates_sp, airframe.hover_thrust_normalized, state, inner.period_s)
        plant.step(w, inner.period_s)
    return step_figures(np.array(t), np.array(y))


def test_that_hover_thrust_holds_a_level_hover(airframe: Airframe) -> None:
    plant = hovering_plant(airframe)
    inner = InnerLoop(airframe)
    for _ in range(round(3.0 / inner.period_s)):
        w = inner.step_attitude(
            LEVEL, airframe.hover_thrust_normalized, 0.0, plant.state, inner.period_s
        )
        plant.step(w, inner.period_s)
    state = plant.state
    assert_allclose(state.pos_ned_m, [0.0, 0.0, -10.0], atol=1e-6)
    assert quat_angle_between(state.q_wxyz, LEVEL) < 1e-9
    assert_allclose(w, airframe.hover_rotor_speeds_rad_s(), rtol=1e-9)


@pytest.mark.parametrize("axis", [0, 1], ids=["roll", "pitch"])
@pytest.mark.parametrize("rate_hz", [250.0, 1000.0])
def test_that_a_10_deg_attitude_step_matches_px4(
    airframe: Airframe, axis: int, rate_hz: float
) -> None:
    # PX4: 90 % at 0.434 s, rise 0.33 s, no overshoot. Port: 0.416 s, rise 0.324 s,
    # peak 0.991 (the rate integrator's slow tail, as PX4's 9.83-9.91 deg after 1 s).
    r = attitude_step(airframe, axis, math.radians(10.0), 1.0, rate_hz)
    assert 0.7 * 0.434 <= r.t90_s <= 1.3 * 0.434
    assert 0.7 * 0.329 <= r.t90_s - r.t10_s <= 1.3 * 0.329
    assert r.peak < 1.05
    assert r.final > 0.97


def test_that_a_30_deg_yaw_step_matches_px4(airframe: Airframe) -> None:
    # PX4: 90 % at 0.804 s, rise 0.505 s, 22.8 % overshoot. Port: 0.764 s, 0.488 s, 27 %.
    r = attitude_step(airframe, 2, math.radians(30.0), 2.5)
    assert 0.7 * 0.804 <= r.t90_s <= 1.3 * 0.804
    assert 0.7 * 0.505 <= r.t90_s - r.t10_s <= 1.3 * 0.505
    assert 1.1 < r.peak < 1.4


@pytest.mark.parametrize("axis", [0, 1], ids=["roll", "pitch"])
@pytest.mark.parametrize("rate_hz", [250.0, 1000.0])
def test_that_a_60_deg_s_rate_step_matches_px4(
    airframe: Airframe, axis: int, rate_hz: float
) -> None:
    # PX4: 10 % at 0.037-0.045 s, 90 % at 0.143-0.173 s, peak 1.12-1.18.
    # Port: 10 % at 0.028 s, 90 % at 0.132 s, peak 1.09.
    r = rate_step(airframe, axis, math.radians(60.0), 0.25, rate_hz)
    assert 0.7 * 0.143 <= r.t90_s <= 1.3 * 0.173
    assert 0.7 * 0.037 <= r.t10_s <= 1.3 * 0.045
    assert 1.0 < r.peak < 1.3


def test_that_a_60_deg_s_yaw_rate_step_matches_px4(airframe: Airframe) -> None:
    # PX4: 68.4 % of the step after 0.5 s (small yaw torque, 2 Hz torque filter).
    # Port: 70.8 %.
    r = rate_step(airframe, 2, math.radians(60.0), 0.5)
    assert 0.7 * 0.684 <= r.final <= 1.3 * 0.684


def test_that_torque_commands_reach_the_plant(airframe: Airframe) -> None:
    plant = hovering_plant(airframe)
    inner = InnerLoop(airframe)
    for _ in range(25):
        w = inner.step_torque([0.05, 0.0, 0.0], airframe.hover_thrust_normalized, plant.state,
                              inner.period_s)  # fmt: skip
        plant.step(w, inner.period_s)
    rates = plant.state.rates_frd_rad_s
    assert rates[0] > 0.1
    assert_allclose(rates[1:], 0.0, atol=1e-9)


def test_that_the_inner_loop_refuses_slow_rates(airframe: Airframe) -> None:
    with pytest.raises(ValueError, match="250 Hz"):
        InnerLoop(airframe, rate_hz=100.0)


def fly_position(
    airframe: Airframe,
    pos_sp_ned_m: list[float],
    duration_s: float,
    params: Px4Params | None = None,
    position_rate_hz: float = 50.0,
    inner_rate_hz: float = 250.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Cascade: PositionController at ``position_rate_hz``, InnerLoop at
    ``inner_rate_hz``, from a hover at (0, 0, -10). Returns positions (k, 3) and tilts
    (k,) in rad, one per inner tick."""
    params = params or Px4Params.defaults()
    plant = hovering_plant(airframe)
    inner = InnerLoop(airframe, params, rate_hz=inner_rate_hz)
    pc = PositionController(params)
    ratio = round(inner_rate_hz / position_rate_hz)
    positions, tilts = [], []
    out = None
    for k in range(round(duration_s * inner_rate_hz)):
        state = plant.state
        if k % ratio == 0:
            out = pc.update(
                pos_sp_ned_m, NAN3, NAN3, 0.0, state.pos_ned_m, state.vel_ned_m_s,
                ratio * inner.period_s,
            )  # fmt: skip
        assert out is not None
        w = inner.step_attitude(out.q_sp_wxyz, out.thrust_norm, 0.0, state, inner.period_s)
        plant.step(w, inner.period_s)
        positions.append(plant.state.pos_ned_m.copy())
        tilts.append(quat_angle_between(plant.state.q_wxyz, quat_from_euler_zyx(0, 0, 0)))
    return np.array(positions), np.array(tilts)


@pytest.mark.parametrize("position_rate_hz", [50.0, 100.0])
def test_that_the_cascade_holds_position_in_still_air(
    airframe: Airframe, position_rate_hz: float
) -> None:
    # MPC_THR_HOVER 0.5 against a true hover of 0.4905: the z integrator takes it up
    # (peak error 0.025 m)
    positions, _ = fly_position(airframe, [0.0, 0.0, -10.0], 10.0, None, position_rate_hz)
    assert np.max(np.abs(positions - [0.0, 0.0, -10.0])) < 0.05
    assert_allclose(positions[-1], [0.0, 0.0, -10.0], atol=0.005)


def test_that_the_cascade_holds_position_with_the_true_hover_thrust(
    airframe: Airframe,
) -> None:
    # as PX4 once its hover thrust estimator has converged
    params = Px4Params.from_dict({"MPC_THR_HOVER": airframe.hover_thrust_normalized})
    positions, _ = fly_position(airframe, [0.0, 0.0, -10.0], 5.0, params)
    assert np.max(np.abs(positions - [0.0, 0.0, -10.0])) < 0.005


@pytest.mark.parametrize(
    ("target", "axis"),
    [
        ([1.0, 0.0, -10.0], 0),
        ([0.0, -1.0, -10.0], 1),
        ([0.0, 0.0, -11.0], 2),
        ([0.0, 0.0, -9.0], 2),
    ],
    ids=["north", "west", "up", "down"],
)
def test_that_position_steps_settle_without_instability(
    airframe: Airframe, target: list[float], axis: int
) -> None:
    # port: 1 m north t90 2.4 s, 7 % overshoot; 1 m up t90 1.9 s, 2 % overshoot
    start = np.array([0.0, 0.0, -10.0])
    positions, tilts = fly_position(airframe, target, 8.0)
    progress = (positions[:, axis] - start[axis]) / (target[axis] - start[axis])
    assert progress.max() < 1.2
    assert_allclose(positions[-1], target, atol=0.05)
    assert tilts.max() < math.radians(20.0)
    assert tilts[-250:].max() < math.radians(1.0)


def test_that_a_large_step_respects_the_tilt_and_velocity_limits(airframe: Airframe) -> None:
    target = [20.0, 10.0, -15.0]
    positions, tilts = fly_position(airframe, target, 20.0)
    assert tilts.max() <= math.radians(Px4Params.defaults().mpc_tiltmax_air) + math.radians(2)
    speed = np.linalg.norm(np.diff(positions, axis=0), axis=1) / (1.0 / 250.0)
    assert speed.max() < Px4Params.defaults().mpc_xy_vel_max + 1.0
    assert_allclose(positions[-1], target, atol=0.1)
