"""Plant physics against analytic references (NED world, FRD body)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mission.airframes import load_airframe
from sitl_plant.airframe import G_M_S2, Airframe, Rotor
from sitl_plant.physics import Plant, PlantState
from sitl_plant.quat import (
    quat_angle_between,
    quat_from_axis_angle,
    quat_from_euler_zyx,
    quat_multiply,
    quat_to_euler_zyx,
    quat_to_rotation_matrix,
)
from sitl_plant.wind import ConstantWind, SumOfSinesWind

PAPER = load_airframe("paper")
SIH = load_airframe("sih-quadx")


def at_rest(
    airframe: Airframe,
    pos_ned_m=(0.0, 0.0, 0.0),
    q_wxyz=(1.0, 0.0, 0.0, 0.0),
    rates_frd_rad_s=(0.0, 0.0, 0.0),
    rotor_speeds_rad_s=None,
    vel_ned_m_s=(0.0, 0.0, 0.0),
) -> PlantState:
    if rotor_speeds_rad_s is None:
        rotor_speeds_rad_s = np.zeros(len(airframe.rotors))
    return PlantState(
        pos_ned_m=np.array(pos_ned_m, dtype=float),
        vel_ned_m_s=np.array(vel_ned_m_s, dtype=float),
        q_wxyz=np.array(q_wxyz, dtype=float),
        rates_frd_rad_s=np.array(rates_frd_rad_s, dtype=float),
        rotor_speeds_rad_s=np.array(rotor_speeds_rad_s, dtype=float),
    )


def plus_airframe(arm_m: float = 0.3) -> Airframe:
    """A '+' quadrotor: front, right, back, left rotors (FRD)."""
    return dataclasses.replace(
        PAPER,
        name="plus",
        rotors=(
            Rotor((arm_m, 0.0, 0.0), 1),
            Rotor((0.0, arm_m, 0.0), -1),
            Rotor((-arm_m, 0.0, 0.0), 1),
            Rotor((0.0, -arm_m, 0.0), -1),
        ),
    )


# -- equilibria and analytic motions ---------------------------------------------------


@pytest.mark.parametrize("airframe", [PAPER, SIH], ids=lambda a: a.name)
def test_that_hover_is_an_equilibrium_for_10_s(airframe: Airframe) -> None:
    plant = Plant(airframe)
    start = plant.hover_state([1.0, -2.0, -10.0], yaw_rad=0.7)
    plant.reset(start)
    plant.step(start.rotor_speeds_rad_s, 10.0)
    state = plant.state
    assert np.linalg.norm(state.pos_ned_m - start.pos_ned_m) < 1e-6
    assert np.linalg.norm(state.vel_ned_m_s) < 1e-6
    assert quat_angle_between(state.q_wxyz, start.q_wxyz) < 1e-9
    assert_allclose(state.rotor_speeds_rad_s, start.rotor_speeds_rad_s, rtol=1e-12)
    assert not plant.on_ground


def test_that_hover_rotor_speeds_give_the_weight_and_no_torque() -> None:
    for airframe in (PAPER, SIH, plus_airframe()):
        w = airframe.hover_rotor_speeds_rad_s()
        wrench = airframe.mixer_matrix() @ w**2
        assert_allclose(wrench, [airframe.mass_kg * G_M_S2, 0, 0, 0], atol=1e-12)


def test_free_fall_follows_g_t_squared_over_two() -> None:
    plant = Plant(PAPER, ground_down_m=None, initial=at_rest(PAPER, pos_ned_m=(0, 0, -100)))
    plant.step(np.zeros(4), 3.0)
    assert plant.t_s == pytest.approx(3.0, abs=1e-12)
    assert_allclose(plant.state.pos_ned_m, [0.0, 0.0, -100.0 + 0.5 * G_M_S2 * 9.0], atol=1e-9)
    assert_allclose(plant.state.vel_ned_m_s, [0.0, 0.0, 3.0 * G_M_S2], atol=1e-9)
    # an accelerometer in free fall reads zero
    assert_allclose(plant.specific_force_frd(), np.zeros(3), atol=1e-12)


def test_that_an_accelerometer_in_hover_reads_minus_g_along_body_z() -> None:
    plant = Plant(SIH)
    plant.reset(plant.hover_state([0, 0, -5], yaw_rad=1.0))
    assert_allclose(plant.specific_force_frd(), [0.0, 0.0, -G_M_S2], atol=1e-12)


def test_that_a_constant_wind_acceleration_adds_to_the_motion() -> None:
    wind = (0.12, -0.08, 0.05)
    plant = Plant(PAPER, wind=ConstantWind(wind), ground_down_m=None)
    plant.reset(plant.hover_state([0, 0, -10]))
    plant.step(plant.state.rotor_speeds_rad_s, 4.0)
    assert_allclose(plant.state.pos_ned_m, [0, 0, -10] + 0.5 * np.array(wind) * 16.0, atol=1e-9)


def test_that_a_pure_roll_torque_gives_the_analytic_angular_acceleration() -> None:
    tau_x = 0.5  # N m, FRD: right side down
    plant = Plant(PAPER, ground_down_m=None)
    plant.reset(plant.hover_state([0, 0, -10]))
    cmd = PAPER.allocate(PAPER.mass_kg * G_M_S2, (tau_x, 0.0, 0.0))
    t = 0.8
    plant.step(cmd, t)
    alpha = tau_x / PAPER.inertia_kg_m2[0]
    state = plant.state
    # only p is non-zero, so w x (J w) = 0, and the X layout keeps sum(spin w) = 0
    assert_allclose(state.rates_frd_rad_s, [alpha * t, 0.0, 0.0], atol=1e-12)
    expected = quat_from_axis_angle([1, 0, 0], 0.5 * alpha * t * t)
    assert quat_angle_between(state.q_wxyz, expected) < 1e-10


def test_that_rolling_right_accelerates_east_and_pitching_up_accelerates_north_backwards() -> None:
    plant = Plant(PAPER, ground_down_m=None)
    plant.reset(plant.hover_state([0, 0, -10]))
    weight = PAPER.mass_kg * G_M_S2
    plant.step(PAPER.allocate(weight, (0.2, 0.2, 0.0)), 0.5)
    roll, pitch, _ = quat_to_euler_zyx(plant.state.q_wxyz)
    assert roll > 0.0 and pitch > 0.0
    plant.step(PAPER.hover_rotor_speeds_rad_s(), 1.0)
    vel = plant.state.vel_ned_m_s
    assert vel[1] > 0.05  # east
    assert vel[0] < -0.05  # nose up tilts thrust backwards: south


def test_that_a_positive_yaw_torque_turns_the_nose_east() -> None:
    plant = Plant(SIH, ground_down_m=None)
    plant.reset(plant.hover_state([0, 0, -10]))
    plant.step(SIH.allocate(SIH.mass_kg * G_M_S2, (0.0, 0.0, 0.05)), 1.0)
    assert plant.state.rates_frd_rad_s[2] > 0.0
    assert quat_to_euler_zyx(plant.state.q_wxyz)[2] > 0.0


def test_that_a_torque_free_body_conserves_energy_and_angular_momentum() -> None:
    airframe = dataclasses.replace(PAPER, inertia_kg_m2=(1.0, 2.0, 2.5))
    j = np.diag(airframe.inertia_kg_m2)
    q0 = quat_from_euler_zyx(0.3, -0.2, 1.0)
    plant = Plant(
        airframe,
        ground_down_m=None,
        initial=at_rest(airframe, q_wxyz=q0, rates_frd_rad_s=(1.0, 0.1, 0.5)),
    )

    def invariants(state: PlantState) -> tuple[float, float, np.ndarray]:
        body = j @ state.rates_frd_rad_s
        energy = 0.5 * state.rates_frd_rad_s @ body
        return (
            float(np.linalg.norm(body)),
            float(energy),
            quat_to_rotation_matrix(state.q_wxyz) @ body,
        )

    norm0, energy0, world0 = invariants(plant.state)
    plant.step(np.zeros(4), 10.0)
    norm1, energy1, world1 = invariants(plant.state)
    assert abs(norm1 - norm0) < 1e-9
    assert abs(energy1 - energy0) < 1e-9
    assert_allclose(world1, world0, atol=1e-9)
    # and the body really tumbled
    assert np.linalg.norm(plant.state.rates_frd_rad_s - [1.0, 0.1, 0.5]) > 0.1


def test_that_spinning_rotors_make_a_gyrostat_that_conserves_total_angular_momentum() -> None:
    # d = 0 and equal speeds: no rotor torque at all; h = -Ip sum(spin w) e3_FRD is constant.
    ip = 0.01
    airframe = dataclasses.replace(
        PAPER,
        rotor_inertia_kg_m2=ip,
        torque_coeff_n_m_s2=0.0,
        inertia_kg_m2=(1.0, 1.5, 2.0),
        rotors=tuple(Rotor(r.position_frd_m, 1) for r in PAPER.rotors),
    )
    w_rotor = 300.0
    h_body = np.array([0.0, 0.0, -ip * 4 * w_rotor])  # all counter-clockwise: momentum up
    j = np.diag(airframe.inertia_kg_m2)
    speeds = np.full(4, w_rotor)
    plant = Plant(
        airframe,
        ground_down_m=None,
        initial=at_rest(airframe, rates_frd_rad_s=(0.4, -0.2, 0.1), rotor_speeds_rad_s=speeds),
    )

    def total_momentum_ned(state: PlantState) -> np.ndarray:
        return quat_to_rotation_matrix(state.q_wxyz) @ (j @ state.rates_frd_rad_s + h_body)

    start = total_momentum_ned(plant.state)
    energy0 = 0.5 * plant.state.rates_frd_rad_s @ j @ plant.state.rates_frd_rad_s
    plant.step(speeds, 5.0)
    assert_allclose(total_momentum_ned(plant.state), start, atol=1e-9)
    energy1 = 0.5 * plant.state.rates_frd_rad_s @ j @ plant.state.rates_frd_rad_s
    assert abs(energy1 - energy0) < 1e-9
    # the gyroscopic coupling is large here: without it the rates would stay near constant
    assert np.linalg.norm(plant.state.rates_frd_rad_s - [0.4, -0.2, 0.1]) > 0.1


def test_that_linear_drag_gives_the_terminal_velocity() -> None:
    plant = Plant(SIH, ground_down_m=None)
    k, m = SIH.drag_n_s_m, SIH.mass_kg
    v_terminal = m * G_M_S2 / k
    plant.step(np.zeros(4), 3.0)
    assert plant.state.vel_ned_m_s[2] == pytest.approx(
        v_terminal * (1 - math.exp(-k * 3.0 / m)), abs=1e-9
    )
    plant.step(np.zeros(4), 27.0)
    assert plant.state.vel_ned_m_s[2] == pytest.approx(v_terminal, abs=1e-9)


def test_that_rotational_damping_decays_rates_exponentially() -> None:
    plant = Plant(SIH, ground_down_m=None, initial=at_rest(SIH, rates_frd_rad_s=(1.0, 0.0, 0.0)))
    plant.step(np.zeros(4), 0.5)
    decay = math.exp(-SIH.rotational_damping_n_m_s_rad / SIH.inertia_kg_m2[0] * 0.5)
    assert plant.state.rates_frd_rad_s[0] == pytest.approx(decay, abs=1e-9)


# -- rotors ------------------------------------------------------------------------------


def test_that_the_motor_lag_reaches_63_percent_at_its_time_constant() -> None:
    plant = Plant(SIH, ground_down_m=None)
    tau = SIH.motor_time_constant_s
    plant.step(np.full(4, 600.0), tau)
    assert_allclose(plant.state.rotor_speeds_rad_s, 600.0 * (1 - math.exp(-1.0)), atol=1e-9)
    # the lag is exact whatever the chunking of the steps
    other = Plant(SIH, ground_down_m=None)
    for _ in range(10):
        other.step(np.full(4, 600.0), tau / 10)
    assert_allclose(other.state.rotor_speeds_rad_s, plant.state.rotor_speeds_rad_s, rtol=1e-12)
    assert_allclose(other.state.pos_ned_m, plant.state.pos_ned_m, atol=1e-12)


def test_that_without_lag_rotors_follow_the_command_at_once() -> None:
    plant = Plant(PAPER, ground_down_m=None)
    plant.step([100.0, 200.0, 300.0, 400.0], 0.001)
    assert_allclose(plant.state.rotor_speeds_rad_s, [100.0, 200.0, 300.0, 400.0])


def test_that_rotor_commands_are_clipped_to_the_speed_range() -> None:
    airframe = dataclasses.replace(PAPER, rotor_speed_min_rad_s=50.0)
    plant = Plant(airframe, ground_down_m=None)
    plant.step([2000.0, -5.0, 500.0, float("nan")], 0.01)
    assert_allclose(plant.state.rotor_speeds_rad_s, [800.0, 50.0, 500.0, 50.0])


def test_that_allocate_inverts_the_mixer() -> None:
    rng = np.random.default_rng(3)
    for airframe in (PAPER, SIH, plus_airframe()):
        weight = airframe.mass_kg * G_M_S2
        for _ in range(20):
            thrust = weight * rng.uniform(0.7, 1.5)
            torque = rng.uniform(-1, 1, 3) * np.array([0.05, 0.05, 0.005]) * weight * 0.1
            w = airframe.allocate(thrust, torque)
            assert_allclose(
                airframe.mixer_matrix() @ w**2,
                np.concatenate(([thrust], torque)),
                rtol=1e-10,
                atol=1e-12,
            )


def test_that_allocate_clips_to_the_speed_range() -> None:
    assert_allclose(PAPER.allocate(1000.0, (0, 0, 0)), np.full(4, 800.0))
    assert_allclose(PAPER.allocate(-10.0, (0, 0, 0)), np.zeros(4))


def test_that_a_plus_layout_rolls_with_its_side_rotors_only() -> None:
    airframe = plus_airframe()
    weight = airframe.mass_kg * G_M_S2
    tau_x = 0.3
    w = airframe.allocate(weight, (tau_x, 0.0, 0.0))
    hover = airframe.hover_rotor_speeds_rad_s()
    assert_allclose(w[[0, 2]], hover[[0, 2]], rtol=1e-12)  # front, back unchanged
    assert w[3] > hover[3] > w[1]  # left pushes up harder: right side goes down
    plant = Plant(airframe, ground_down_m=None)
    plant.reset(plant.hover_state([0, 0, -10]))
    t = 0.5
    plant.step(w, t)
    alpha = tau_x / airframe.inertia_kg_m2[0]
    p, q, r = plant.state.rates_frd_rad_s
    assert p == pytest.approx(alpha * t, rel=1e-6)
    # The side rotors share a spin, so sum(spin w) leaves zero (sqrt is concave) and the
    # rotor gyroscopic term -(w x h), h = -Ip sum(spin w) e3_FRD, turns roll into pitch.
    h_z = -airframe.rotor_inertia_kg_m2 * sum(
        rotor.spin * wi for rotor, wi in zip(airframe.rotors, w, strict=True)
    )
    assert h_z != 0.0
    assert q == pytest.approx(h_z / airframe.inertia_kg_m2[1] * 0.5 * alpha * t * t, rel=1e-3)
    assert abs(r) < 1e-15


# -- ground ------------------------------------------------------------------------------


def test_that_a_disarmed_vehicle_rests_on_the_ground_for_10_s() -> None:
    plant = Plant(SIH)
    plant.step(np.zeros(4), 10.0)
    state = plant.state
    assert_allclose(state.pos_ned_m, np.zeros(3), atol=0.0)
    assert_allclose(state.vel_ned_m_s, np.zeros(3), atol=0.0)
    assert plant.on_ground
    assert_allclose(plant.specific_force_frd(), [0.0, 0.0, -G_M_S2], atol=1e-12)


def test_that_a_tilted_vehicle_on_the_ground_neither_slides_nor_rotates() -> None:
    q0 = quat_from_euler_zyx(0.2, -0.1, 0.5)
    plant = Plant(SIH, ground_down_m=2.0, initial=at_rest(SIH, pos_ned_m=(3, 4, 2.0), q_wxyz=q0))
    plant.step(SIH.hover_rotor_speeds_rad_s() * 0.9, 5.0)
    assert_allclose(plant.state.pos_ned_m, [3, 4, 2.0], atol=0.0)
    assert quat_angle_between(plant.state.q_wxyz, q0) < 1e-12
    assert_allclose(plant.state.rates_frd_rad_s, np.zeros(3), atol=0.0)


def test_that_thrust_below_weight_keeps_the_vehicle_down_and_above_lifts_it_off() -> None:
    plant = Plant(PAPER)
    weight = PAPER.mass_kg * G_M_S2
    plant.step(PAPER.allocate(0.99 * weight, (0, 0, 0)), 2.0)
    assert plant.state.pos_ned_m[2] == 0.0 and plant.on_ground
    plant.step(PAPER.allocate(1.01 * weight, (0, 0, 0)), 1.0)
    climb = 0.01 * G_M_S2  # no lag: lifts off at once
    assert plant.state.pos_ned_m[2] == pytest.approx(-0.5 * climb * 1.0, rel=1e-9)
    assert not plant.on_ground


def test_that_a_lagging_vehicle_lifts_off_once_its_rotors_spin_up() -> None:
    plant = Plant(SIH)
    plant.step(SIH.hover_rotor_speeds_rad_s() * 1.1, 2.0)
    assert plant.state.pos_ned_m[2] < -0.5
    assert plant.state.vel_ned_m_s[2] < 0.0


def test_that_a_touchdown_stops_the_vehicle_and_records_its_speed() -> None:
    drop_m = 5.0
    plant = Plant(PAPER, initial=at_rest(PAPER, pos_ned_m=(0, 0, -drop_m), vel_ned_m_s=(1.0, 0, 0)))
    assert plant.last_touchdown_speed_m_s is None
    plant.step(np.zeros(4), 2.0)
    impact = math.sqrt(2 * G_M_S2 * drop_m)
    # recorded at the end of the physics step that crossed the ground
    assert impact <= plant.last_touchdown_speed_m_s <= impact + G_M_S2 * plant.dt_s + 1e-9
    assert plant.state.pos_ned_m[2] == 0.0
    assert_allclose(plant.state.vel_ned_m_s, np.zeros(3), atol=0.0)
    assert plant.on_ground


# -- integrator --------------------------------------------------------------------------


def test_that_rk4_converges_with_order_four() -> None:
    airframe = dataclasses.replace(
        PAPER, motor_time_constant_s=0.03, drag_n_s_m=0.4, rotational_damping_n_m_s_rad=0.2
    )
    wind = SumOfSinesWind(
        [[(0.15, math.pi / 100, 0.0), (0.1, 0.2, 0.0), (0.5, 3.0, 0.3)], [(0.2, 2.0, 1.0)], []]
    )
    start = at_rest(
        airframe,
        q_wxyz=quat_from_euler_zyx(0.4, -0.3, 1.2),
        rates_frd_rad_s=(2.0, -1.5, 1.0),
        vel_ned_m_s=(1.0, -2.0, 0.5),
        rotor_speeds_rad_s=(300.0, 500.0, 400.0, 350.0),
    )
    cmd = np.array([700.0, 200.0, 600.0, 450.0])

    def final(rate_hz: float) -> np.ndarray:
        plant = Plant(
            airframe, wind=wind, physics_rate_hz=rate_hz, ground_down_m=None, initial=start
        )
        plant.step(cmd, 1.0)
        s = plant.state
        return np.concatenate((s.pos_ned_m, s.vel_ned_m_s, s.q_wxyz, s.rates_frd_rad_s))

    reference = final(3200.0)
    errors = [np.linalg.norm(final(rate) - reference) for rate in (50.0, 100.0, 200.0)]
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    assert errors[2] > 1e-11  # well above round-off
    for ratio in ratios:
        assert 14.0 < ratio < 18.0, (errors, ratios)


def test_that_step_durations_round_to_whole_physics_steps() -> None:
    plant = Plant(PAPER, ground_down_m=None)
    plant.step(np.zeros(4), 0.0104)
    assert plant.t_s == pytest.approx(0.010, abs=1e-15)
    for _ in range(990):
        plant.step(np.zeros(4), 0.001)
    assert plant.t_s == 1.0
    with pytest.raises(ValueError):
        plant.step(np.zeros(4), -0.001)
    with pytest.raises(ValueError):
        plant.step(np.zeros(3), 0.001)


def test_that_reset_sets_the_state_and_the_clock() -> None:
    plant = Plant(PAPER)
    hover = plant.hover_state([1.0, 2.0, -3.0], yaw_rad=-0.5)
    plant.reset(hover, t_s=12.5)
    assert plant.t_s == 12.5
    assert_allclose(plant.state.pos_ned_m, [1.0, 2.0, -3.0])
    assert quat_to_euler_zyx(plant.state.q_wxyz)[2] == pytest.approx(-0.5)
    assert not plant.on_ground
    with pytest.raises(ValueError):
        plant.reset(at_rest(PAPER, rotor_speeds_rad_s=np.zeros(6)))


def test_that_plant_state_arrays_are_read_only_copies() -> None:
    pos = np.array([1.0, 2.0, 3.0])
    state = at_rest(PAPER, pos_ned_m=pos)
    pos[0] = 99.0
    assert state.pos_ned_m[0] == 1.0
    with pytest.raises(ValueError):
        state.pos_ned_m[0] = 5.0
    with pytest.raises(ValueError):
        at_rest(PAPER, pos_ned_m=(1.0, 2.0))


# -- the plant's own quaternion helpers --------------------------------------------------


def test_that_euler_angles_compose_as_yaw_pitch_roll_and_round_trip() -> None:
    roll, pitch, yaw = 0.3, -0.4, 2.5
    c, s = math.cos, math.sin
    rz = np.array([[c(yaw), -s(yaw), 0], [s(yaw), c(yaw), 0], [0, 0, 1]])
    ry = np.array([[c(pitch), 0, s(pitch)], [0, 1, 0], [-s(pitch), 0, c(pitch)]])
    rx = np.array([[1, 0, 0], [0, c(roll), -s(roll)], [0, s(roll), c(roll)]])
    q = quat_from_euler_zyx(roll, pitch, yaw)
    assert_allclose(quat_to_rotation_matrix(q), rz @ ry @ rx, atol=1e-15)
    assert_allclose(quat_to_euler_zyx(q), (roll, pitch, yaw), atol=1e-14)
    assert quat_angle_between(q, -q) == 0.0
    assert quat_angle_between(q, quat_multiply(q, quat_from_axis_angle([0, 1, 0], 1e-9))) == (
        pytest.approx(1e-9, rel=1e-6)
    )
