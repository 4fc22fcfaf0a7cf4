"""The vehicle with sensor noise: its loops and its telemetry use the estimate, its truth
log keeps the truth (and adds the estimate), and a seed makes it reproducible."""

from __future__ import annotations

import copy
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mission.airframes import load_airframe
from sitl_plant.mavlink.config import SitlWireConfig
from sitl_plant.mavlink.server import SitlServer
from sitl_plant.modes import MainMode, ModeFlag, NavState
from sitl_plant.truth_log import ESTIMATE_COLUMNS, read_truth_log
from sitl_plant.vehicle import Vehicle

CUSTOM = int(ModeFlag.CUSTOM_MODE_ENABLED)
HOLD = (0.5, -0.3, -3.0)


@pytest.fixture(scope="module")
def airframe():
    return load_airframe("sih-quadx")


def _hovering(airframe, seed: int = 0, **kwargs) -> Vehicle:
    vehicle = Vehicle(airframe, sensor_noise=True, seed=seed, **kwargs)
    vehicle.run_until(2.1)
    assert vehicle.command_arm(True).accepted
    for _ in range(25):
        vehicle.set_position_target_local_ned(HOLD)
        vehicle.step(0.02)
    assert vehicle.command_set_mode(CUSTOM, MainMode.OFFBOARD, 0).accepted
    for _ in range(500):  # 10 s
        vehicle.set_position_target_local_ned(HOLD)
        vehicle.step(0.02)
    return vehicle


@pytest.fixture(scope="module")
def hovering(airframe):
    return _hovering(airframe)


def test_that_noise_is_off_unless_asked_for(airframe):
    assert not Vehicle(airframe).sensor_noise
    assert Vehicle(airframe).sensors is None
    assert Vehicle(airframe, params={"SIM_SENS_NOISE": 1}).sensor_noise
    own = replace(airframe, autopilot_params=(("SIM_SENS_NOISE", 1.0),))
    assert Vehicle(own).sensor_noise  # an airframe file's autopilot_params
    assert not Vehicle(own, sensor_noise=False).sensor_noise  # the argument wins
    vehicle = Vehicle(airframe, sensor_noise=True)
    assert vehicle.params.get("SIM_SENS_NOISE") == 1  # PARAM_VALUE tells what runs
    assert vehicle.params.set("SIM_SENS_NOISE", 0) == (False, 1)  # chosen at start only


def test_that_the_vehicle_flies_on_its_estimate(hovering):
    vehicle = copy.deepcopy(hovering)
    assert vehicle.nav_state is NavState.OFFBOARD
    truth, nav = [], []
    for _ in range(250):  # 5 s of hold
        vehicle.set_position_target_local_ned(HOLD)
        vehicle.step(0.02)
        truth.append(vehicle.plant_state.pos_ned_m.copy())
        nav.append(vehicle.navigation_state.pos_ned_m)
    truth_a, nav_a = np.array(truth), np.array(nav)
    # the estimate holds the setpoint (it is what is controlled), offset by its velocity's
    # error through MPC_XY_P (0.1-0.3 m RMS, as EKF2's in the PX4 SIH capture) ...
    assert np.sqrt(np.mean((nav_a - HOLD) ** 2, axis=0)).max() < 0.5
    # ... the truth wanders with the estimate's error, a decimetre or so
    error = np.linalg.norm(truth_a - nav_a, axis=1)
    assert 0.005 < np.sqrt(np.mean(error**2)) < 0.3
    assert not np.allclose(truth_a, nav_a, atol=1e-3)
    # the estimated attitude differs from the true one by some tens of mrad: the filter
    # takes the accelerometer bias partly for a tilt (EKF2's roll was about 30 mrad off
    # in the PX4 SIH capture's hover), and the heading from the magnetometer, levelled
    # with that tilt, errs with it (here 40 mrad, most of it yaw)
    est_q = np.array(vehicle.navigation_state.q_wxyz)
    true_q = vehicle.plant_state.q_wxyz
    assert 0.0 < 2.0 * math.acos(min(1.0, abs(float(est_q @ true_q)))) < 0.08


def test_that_the_telemetry_sends_the_estimate_and_the_sensors(hovering):
    vehicle = copy.deepcopy(hovering)
    config = SitlWireConfig(api_local_port=0, api_port=9, gcs_enabled=False, lockstep=True)
    server = SitlServer(vehicle, config)
    try:
        server.telemetry.invalidate()
        odometry = server.telemetry.msg_odometry()
        nav = vehicle.navigation_state
        assert (odometry.x, odometry.y, odometry.z) == pytest.approx(nav.pos_ned_m, abs=1e-5)
        assert (odometry.vx, odometry.vy, odometry.vz) == pytest.approx(nav.vel_ned_m_s, abs=1e-5)
        assert list(odometry.q) == pytest.approx(list(nav.q_wxyz), abs=1e-6)
        local = server.telemetry.msg_local_position_ned()
        assert local.x == pytest.approx(nav.pos_ned_m[0], abs=1e-5)
        position = server.telemetry.msg_global_position_int()
        lat, lon, _ = vehicle.lat_lon_alt(nav.pos_ned_m)
        assert position.lat == round(lat * 1e7) and position.lon == round(lon * 1e7)
        # GPS_RAW_INT is the receiver's fix, HIGHRES_IMU the raw IMU, SCALED_PRESSURE the baro
        fix = vehicle.sensors.latest_gps
        gps = server.telemetry.msg_gps_raw_int()
        assert (gps.lat, gps.lon) == (round(fix.lat_deg * 1e7), round(fix.lon_deg * 1e7))
        imu = server.telemetry.msg_highres_imu()
        sample = vehicle.sensors.latest_imu
        assert (imu.xacc, imu.xgyro) == pytest.approx(
            (sample.accel_frd_m_s2[0], sample.gyro_frd_rad_s[0])
        )
        pressure = server.telemetry.msg_scaled_pressure()
        assert pressure.press_abs == pytest.approx(vehicle.sensors.latest_baro.pressure_pa / 100.0)
    finally:
        server.close()


def test_that_the_truth_log_keeps_the_truth_adds_the_estimate_and_is_reproducible(
    airframe, tmp_path
):
    def fly(seed: int, name: str) -> bytes:
        path = tmp_path / name
        vehicle = _hovering(airframe, seed=seed, truth_log_path=path)
        vehicle.close()
        return path.read_bytes()

    first, again, other = fly(3, "a.csv"), fly(3, "b.csv"), fly(4, "c.csv")
    assert first == again
    assert first != other
    data = read_truth_log(tmp_path / "a.csv")
    header = (tmp_path / "a.csv").read_text().split("\n", 1)[0].split(",")
    assert tuple(header[-len(ESTIMATE_COLUMNS) :]) == ESTIMATE_COLUMNS
    flying = data["t_s"] > 5.0
    gap = np.linalg.norm(data["est_pos_ned_m"][flying] - data["pos_ned_m"][flying], axis=1)
    # the estimate's position error, as EKF2's on SIH in flight: 0.07 / 0.20 / 0.28 m std
    # per axis (0.51 m at most over these 10 s, seed 3)
    assert 0.0 < gap.max() < 1.0
    assert np.abs(data["pos_ned_m"][-1] - HOLD).max() < 0.5  # the true position, flown there


def test_that_a_noiseless_truth_log_has_no_estimate_columns(airframe, tmp_path):
    with Vehicle(airframe, truth_log_path=tmp_path / "t.csv") as vehicle:
        vehicle.step(0.1)
    data = read_truth_log(tmp_path / "t.csv")
    assert "est_pos_n_m" not in data


def _lockstep_run(tmp_path, name: str, seed: int) -> bytes:
    """``flmpc sitl --lockstep --sensor-noise`` with a scripted peer: every ODOMETRY
    answered at once with a position setpoint stamped with its time; arm at 2.2 s,
    OFFBOARD at 2.4 s, take off for 1 m up; the SITL stops itself at 5.5 s."""
    import os
    import subprocess
    import sys

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import common as ml

    log = tmp_path / name
    repo = Path(__file__).resolve().parents[2]
    env = dict(os.environ, PYTHONPATH=str(repo))
    peer = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255)
    port = peer.port.getsockname()[1]
    proc = subprocess.Popen(
        [sys.executable, "-m", "mission.sitl_launch", "--lockstep", "--sensor-noise",
         "--seed", str(seed), "--duration", "5.5", "--truth-log", str(log), "--no-gcs",
         "--api-port", str(port), "--api-local-port", "0"],
        cwd=repo, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        armed = offboard = False
        mask = 0b0000_1101_1111_1000  # position only, yaw rate ignored
        while proc.poll() is None:
            odo = peer.recv_match(type="ODOMETRY", blocking=True, timeout=5.0)
            if odo is None:
                continue
            t_ms = odo.time_usec // 1000
            if t_ms >= 2200 and not armed:
                peer.mav.command_long_send(
                    1, 1, ml.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
                )
                armed = True
            if t_ms >= 2400 and not offboard:
                peer.mav.command_long_send(1, 1, ml.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
                offboard = True
            peer.mav.set_position_target_local_ned_send(
                t_ms, 1, 1, ml.MAV_FRAME_LOCAL_NED, mask, 0.0, 0.0, -1.0, 0, 0, 0, 0, 0, 0, 0, 0
            )
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
        assert "lockstep_timeout" not in err.splitlines()[-1], err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        peer.close()
    return log.read_bytes()


@pytest.mark.integration
def test_that_lockstep_runs_with_sensor_noise_and_one_seed_give_identical_truth_logs(tmp_path):
    first = _lockstep_run(tmp_path, "a.csv", seed=7)
    assert first == _lockstep_run(tmp_path, "b.csv", seed=7)
    assert first != _lockstep_run(tmp_path, "c.csv", seed=8)
    data = read_truth_log(tmp_path / "a.csv")
    assert data["t_s"][-1] == pytest.approx(5.5, abs=0.011)
    assert data["custom_main"][-1] == 6.0 and data["armed"][-1] == 1.0  # OFFBOARD, flying
    # off the ground on PX4's takeoff ramp (1 s spool-up, MPC_TKO_RAMP_T 3 s), climbing
    assert data["pos_d_m"][-1] < -0.05 and data["vel_d_m_s"][-1] < -0.1
    assert np.abs(data["est_pos_d_m"][-1] - data["pos_d_m"][-1]) < 0.5
