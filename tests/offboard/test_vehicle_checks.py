"""offboard.vehicle_checks: the angle boost undone, the GCS failsafe judged, the hover
thrust parameter doubted, against ArduCopter's rules (its source at the measured commit)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.rotations import rotmat_from_euler_zyx, rotmat_to_quat
from offboard.setpoints import AttitudeSetpoint, RatesSetpoint, TorqueSetpoint
from offboard.vehicle_checks import gcs_failsafe_gap, hover_param_doubt, unboosted, vertical_cos


def _q(roll: float, pitch: float, yaw: float = 0.7) -> np.ndarray:
    return rotmat_to_quat(rotmat_from_euler_zyx(roll, pitch, yaw))


def test_that_the_vertical_cosine_is_cos_roll_times_cos_pitch_whatever_the_yaw():
    for roll, pitch in ((0.3, 0.0), (0.0, -0.5), (0.2, 0.4)):
        assert vertical_cos(_q(roll, pitch)) == pytest.approx(math.cos(roll) * math.cos(pitch))


def test_that_an_attitude_setpoint_sends_thrust_times_the_cosine_of_its_own_tilt():
    sp = AttitudeSetpoint(_q(math.radians(30.0), 0.0), np.zeros(3), 0.5)
    out = unboosted(sp, _q(0.0, 0.0))  # where the vehicle is does not matter
    assert isinstance(out, AttitudeSetpoint)
    assert out.thrust_norm == pytest.approx(0.5 * math.cos(math.radians(30.0)))
    # ArduCopter boosts by at most 1 / 0.1: beyond 84 deg the thrust is divided by 10
    flipped = unboosted(AttitudeSetpoint(_q(math.radians(89.0), 0.0), np.zeros(3), 0.5), _q(0, 0))
    assert flipped.thrust_norm == pytest.approx(0.05)  # type: ignore[union-attr]


def test_that_a_rates_setpoint_takes_the_tilt_of_the_vehicle_and_torque_is_untouched():
    out = unboosted(RatesSetpoint(np.zeros(3), 0.4), _q(0.0, math.radians(20.0)))
    assert out.thrust_norm == pytest.approx(0.4 * math.cos(math.radians(20.0)))  # type: ignore[union-attr]
    torque = TorqueSetpoint(np.zeros(3), 0.4)
    assert unboosted(torque, _q(0.5, 0.5)) is torque


def test_that_the_gcs_failsafe_covers_flmpc_only_when_it_watches_flmpcs_id_alone():
    assert gcs_failsafe_gap(5, 245, 0, 245, "MAV_GCS_SYSID") is None
    assert "FS_GCS_ENABLE is 0" in (gcs_failsafe_gap(0, 245, 0, 245, "MAV_GCS_SYSID") or "")
    assert "could not be read" in (gcs_failsafe_gap(None, None, None, 245, "MAV_GCS_SYSID") or "")
    other = gcs_failsafe_gap(5, 255, 0, 245, "MAV_GCS_SYSID") or ""
    assert "MAV_GCS_SYSID is 255" in other and "not flmpc's 245" in other
    ranged = gcs_failsafe_gap(7, 240, 255, 245, "MAV_GCS_SYSID") or ""
    assert "keeps the failsafe off" in ranged  # a live GCS in the range keeps it quiet
    assert gcs_failsafe_gap(7, 245, 0, 245, "SYSID_MYGCS") is None  # the older name


def test_that_a_default_or_moving_hover_parameter_is_doubted_and_a_learned_one_taken():
    defaults = (0.35, 0.39)
    assert "default" in (hover_param_doubt("MOT_THST_HOVER", 2, [0.39], defaults) or "")
    assert "default" in (hover_param_doubt("MOT_THST_HOVER", 1, [0.35], defaults) or "")
    moving = hover_param_doubt("MOT_THST_HOVER", 2, [0.380, 0.3784], defaults) or ""
    assert "still being learned (0.380, then 0.378" in moving
    assert hover_param_doubt("MOT_THST_HOVER", 2, [0.364, 0.364], defaults) is None
    assert hover_param_doubt("MOT_THST_HOVER", 0, [0.39], defaults) is None  # the user's value
