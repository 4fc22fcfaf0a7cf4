"""StateEstimator: NED/FRD telemetry fields -> VehicleState (ENU/FLU), rejections counted."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from offboard import frames
from offboard.rotations import quat_angle_between, quat_to_rotmat
from offboard.telemetry import (
    MAV_FRAME_BODY_FRD,
    MAV_FRAME_LOCAL_NED,
    Rejection,
    StateEstimator,
)

YAW_NED = 0.6  # heading 0.6 rad east of north
Q_NED = (math.cos(YAW_NED / 2), 0.0, 0.0, math.sin(YAW_NED / 2))


def _odom(est, t_us, pos=(1.0, 2.0, -3.0), vel=(0.5, 0.0, 0.0), q=Q_NED, rates=(0.1, 0.2, 0.3),
          child=MAV_FRAME_LOCAL_NED):  # fmt: skip
    return est.on_odometry(t_us, MAV_FRAME_LOCAL_NED, child, pos, vel, q, rates)


def test_that_odometry_becomes_an_enu_flu_state():
    state = _odom(StateEstimator(), 1_000_000)
    assert state is not None
    assert state.t_s == pytest.approx(1.0)
    assert_allclose(state.pos_m, [2.0, 1.0, 3.0])
    assert_allclose(state.vel_m_s, [0.0, 0.5, 0.0])
    assert_allclose(state.rates_rad_s, [0.1, -0.2, -0.3])
    level_enu = np.array([math.cos(frames.yaw_ned_to_enu(YAW_NED) / 2), 0, 0,
                          math.sin(frames.yaw_ned_to_enu(YAW_NED) / 2)])  # fmt: skip
    assert quat_angle_between(state.q_wxyz, level_enu) < 1e-9


def test_that_body_frame_odometry_velocity_is_rotated_into_the_world():
    vel_body = (1.0, 0.0, 0.0)  # forward, heading YAW_NED
    state = _odom(StateEstimator(), 10, vel=vel_body, child=MAV_FRAME_BODY_FRD)
    vel_ned = quat_to_rotmat(np.array(Q_NED)) @ np.array(vel_body)
    assert_allclose(state.vel_m_s, frames.ned_to_enu(vel_ned), atol=1e-12)


def test_that_older_and_repeated_samples_are_rejected_and_counted():
    est = StateEstimator()
    assert _odom(est, 2000) is not None
    assert _odom(est, 1000) is None
    assert _odom(est, 2000) is None
    assert est.rejections[Rejection.OUT_OF_ORDER] == 1
    assert est.rejections[Rejection.DUPLICATE] == 1
    assert est.state.t_s == pytest.approx(0.002)
    assert est.accepted == 1


@pytest.mark.parametrize(
    ("fields", "reason"),
    [
        ({"pos": (math.nan, 0.0, 0.0)}, Rejection.NONFINITE),
        ({"q": (math.inf, 0.0, 0.0, 0.0)}, Rejection.NONFINITE),
        ({"q": (0.0, 0.0, 0.0, 0.0)}, Rejection.ABSURD),
        ({"vel": (500.0, 0.0, 0.0)}, Rejection.ABSURD),
        ({"rates": (0.0, 90.0, 0.0)}, Rejection.ABSURD),
        ({"pos": (1e7, 0.0, 0.0)}, Rejection.ABSURD),
    ],
)
def test_that_bad_samples_never_change_the_state(fields, reason):
    est = StateEstimator()
    good = _odom(est, 1000)
    assert _odom(est, 2000, **fields) is None
    assert est.rejections[reason] == 1
    assert est.state is good
    assert est.rejections_dict()[reason.value] == 1


def test_that_unknown_odometry_frames_are_rejected():
    est = StateEstimator()
    assert (
        est.on_odometry(1, 99, MAV_FRAME_BODY_FRD, (0, 0, 0), (0, 0, 0), Q_NED, (0, 0, 0)) is None
    )
    assert est.rejections[Rejection.UNSUPPORTED_FRAME] == 1


def test_that_local_position_pairs_with_a_recent_attitude_quaternion():
    est = StateEstimator()
    assert est.on_local_position_ned(100, (1.0, 2.0, -3.0), (0.0, 0.0, -1.0)) is None
    assert est.rejections[Rejection.NO_ATTITUDE] == 1
    est.on_attitude_quaternion(95, Q_NED, (0.0, 0.0, 0.0))
    state = est.on_local_position_ned(110, (1.0, 2.0, -3.0), (0.0, 0.0, -1.0))
    assert_allclose(state.pos_m, [2.0, 1.0, 3.0])
    assert_allclose(state.vel_m_s, [0.0, 0.0, 1.0])
    assert (
        est.on_local_position_ned(500, (1.0, 2.0, -3.0), (0.0, 0.0, 0.0)) is None
    )  # attitude too old


def test_that_ardupilot_attitude_euler_angles_give_the_same_state_as_the_quaternion():
    a, b = StateEstimator(), StateEstimator()
    roll, pitch, yaw = 0.1, -0.2, YAW_NED
    a.on_attitude(10, roll, pitch, yaw, (0.0, 0.0, 0.0))
    from offboard.rotations import rotmat_from_euler_zyx, rotmat_to_quat

    b.on_attitude_quaternion(
        10, tuple(rotmat_to_quat(rotmat_from_euler_zyx(roll, pitch, yaw))), (0, 0, 0)
    )
    sa = a.on_local_position_ned(20, (0, 0, 0), (0, 0, 0))
    sb = b.on_local_position_ned(20, (0, 0, 0), (0, 0, 0))
    assert quat_angle_between(sa.q_wxyz, sb.q_wxyz) < 1e-12
    a.on_attitude(30, math.nan, 0.0, 0.0, (0, 0, 0))
    assert a.rejections[Rejection.NONFINITE] == 1
