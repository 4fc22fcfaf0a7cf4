"""Stick shaping, the stick modes' pure parts and the failure injector, in process."""

from __future__ import annotations

import math

import pytest

from mission.airframes import load_airframe
from sitl_plant.failures import AttitudeFailureDetector, Failures, FailureType, FailureUnit
from sitl_plant.manual_tasks import throttle_curve
from sitl_plant.modes import MavResult
from sitl_plant.params import vehicle_params
from sitl_plant.pilot import ManualControl, Sticks, expo_deadzone
from sitl_plant.sensors import GpsSample, ImuSample
from sitl_plant.vehicle import Vehicle


@pytest.fixture
def params():
    return vehicle_params(load_airframe("sih-quadx"), {"SYS_FAILURE_EN": 1})


def test_that_the_stick_shaping_is_px4s_expo_over_the_deadzone():
    assert expo_deadzone(0.1, 0.6, 0.1) == 0.0
    assert expo_deadzone(1.0, 0.6, 0.1) == pytest.approx(1.0)
    assert expo_deadzone(-1.0, 0.6, 0.1) == pytest.approx(-1.0)
    x = (0.5 - 0.1) / 0.9
    assert expo_deadzone(0.5, 0.6, 0.1) == pytest.approx(0.4 * x + 0.6 * x**3)


def test_that_the_throttle_curve_puts_the_hover_thrust_at_centre(params):
    hover = params.get_float("MPC_THR_HOVER")
    assert throttle_curve(0.0, params) == pytest.approx(hover)
    assert throttle_curve(-1.0, params) == pytest.approx(params.get_float("MPC_MANTHR_MIN"))
    assert throttle_curve(1.0, params) == pytest.approx(params.get_float("MPC_THR_MAX"))
    params.set("MPC_THR_CURVE", 1)
    assert throttle_curve(0.0, params) == pytest.approx((0.08 + 1.0) / 2, abs=1e-6)


def test_that_the_sticks_count_as_lost_after_com_rc_loss_t(params):
    pilot = ManualControl(params)
    assert not pilot.signal_ok(0.0)
    pilot.receive(Sticks(1.0, 0.2, 0.3, 0.4, 0.5))
    assert pilot.signal_ok(1.5) and pilot.sticks(1.5).throttle == 0.5
    assert not pilot.signal_ok(1.51) and pilot.sticks(1.51).throttle == 0.0  # centred


def test_that_failures_need_sys_failure_en_and_answer_by_unit_and_type(params):
    f = Failures(params, 4, has_sensors=True)
    assert f.inject(0.0, 101, 1, 5)[0] is MavResult.UNSUPPORTED  # no motor 5
    assert f.inject(0.0, 101, 3, 1)[0] is MavResult.UNSUPPORTED  # garbage
    assert f.inject(0.0, 101, 1, 2) == (MavResult.ACCEPTED, "CMD_INJECT_FAILURE, motor 2 off")
    assert f.stopped(1) and not f.stopped(0)
    assert f.inject(0.0, 101, 0, 0)[0] is MavResult.ACCEPTED and f.motor_stop_mask == 0
    assert f.inject(0.0, FailureUnit.SENSOR_BARO, FailureType.WRONG, 0)[0] is MavResult.UNSUPPORTED
    params.set("SYS_FAILURE_EN", 0)
    assert f.inject(0.0, 101, 1, 1)[0] is MavResult.DENIED


def test_that_stuck_and_off_sensors_change_what_the_estimator_gets(params):
    f = Failures(params, 4, has_sensors=True)
    a = ImuSample(0.0, (0.0, 0.0, -9.8), (0.0, 0.0, 0.0))
    b = ImuSample(0.004, (1.0, 0.0, -9.8), (0.1, 0.0, 0.0))
    assert f.imu(a) == a
    f.inject(0.0, FailureUnit.SENSOR_GYRO, FailureType.STUCK, 0)
    stuck = f.imu(b)
    assert stuck is not None and stuck.gyro_frd_rad_s == a.gyro_frd_rad_s
    assert stuck.accel_frd_m_s2 == b.accel_frd_m_s2 and stuck.t_s == b.t_s
    f.inject(0.0, FailureUnit.SENSOR_ACCEL, FailureType.OFF, 0)
    assert f.imu(b) is None
    fix = GpsSample(1.0, 1.1, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 47.0, 8.0, 500.0, 0.5, 0.8, 0.2)
    f.inject(1.0, FailureUnit.SENSOR_GPS, FailureType.WRONG, 0)
    (wrong,), _, _ = f.slow([fix], None, None)
    assert (wrong.lat_deg, wrong.alt_m, wrong.vel_ned_m_s) == (48.0, 600.0, (6.0, -8.0, 2.0))
    f.inject(2.0, FailureUnit.SENSOR_GPS, FailureType.OFF, 0)
    assert f.slow([fix], None, None)[0] is None
    assert f.position_valid(6.99) and not f.position_valid(7.0)  # EKF2_NOAID_TOUT 5 s


def test_that_the_failure_detector_needs_the_angle_for_the_trigger_time(params):
    fd = AttitudeFailureDetector(params)
    steep = math.radians(61.0)
    assert not fd.update(0.0, steep, 0.0)
    assert not fd.update(0.29, steep, 0.0)
    assert fd.update(0.31, steep, 0.0)
    assert not fd.update(0.32, 0.0, 0.0)


def test_that_a_failure_detected_right_after_arming_disarms():
    v = Vehicle(load_airframe("sih-quadx"), params={"SYS_FAILURE_EN": 1, "COM_LKDOWN_TKO": 5.0})
    v.run_until(2.1)
    assert v.command_arm(True).accepted and v.command_takeoff(v.origin.alt_m + 2.5).accepted
    v.step(4.5)  # climbing, within COM_LKDOWN_TKO + COM_SPOOLUP_TIME (6 s) of arming
    assert v.plant_state.pos_ned_m[2] < -0.3
    assert v.command_inject_failure(101, 1, 1).accepted
    v.step(1.4)
    texts = [t for _, t in v.pop_statustexts()]
    assert "Critical failure detected (attitude)\t" in texts
    assert "Disarmed by failure detector\t" in texts and not v.status.armed
