"""The navigator flown in simulated time (no wire): AUTO.MISSION item by item, the
acceptance radius, hold times, pause and resume, speed changes, ROI, landing items, the
geofence, DO_REPOSITION, DO_ORBIT and Hold on the ground."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as ml

from mission.airframes import load_airframe
from sitl_plant import nav_commands
from sitl_plant.mission_items import MissionItem, MissionType
from sitl_plant.modes import LandedState, MainMode, MavResult, ModeFlag, NavState
from sitl_plant.vehicle import Vehicle

NAN = math.nan
REL = ml.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
HOLD = (int(ModeFlag.CUSTOM_MODE_ENABLED), int(MainMode.AUTO), 3)
MISSION = (int(ModeFlag.CUSTOM_MODE_ENABLED), int(MainMode.AUTO), 4)


@pytest.fixture
def vehicle() -> Vehicle:
    v = Vehicle(load_airframe("sih-quadx"))
    v.run_until(3.0)  # home set, arming possible
    return v


def item(v: Vehicle, seq: int, command: int, ned=(0.0, 0.0), alt=10.0, p1=0.0, p2=0.0, p4=NAN):
    lat, lon, _ = v.lat_lon_alt((ned[0], ned[1], 0.0))
    return MissionItem(
        seq, REL, command, 0, 1, p1, p2, 0.0, p4, round(lat * 1e7), round(lon * 1e7), alt
    )


def do_item(seq: int, command: int, p1=0.0, p2=0.0) -> MissionItem:
    return MissionItem(seq, ml.MAV_FRAME_MISSION, command, 0, 1, p1, p2, 0, 0, 0, 0, 0)


def waypoint(v, seq, n, e, alt=10.0, **kw):
    return item(v, seq, ml.MAV_CMD_NAV_WAYPOINT, (n, e), alt, **kw)


def upload(v: Vehicle, items: list[MissionItem]) -> None:
    v.navigator.store.replace(MissionType.MISSION, items, 0)


def fly(v: Vehicle, until, t_max_s: float = 120.0, dt_s: float = 0.02) -> list[tuple]:
    """Step until ``until(v)`` (AssertionError at ``t_max_s``); returns the samples
    ``(t, pos, vel, yaw, reached items)`` along the way."""
    out = []
    end = v.t_s + t_max_s
    while not until(v):
        assert v.t_s < end, f"not done within {t_max_s} s (mode {v.status.mode})"
        v.step(dt_s)
        s = v.plant_state
        yaw = math.atan2(2 * (s.q_wxyz[0] * s.q_wxyz[3] + s.q_wxyz[1] * s.q_wxyz[2]),
                         1 - 2 * (s.q_wxyz[2] ** 2 + s.q_wxyz[3] ** 2))  # fmt: skip
        out.append(
            (v.t_s, s.pos_ned_m.copy(), s.vel_ned_m_s.copy(), yaw, v.navigator.pop_reached())
        )
    return out


def reached_at(samples) -> dict[int, np.ndarray]:
    return {seq: pos for _, pos, _, _, seqs in samples for seq in seqs}


def disarmed(v: Vehicle) -> bool:
    return not v.status.armed


def test_that_mission_start_is_denied_without_a_mission(vehicle):
    outcome = nav_commands.mission_start(vehicle, 0)
    assert outcome.result is MavResult.DENIED
    assert vehicle.command_set_mode(*MISSION).result is MavResult.TEMPORARILY_REJECTED
    assert not vehicle.status.armed


def test_that_a_mission_with_takeoff_waypoints_and_rtl_is_flown_in_order_and_ends_disarmed(
    vehicle,
):
    v = vehicle
    upload(v, [
        item(v, 0, ml.MAV_CMD_NAV_TAKEOFF, alt=8.0),
        waypoint(v, 1, 25, 0, p2=2.0),
        waypoint(v, 2, 25, 25, alt=12.0, p2=2.0),
        waypoint(v, 3, 0, 25, p2=2.0),
        do_item(4, ml.MAV_CMD_NAV_RETURN_TO_LAUNCH),
    ])  # fmt: skip
    assert nav_commands.mission_start(v, 0).accepted
    assert v.status.armed and v.nav_state is NavState.AUTO_MISSION  # MISSION_START arms
    samples = fly(v, disarmed, 150.0)
    reached = reached_at(samples)
    assert sorted(reached) == [0, 1, 2, 3, 4]
    assert -reached[0][2] > 8.0 - 0.8  # the takeoff: within NAV_MC_ALT_RAD of 8 m
    for seq, (n, e, alt) in {1: (25, 0, 10), 2: (25, 25, 12), 3: (0, 25, 10)}.items():
        pos = reached[seq]
        assert math.hypot(pos[0] - n, pos[1] - e) <= 2.0 + 0.1  # param2 acceptance
        assert abs(-pos[2] - alt) <= 0.8 + 0.05
    order = [seq for _, _, _, _, seqs in samples for seq in seqs]
    assert order == [0, 1, 2, 3, 4]
    end = v.plant_state.pos_ned_m
    assert math.hypot(end[0], end[1]) < 1.0  # RTL landed at home
    assert v.status.landed_state is LandedState.ON_GROUND


def test_that_the_default_acceptance_radius_lets_the_vehicle_turn_inside_it(vehicle):
    v = vehicle
    upload(v, [waypoint(v, 0, 0, 0), waypoint(v, 1, 40, 0), waypoint(v, 2, 40, 40),
               item(v, 3, ml.MAV_CMD_NAV_LOITER_UNLIM, (40, 40))])  # fmt: skip
    assert nav_commands.mission_start(v, 0).accepted
    samples = fly(v, lambda v: v.navigator.seq_reached >= 2, 120.0)
    corner = reached_at(samples)[1]
    dist = math.hypot(corner[0] - 40.0, corner[1])
    assert 8.0 < dist <= 10.0 + 0.2  # NAV_ACC_RAD 10 m: taken on entering the radius
    speeds = [math.hypot(vel[0], vel[1]) for _, _, vel, _, _ in samples]
    assert max(speeds) == pytest.approx(5.0, abs=0.6)  # MPC_XY_CRUISE


def test_that_a_hold_time_keeps_the_vehicle_at_the_waypoint(vehicle):
    v = vehicle
    upload(v, [waypoint(v, 0, 0, 0, p2=1.0), waypoint(v, 1, 15, 0, p1=4.0, p2=1.0),
               waypoint(v, 2, 0, 0, p2=1.0)])  # fmt: skip
    nav_commands.mission_start(v, 0)
    samples = fly(v, lambda v: v.navigator.seq_reached >= 1, 90.0)
    t_entered = next(t for t, pos, *_ in samples if math.hypot(pos[0] - 15, pos[1]) <= 1.0)
    t_done = samples[-1][0]
    assert t_done - t_entered >= 4.0 - 0.05


def test_that_a_paused_mission_resumes_at_its_current_item(vehicle):
    v = vehicle
    upload(v, [waypoint(v, 0, 0, 0, p2=1.0), waypoint(v, 1, 30, 0, p2=1.0),
               waypoint(v, 2, 30, 20, p2=1.0)])  # fmt: skip
    nav_commands.mission_start(v, 0)
    fly(v, lambda v: v.navigator.seq_reached >= 0 and v.plant_state.pos_ned_m[0] > 10.0, 60)
    assert v.command_set_mode(*HOLD).accepted
    t_pause = v.t_s
    samples = fly(v, lambda v: v.t_s > t_pause + 8.0, 10.0)
    assert v.navigator.mission_current(v.nav_state)[:1] == (1,)  # still at item 1
    assert samples[-1][4] == [] and all(not s[4] for s in samples)
    paused_at = samples[-1][1]
    assert np.linalg.norm(samples[-1][2]) < 0.3  # holding
    assert v.command_set_mode(*MISSION).accepted
    resumed = fly(v, lambda v: v.navigator.seq_reached >= 2, 60.0)
    assert [s for _, _, _, _, seqs in resumed for s in seqs] == [1, 2]
    assert paused_at[0] < 30.0


def test_that_change_speed_sets_the_cruise_speed_of_the_legs_after_it(vehicle):
    v = vehicle
    upload(v, [waypoint(v, 0, 0, 0, p2=1.0), do_item(1, ml.MAV_CMD_DO_CHANGE_SPEED, 1, 3.0),
               waypoint(v, 2, 60, 0, p2=1.0)])  # fmt: skip
    nav_commands.mission_start(v, 0)
    samples = fly(v, lambda v: v.navigator.seq_reached >= 2, 90.0)
    speeds = [math.hypot(vel[0], vel[1]) for _, _, vel, _, _ in samples]
    assert max(speeds) == pytest.approx(3.0, abs=0.4)


def test_that_a_region_of_interest_turns_the_nose_to_it(vehicle):
    v = vehicle
    roi = item(v, 1, ml.MAV_CMD_DO_SET_ROI_LOCATION, (0, 50), alt=0.0)
    upload(v, [waypoint(v, 0, 0, 0, p2=1.0), roi, waypoint(v, 2, 30, 0, p2=1.0)])
    nav_commands.mission_start(v, 0)
    samples = fly(v, lambda v: v.navigator.seq_reached >= 2, 90.0)
    _, pos, _, yaw, _ = samples[-1]
    assert yaw == pytest.approx(math.atan2(50 - pos[1], -pos[0]), abs=0.1)


def test_that_a_land_item_lands_at_its_position_and_finishes_the_mission(vehicle):
    v = vehicle
    upload(v, [waypoint(v, 0, 0, 0, alt=6.0, p2=1.0), item(v, 1, ml.MAV_CMD_NAV_LAND, (12, -8))])
    nav_commands.mission_start(v, 0)
    fly(v, disarmed, 90.0)
    pos = v.plant_state.pos_ned_m
    assert math.hypot(pos[0] - 12, pos[1] + 8) < 0.5
    assert v.navigator.finished
    assert "Mission finished, landed\t" in [t for _, t in v.pop_statustexts()]


def test_that_leaving_an_inclusion_fence_holds_the_vehicle(vehicle):
    v = vehicle
    lat, lon, _ = v.lat_lon_alt((0.0, 0.0, 0.0))
    circle = MissionItem(0, ml.MAV_FRAME_GLOBAL_INT, ml.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 0, 1,
                         20.0, 0, 0, 0, round(lat * 1e7), round(lon * 1e7), 0, 1)  # fmt: skip
    v.navigator.store.replace(MissionType.FENCE, [circle], 0)
    upload(v, [waypoint(v, 0, 0, 0, p2=1.0), waypoint(v, 1, 50, 0, p2=1.0)])
    nav_commands.mission_start(v, 0)
    fly(v, lambda v: v.status.failsafe, 60.0)
    assert v.nav_state is NavState.AUTO_LOITER  # GF_ACTION 2: Hold
    texts = [t for _, t in v.pop_statustexts()]
    assert "Geofence: approaching or outside geofence\t" in texts
    fly(v, lambda v: np.linalg.norm(v.plant_state.vel_ned_m_s) < 0.1, 20.0)
    assert 20.0 < v.plant_state.pos_ned_m[0] < 28.0  # stopped just outside the fence


def test_that_reposition_flies_to_the_point_and_holds_there(vehicle):
    v = vehicle
    v.command_arm(True)
    v.command_takeoff(NAN)
    fly(v, lambda v: v.nav_state is NavState.AUTO_LOITER, 30.0)
    lat, lon, _ = v.lat_lon_alt((20.0, -10.0, 0.0))
    alt = v.origin.alt_m + 6.0
    outcome = nav_commands.reposition(v, (-1, 1, 0, NAN, lat, lon, alt))
    assert outcome.accepted and v.nav_state is NavState.AUTO_LOITER

    def arrived(v: Vehicle) -> bool:
        s = v.plant_state
        return (
            np.linalg.norm(s.pos_ned_m - (20, -10, -6)) < 0.3
            and np.linalg.norm(s.vel_ned_m_s) < 0.2
        )

    fly(v, arrived, 40.0)
    end = v.t_s + 5.0
    held = fly(v, lambda v: v.t_s >= end, 6.0)
    assert max(np.linalg.norm(p - (20, -10, -6)) for _, p, *_ in held) < 0.5


def test_that_reposition_without_the_mode_change_flag_is_unsupported(vehicle):
    outcome = nav_commands.reposition(vehicle, (-1, 0, 0, NAN, NAN, NAN, NAN))
    assert outcome.result is MavResult.UNSUPPORTED


def test_that_an_orbit_circles_its_centre_at_the_radius_and_speed(vehicle):
    v = vehicle
    v.command_arm(True)
    v.command_takeoff(v.origin.alt_m + 5.0)
    fly(v, lambda v: v.nav_state is NavState.AUTO_LOITER, 30.0)
    lat, lon, _ = v.lat_lon_alt((10.0, 0.0, 0.0))
    assert nav_commands.orbit(v, (8.0, 2.0, 0, NAN, lat, lon, v.origin.alt_m + 5.0)).accepted
    assert v.status.custom_main == MainMode.POSCTL and v.status.custom_sub == 1
    fly(v, lambda v: abs(math.hypot(v.plant_state.pos_ned_m[0] - 10, v.plant_state.pos_ned_m[1])
                         - 8.0) < 0.5, 30.0)  # fmt: skip
    t0 = v.t_s + 5.0
    fly(v, lambda v: v.t_s >= t0, 6.0)
    samples = fly(v, lambda v: v.t_s >= t0 + 10.0, 11.0)
    radii = [math.hypot(p[0] - 10, p[1]) for _, p, *_ in samples]
    assert max(abs(r - 8.0) for r in radii) < 0.6
    angles = np.unwrap([math.atan2(p[1], p[0] - 10) for _, p, *_ in samples])
    rate = (angles[-1] - angles[0]) / (samples[-1][0] - samples[0][0])
    assert rate == pytest.approx(2.0 / 8.0, rel=0.1)  # clockwise (positive radius)


def test_that_hold_on_the_ground_after_a_takeoff_command_idles_and_disarms(vehicle):
    v = vehicle
    v.command_arm(True)
    v.step(1.2)
    v.command_takeoff(NAN)
    v.step(0.3)  # ramping up: the land detector has seen the takeoff
    assert v.command_set_mode(*HOLD).accepted
    fly(v, disarmed, 10.0)
    assert v.plant_state.pos_ned_m[2] > -0.2
    assert "Disarmed by landing\t" in [t for _, t in v.pop_statustexts()]


def test_that_reposition_armed_on_the_ground_takes_off_to_the_point(vehicle):
    v = vehicle
    v.command_arm(True)
    assert v.command_set_mode(*HOLD).accepted  # MAVSDK's goto: Hold first
    lat, lon, _ = v.lat_lon_alt((-12.0, 6.0, 0.0))
    assert nav_commands.reposition(v, (-1, 1, 0, NAN, lat, lon, v.origin.alt_m + 4.0)).accepted
    fly(v, lambda v: np.linalg.norm(v.plant_state.pos_ned_m - (-12, 6, -4)) < 0.5, 40.0)
    assert v.status.armed and v.nav_state is NavState.AUTO_LOITER


def test_that_reposition_disarmed_is_dropped_and_hold_stays_idle(vehicle):
    v = vehicle
    lat, lon, _ = v.lat_lon_alt((-12.0, 6.0, 0.0))
    assert nav_commands.reposition(v, (-1, 1, 0, NAN, lat, lon, v.origin.alt_m + 4.0)).accepted
    v.command_arm(True)
    v.step(5.0)
    assert v.plant_state.pos_ned_m[2] > -0.05 and not v.motor_outputs.any()


def test_that_arming_outside_an_inclusion_fence_is_denied(vehicle):
    v = vehicle
    lat, lon, _ = v.lat_lon_alt((100.0, 0.0, 0.0))  # a circle 100 m north, home outside it
    circle = MissionItem(0, ml.MAV_FRAME_GLOBAL_INT, ml.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 0, 1,
                         30.0, 0, 0, 0, round(lat * 1e7), round(lon * 1e7), 0, 1)  # fmt: skip
    v.navigator.store.replace(MissionType.FENCE, [circle], 0)
    outcome = v.command_arm(True)
    assert outcome.result is MavResult.TEMPORARILY_REJECTED
    assert outcome.text == "Arming denied: vehicle outside geofence"


def test_that_a_mission_ended_by_rtl_starts_again_from_its_first_item(vehicle):
    v = vehicle
    upload(v, [waypoint(v, 0, 0, 0, alt=5.0, p2=1.0), waypoint(v, 1, 8, 0, alt=5.0, p2=1.0),
               do_item(2, ml.MAV_CMD_NAV_RETURN_TO_LAUNCH)])  # fmt: skip
    nav_commands.mission_start(v, -1)
    fly(v, disarmed, 90.0)  # landed by the RTL item, disarmed in AUTO.RTL
    assert v.navigator.mission_current(v.nav_state)[0] == 2
    assert v.command_set_mode(*MISSION).accepted  # PX4's checkMissionRestart
    v.step(0.05)  # (the mode's task starts at the next tick)
    assert v.navigator.mission_current(v.nav_state)[0] == 0
    assert v.command_arm(True).accepted
    again = fly(v, lambda v: v.nav_state is NavState.AUTO_RTL, 60.0)
    assert [s for *_, seqs in again for s in seqs] == [0, 1, 2]


def test_that_a_region_of_interest_command_turns_the_mission_legs_to_it(vehicle):
    v = vehicle
    upload(v, [waypoint(v, 0, 0, 0, p2=1.0), waypoint(v, 1, 40, 0, p2=1.0)])
    nav_commands.mission_start(v, 0)
    fly(v, lambda v: v.navigator.seq_reached >= 0, 60.0)
    lat, lon, _ = v.lat_lon_alt((20.0, -40.0, 0.0))
    assert nav_commands.set_roi_location(v, (0, 0, 0, 0, lat, lon, v.origin.alt_m)).accepted
    _, pos, _, yaw, _ = fly(v, lambda v: v.navigator.seq_reached >= 1, 60.0)[-1]
    assert yaw == pytest.approx(math.atan2(-40 - pos[1], 20 - pos[0]), abs=0.1)
    assert nav_commands.clear_roi(v, (NAN,) * 7).accepted and v.navigator.roi_ned_m is None


def test_that_set_home_moves_where_rtl_lands(vehicle):
    v = vehicle
    lat, lon, _ = v.lat_lon_alt((15.0, 5.0, 0.0))
    assert nav_commands.set_home(v, (0, 0, 0, 0, lat, lon, NAN)).result is MavResult.DENIED
    assert nav_commands.set_home(v, (0, 0, 0, 0, lat, lon, v.origin.alt_m)).accepted
    assert v.status.home.pos_ned_m == pytest.approx((15.0, 5.0, 0.0), abs=0.01)
    v.command_arm(True)  # arming takes the current position as home again, as PX4 ...
    assert v.status.home.pos_ned_m == pytest.approx((0.0, 0.0, 0.0), abs=0.01)
    v.command_takeoff(NAN)
    fly(v, lambda v: v.nav_state is NavState.AUTO_LOITER, 30.0)
    assert nav_commands.set_home(v, (0, 0, 0, 0, lat, lon, v.origin.alt_m)).accepted  # ... so after
    assert v.command_return_to_launch().accepted
    fly(v, disarmed, 60.0)
    pos = v.plant_state.pos_ned_m
    assert math.hypot(pos[0] - 15.0, pos[1] - 5.0) < 1.0


def test_that_reposition_with_everything_nan_pauses_braking_to_a_stop(vehicle):
    v = vehicle
    upload(v, [waypoint(v, 0, 0, 0, p2=1.0), waypoint(v, 1, 60, 0, p2=1.0)])
    nav_commands.mission_start(v, 0)
    fly(v, lambda v: v.plant_state.vel_ned_m_s[0] > 4.5, 60.0)
    x0 = v.plant_state.pos_ned_m[0]
    assert nav_commands.reposition(v, (-1, 1, 0, NAN, NAN, NAN, NAN)).accepted
    assert v.nav_state is NavState.AUTO_LOITER
    fly(v, lambda v: np.linalg.norm(v.plant_state.vel_ned_m_s) < 0.05, 20.0)
    stop = v.plant_state.pos_ned_m[0] - x0
    assert 3.0 < stop < 6.0  # ~v^2 / (2 MPC_ACC_HOR) = 4.2 m, no swing back
