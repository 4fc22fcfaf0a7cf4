"""Closed-loop tests of the SITL vehicle (physics + PX4-like autopilot) in simulated time.

The scenarios mirror PX4 v1.18 SIH as captured in tests/data/px4-sih/
(px4-reference.json): takeoff to MIS_TAKEOFF_ALT then AUTO.LOITER (PX4: 6.09 s to the
loiter heartbeat for 2.5 m), OFFBOARD refused without a stream, offboard loss detected
about COM_OF_LOSS_T after the last setpoint (PX4: 1.08 s), "Landing detected" then
"Disarmed by landing" COM_DISARM_LAND later (PX4: 2.03 s).

Every test runs in simulated time; a flying vehicle is built once per module and
deep-copied, so each test takes well under 2 s of wall time.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mission.airframes import load_airframe
from sitl_plant.flight_tasks import TakeoffState
from sitl_plant.modes import LandedState, MainMode, MavResult, MavState, ModeFlag, NavState
from sitl_plant.offboard_setpoints import SetpointKind
from sitl_plant.quat import quat_angle_between, quat_from_euler_zyx
from sitl_plant.truth_log import read_truth_log
from sitl_plant.vehicle import Vehicle
from sitl_plant.wind import GustWind

CUSTOM = int(ModeFlag.CUSTOM_MODE_ENABLED)
NAN3 = (math.nan, math.nan, math.nan)
HOVER_Z = -3.0


@pytest.fixture(scope="module")
def airframe():
    return load_airframe("sih-quadx")


def texts(vehicle: Vehicle) -> list[str]:
    return [text.rstrip("\t") for _, text in vehicle.pop_statustexts()]


def take_off(vehicle: Vehicle, altitude_m: float) -> float:
    """Arm after the prearm delay and take off to ``altitude_m`` above home; returns the
    time (s) from the takeoff command to AUTO.LOITER."""
    vehicle.run_until(2.1)
    assert vehicle.command_arm(True).accepted
    start = vehicle.t_s
    assert vehicle.command_takeoff(vehicle.origin.alt_m + altitude_m).accepted
    while vehicle.status.nav_state is not NavState.AUTO_LOITER:
        vehicle.step(0.02)
        assert vehicle.t_s - start < 20.0, "takeoff did not finish"
    return vehicle.t_s - start


@pytest.fixture(scope="module")
def hovering_template(airframe) -> Vehicle:
    vehicle = Vehicle(airframe)
    take_off(vehicle, -HOVER_Z)
    vehicle.step(4.0)
    vehicle.pop_statustexts()
    return vehicle


@pytest.fixture
def hovering(hovering_template) -> Vehicle:
    """Armed, in AUTO.LOITER at 3 m over home, settled."""
    return copy.deepcopy(hovering_template)


def stream_position(vehicle: Vehicle, pos_ned_m, duration_s: float, dt: float = 0.02) -> None:
    for _ in range(round(duration_s / dt)):
        vehicle.set_position_target_local_ned(pos_ned_m, yaw_rad=0.0)
        vehicle.step(dt)


def enter_offboard(vehicle: Vehicle, pos_ned_m) -> None:
    stream_position(vehicle, pos_ned_m, 0.2)
    assert vehicle.command_set_mode(CUSTOM, MainMode.OFFBOARD, 0).accepted
    assert vehicle.status.nav_state is NavState.OFFBOARD


# ---------------------------------------------------------------------------------------
# Boot, arming, takeoff
# ---------------------------------------------------------------------------------------


def test_that_arming_is_refused_during_prearm_and_accepted_after(airframe):
    vehicle = Vehicle(airframe)
    status = vehicle.status
    assert status.system_status is MavState.UNINIT
    assert status.mode == "AUTO.LOITER" and status.base_mode == 29
    assert status.custom_mode == 0x3040000
    vehicle.step(0.5)
    refused = vehicle.command_arm(True)
    assert refused.result is MavResult.TEMPORARILY_REJECTED
    assert refused.text is not None and refused.text.startswith("Arming denied")
    assert texts(vehicle) == [refused.text]
    vehicle.step(0.7)
    assert vehicle.status.system_status is MavState.STANDBY
    vehicle.run_until(2.1)
    assert vehicle.status.prearm_ok and vehicle.status.home.valid
    assert vehicle.command_arm(True).accepted
    status = vehicle.status
    assert status.armed and status.base_mode == 157 and status.system_status is MavState.ACTIVE
    assert texts(vehicle) == ["Armed by external command"]


def test_that_takeoff_climbs_to_the_target_and_switches_to_loiter(airframe):
    vehicle = Vehicle(airframe)
    seconds = take_off(vehicle, 5.0)
    said = texts(vehicle)
    assert "Takeoff detected" in said
    assert 6.0 < seconds < 9.0  # PX4's profile: 1 s spool-up, 3 s ramp, 1.5 m/s climb
    vehicle.step(3.0)
    state = vehicle.plant_state
    assert vehicle.status.mode == "AUTO.LOITER"
    assert vehicle.status.landed_state is LandedState.IN_AIR
    assert abs(state.pos_ned_m[2] - (-5.0)) < 0.3
    assert np.linalg.norm(state.pos_ned_m[:2]) < 0.1


def test_that_takeoff_without_altitude_climbs_to_mis_takeoff_alt(airframe):
    vehicle = Vehicle(airframe)
    vehicle.run_until(2.1)
    vehicle.command_arm(True)
    start = vehicle.t_s
    assert vehicle.command_takeoff(math.nan).accepted
    landed_states = set()
    while vehicle.status.nav_state is NavState.AUTO_TAKEOFF:
        vehicle.step(0.02)
        landed_states.add(vehicle.status.landed_state)
    # PX4 SIH: 6.09 s from the command to the AUTO.LOITER heartbeat (1 Hz) for 2.5 m
    assert 4.5 < vehicle.t_s - start < 6.5
    assert LandedState.TAKEOFF in landed_states
    assert "Using default takeoff altitude: 2.5 m" in texts(vehicle)
    vehicle.step(4.0)
    assert vehicle.plant_state.pos_ned_m[2] == pytest.approx(-2.5, abs=0.2)


def test_that_an_armed_vehicle_left_on_the_ground_disarms_itself(airframe):
    vehicle = Vehicle(airframe)
    vehicle.run_until(2.1)
    vehicle.command_arm(True)
    vehicle.step(9.8)
    assert vehicle.status.armed
    assert vehicle.takeoff_state is TakeoffState.READY_FOR_TAKEOFF
    vehicle.step(0.4)
    assert not vehicle.status.armed
    assert texts(vehicle)[-1] == "Disarmed by auto preflight disarming"


def test_that_disarming_in_flight_is_refused(hovering):
    outcome = hovering.command_arm(False)
    assert outcome.result is MavResult.TEMPORARILY_REJECTED
    assert hovering.status.armed


# ---------------------------------------------------------------------------------------
# OFFBOARD
# ---------------------------------------------------------------------------------------


def test_that_offboard_is_refused_without_setpoints_and_accepted_with_a_stream(hovering):
    outcome = hovering.command_set_mode(CUSTOM, MainMode.OFFBOARD, 0)
    assert outcome.result is MavResult.TEMPORARILY_REJECTED
    assert texts(hovering) == ["Switching to Offboard is currently not available"]
    assert hovering.status.mode == "AUTO.LOITER"
    stream_position(hovering, (0.0, 0.0, HOVER_Z), 0.5)
    assert hovering.command_set_mode(CUSTOM, MainMode.OFFBOARD, 0).accepted
    status = hovering.status
    assert status.mode == "OFFBOARD" and status.base_mode == 145
    assert status.custom_mode == 0x60000


def test_that_a_position_target_is_held_within_5_cm_in_still_air(hovering):
    # a 0.7 m step: PX4's velocity integrator overshoots by about 3 cm, then settles
    target = np.array([0.5, 0.0, -3.5])
    enter_offboard(hovering, target)
    stream_position(hovering, target, 5.0)
    errors = []
    for _ in range(100):
        stream_position(hovering, target, 0.02)
        errors.append(float(np.linalg.norm(hovering.plant_state.pos_ned_m - target)))
    assert max(errors) < 0.05
    assert hovering.position_target is not None
    assert_allclose(hovering.position_target.pos_ned_m, target)


def test_that_an_attitude_setpoint_stream_hovers_in_offboard(hovering):
    level = quat_from_euler_zyx(0.0, 0.0, 0.0)
    hover = float(hovering.params.get("MPC_THR_HOVER"))
    for _ in range(10):
        hovering.set_attitude_target(level, NAN3, hover)
        hovering.step(0.02)
    assert hovering.command_set_mode(CUSTOM, MainMode.OFFBOARD, 0).accepted
    z0 = hovering.plant_state.pos_ned_m[2]
    for _ in range(150):
        hovering.set_attitude_target(level, NAN3, hover)
        hovering.step(0.02)
    state = hovering.plant_state
    assert hovering.offboard_setpoint_kind is SetpointKind.ATTITUDE
    assert abs(state.pos_ned_m[2] - z0) < 0.2
    assert quat_angle_between(state.q_wxyz, level) < math.radians(1.0)
    assert hovering.attitude_target.thrust_norm == pytest.approx(hover)


def test_that_rate_and_actuator_setpoints_drive_the_inner_loops(hovering):
    hover = float(hovering.params.get("MPC_THR_HOVER"))
    hovering.set_attitude_target(None, (0.0, 0.0, 0.5), hover)
    assert hovering.command_set_mode(CUSTOM, MainMode.OFFBOARD, 0).accepted
    for _ in range(60):
        hovering.set_attitude_target(None, (0.0, 0.0, 0.5), hover)
        hovering.step(0.02)
    assert hovering.offboard_setpoint_kind is SetpointKind.RATES
    assert hovering.plant_state.rates_frd_rad_s[2] == pytest.approx(0.5, abs=0.1)
    assert_allclose(hovering.attitude_target.body_rates_frd_rad_s, [0.0, 0.0, 0.5])
    hovering.accept_actuator_setpoints = True  # as `flmpc sitl --accept-actuator-setpoints`
    for _ in range(30):  # the control mode follows within 0.5 s
        assert hovering.set_actuator_control_target((0.0, 0.0, 0.0), 0.3)
        hovering.step(0.02)
    assert hovering.control_mode_kind is SetpointKind.ACTUATOR
    assert hovering.plant_state.vel_ned_m_s[2] > 0.5  # less than hover thrust: sinking
    assert_allclose(hovering.motor_outputs, 0.3, atol=0.05)


def test_that_actuator_setpoints_are_ignored_as_px4_ignores_them_unless_accepted(hovering):
    for _ in range(10):
        assert not hovering.set_actuator_control_target((0.0, 0.0, 0.0), 0.5)
        hovering.step(0.02)
    assert hovering.last_setpoint_t_s is None  # no offboard signal either: OFFBOARD refused
    assert not hovering.command_set_mode(CUSTOM, MainMode.OFFBOARD, 0).accepted


def test_that_invalid_setpoints_are_ignored(hovering):
    assert not hovering.set_position_target_local_ned(NAN3)
    assert not hovering.set_position_target_local_ned((1.0, math.nan, -5.0))  # x without y
    assert not hovering.set_attitude_target(None, NAN3, 0.5)
    assert not hovering.set_attitude_target((0.0, 0.0, 0.0, 0.0), NAN3, 0.5)
    assert hovering.last_setpoint_t_s is None


def test_that_losing_the_stream_holds_then_lands_and_disarms(hovering):
    hovering.params.set("COM_FAIL_ACT_T", 1.0)
    enter_offboard(hovering, (0.0, 0.0, -2.0))
    stream_position(hovering, (0.0, 0.0, -2.0), 2.0)
    hovering.pop_statustexts()
    last = hovering.last_setpoint_t_s
    assert last is not None
    while hovering.status.nav_state is NavState.OFFBOARD:
        hovering.step(0.01)
        assert hovering.t_s - last < 2.0
    loss_t = hovering.t_s - last
    loss_limit = float(hovering.params.get("COM_OF_LOSS_T")) + 0.2
    assert loss_t <= loss_limit
    assert hovering.status.nav_state is NavState.AUTO_LOITER
    assert hovering.status.system_status is MavState.CRITICAL
    assert texts(hovering) == ["Failsafe activated"]
    hovering.step(0.9)
    assert hovering.status.nav_state is NavState.AUTO_LOITER
    hovering.step(0.2)
    assert hovering.status.nav_state is NavState.AUTO_LAND
    assert hovering.status.landed_state is LandedState.LANDING
    said = []
    while hovering.status.armed:
        hovering.step(0.05)
        said += texts(hovering)
        assert hovering.t_s - last < 25.0, "did not land and disarm"
    assert said == ["Landing at current position", "Landing detected", "Disarmed by landing"]
    touchdown = hovering.plant.last_touchdown_speed_m_s
    assert touchdown is not None and touchdown < 1.0
    assert hovering.status.landed_state is LandedState.ON_GROUND


def test_that_nav_land_from_hover_lands_and_disarms(hovering):
    assert hovering.command_land().accepted
    assert texts(hovering) == ["Landing at current position"]
    start = hovering.t_s
    landed_t = None
    while hovering.status.armed:
        hovering.step(0.05)
        if "Landing detected" in texts(hovering):
            landed_t = hovering.t_s
        assert hovering.t_s - start < 20.0
    assert landed_t is not None
    assert hovering.t_s - landed_t == pytest.approx(2.0, abs=0.1)  # COM_DISARM_LAND
    assert hovering.plant.last_touchdown_speed_m_s < 0.5  # MPC_LAND_CRWL 0.3 m/s
    assert np.linalg.norm(hovering.plant_state.pos_ned_m[:2]) < 0.1
    assert hovering.status.mode == "AUTO.LAND"


def test_that_a_geofence_breach_triggers_its_action(hovering):
    hovering.params.set("GF_MAX_HOR_DIST", 5.0)
    hovering.params.set("GF_ACTION", 2)  # Hold

    def fly_north(duration_s: float) -> None:
        for _ in range(round(duration_s / 0.02)):
            hovering.set_position_target_local_ned((math.nan, math.nan, HOVER_Z), (2.0, 0.0, 0.0))
            hovering.step(0.02)

    fly_north(0.2)
    assert hovering.command_set_mode(CUSTOM, MainMode.OFFBOARD, 0).accepted
    said = []
    for _ in range(300):
        fly_north(0.02)
        said += texts(hovering)
        if hovering.status.failsafe:
            break
    assert hovering.status.nav_state is NavState.AUTO_LOITER
    assert hovering.plant_state.pos_ned_m[0] == pytest.approx(5.0, abs=0.1)
    assert said[0].startswith("Geofence exceeded max horizontal distance")
    assert "Failsafe activated" in said
    fly_north(5.0)  # the stream goes on, the vehicle holds (brakes at MPC_ACC_HOR)
    assert 5.0 < hovering.plant_state.pos_ned_m[0] < 6.5
    assert np.linalg.norm(hovering.plant_state.vel_ned_m_s) < 0.1


def test_that_return_to_launch_flies_home_and_lands(hovering):
    enter_offboard(hovering, (6.0, 3.0, HOVER_Z))
    stream_position(hovering, (6.0, 3.0, HOVER_Z), 4.0)
    assert hovering.command_return_to_launch().accepted
    assert texts(hovering)[0].startswith("RTL: start return at 492 m (3 m above destination)")
    start = hovering.t_s
    while hovering.status.armed:
        hovering.step(0.05)
        assert hovering.t_s - start < 25.0
    assert np.linalg.norm(hovering.plant_state.pos_ned_m[:2]) < 0.3
    assert hovering.status.mode == "AUTO.RTL"


# ---------------------------------------------------------------------------------------
# Parameters, geometry, determinism
# ---------------------------------------------------------------------------------------


def test_that_setting_a_gain_in_flight_updates_the_controller_without_a_bump(hovering):
    z0 = hovering.plant_state.pos_ned_m[2]
    assert hovering.params.set("MC_ROLL_P", 6.0) == (True, 6.0)
    assert hovering.control.inner.params.mc_roll_p == 6.0
    assert hovering.params.set("MPC_THR_HOVER", 0.45)[0]
    hovering.step(2.0)
    assert abs(hovering.plant_state.pos_ned_m[2] - z0) < 0.15
    assert hovering.control.position_controller.hover_thrust == pytest.approx(0.45, abs=1e-6)


def test_that_lat_lon_alt_is_a_flat_earth_projection_around_home(airframe):
    vehicle = Vehicle(airframe, home_lat_deg=47.0, home_lon_deg=8.0, home_alt_m=500.0)
    assert vehicle.lat_lon_alt() == (47.0, 8.0, 500.0)
    lat, lon, alt = vehicle.lat_lon_alt((111.19492664455873, 0.0, -10.0))
    assert lat == pytest.approx(47.001, abs=1e-9)
    assert lon == 8.0 and alt == 510.0
    assert_allclose(vehicle.ned_from_lat_lon_alt(lat, lon, alt), [111.19492664455873, 0, -10])


def test_that_step_advances_to_the_exact_time_with_the_loops_on_their_own_grid(airframe):
    vehicle = Vehicle(airframe)
    for _ in range(20):
        vehicle.step(0.0005)  # half a physics step each: carried over
    assert vehicle.t_s == pytest.approx(0.010)
    assert vehicle._tick == 3  # 250 Hz ticks at 0, 4 and 8 ms
    vehicle.step(0.002)
    assert vehicle.t_s == pytest.approx(0.012) and vehicle._tick == 3
    vehicle.step(0.001)
    assert vehicle._tick == 4


def test_that_the_truth_log_records_the_flight_every_10_ms(airframe, tmp_path):
    path = tmp_path / "truth.csv"
    with Vehicle(airframe, truth_log_path=path) as vehicle:
        vehicle.run_until(2.1)
        vehicle.command_arm(True)
        vehicle.command_takeoff(math.nan)
        vehicle.step(1.0)
        partial = read_truth_log(path)  # flushed while running
        assert len(partial["t_s"]) >= 100
        vehicle.step(2.0)
    data = read_truth_log(path)
    assert_allclose(np.diff(data["t_s"]), 0.01, atol=1e-9)
    assert data["t_s"][-1] == pytest.approx(5.1)
    assert data["rotor_speeds_rad_s"].shape == (len(data["t_s"]), 4)
    assert data["armed"][0] == 0 and data["armed"][-1] == 1
    assert data["nav_state"][-1] == NavState.AUTO_TAKEOFF
    assert data["landed_state"][-1] == LandedState.TAKEOFF


def test_that_identical_runs_write_byte_identical_truth_logs(airframe, tmp_path):
    def fly(path):
        wind = GustWind((0.3, 0.3, 0.1), correlation_time_s=2.0, seed=7)
        with Vehicle(airframe, wind=wind, truth_log_path=path, seed=3) as vehicle:
            vehicle.run_until(2.1)
            vehicle.command_arm(True)
            vehicle.command_takeoff(vehicle.origin.alt_m + 2.0)
            vehicle.step(4.0)
            for _ in range(25):
                vehicle.set_position_target_local_ned((0.5, 0.0, -1.0))
                vehicle.step(0.02)
            vehicle.command_set_mode(CUSTOM, MainMode.OFFBOARD, 0)
            for _ in range(50):
                vehicle.set_position_target_local_ned((0.5, 0.0, -1.0))
                vehicle.step(0.02)
        return path.read_bytes()

    first = fly(tmp_path / "a.csv")
    second = fly(tmp_path / "b.csv")
    assert first == second
    assert len(first) > 10_000
