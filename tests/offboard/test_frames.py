"""Frame and quaternion conversions: round trips and known attitudes."""

import math

import numpy as np
import pytest

from offboard import frames
from offboard.rotations import (
    euler_zyx_from_rotmat,
    quat_angle_between,
    quat_to_rotmat,
    rotmat_from_euler_zyx,
    rotmat_to_quat,
)

ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])


def random_quats(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(11)
    quats = rng.normal(size=(n, 4))
    return [q / np.linalg.norm(q) for q in quats]


def test_that_vectors_round_trip() -> None:
    v = np.array([1.0, 2.0, 3.0])
    np.testing.assert_array_equal(frames.enu_to_ned(v), [2.0, 1.0, -3.0])
    np.testing.assert_array_equal(frames.ned_to_enu(frames.enu_to_ned(v)), v)
    np.testing.assert_array_equal(frames.flu_to_frd(v), [1.0, -2.0, -3.0])
    np.testing.assert_array_equal(frames.frd_to_flu(frames.flu_to_frd(v)), v)


def test_that_attitudes_round_trip_and_match_the_matrix_form() -> None:
    for q in random_quats(50):
        q_ned = frames.quat_enu_flu_to_ned_frd(q)
        expected = ENU_TO_NED @ quat_to_rotmat(q) @ FLU_TO_FRD
        np.testing.assert_allclose(quat_to_rotmat(q_ned), expected, atol=1e-12)
        assert quat_angle_between(frames.quat_ned_frd_to_enu_flu(q_ned), q) < 1e-7
        assert q_ned[0] >= 0.0 and np.linalg.norm(q_ned) == pytest.approx(1.0, abs=1e-15)
        # telemetry hands plain tuples of floats over; same result
        np.testing.assert_array_equal(frames.quat_enu_flu_to_ned_frd(tuple(q)), q_ned)


def test_that_known_attitudes_convert() -> None:
    # Level, nose east in ENU (yaw 0) is level, nose east in NED: yaw +90 deg.
    q_ned = frames.quat_enu_flu_to_ned_frd(np.array([1.0, 0.0, 0.0, 0.0]))
    roll, pitch, yaw = euler_zyx_from_rotmat(quat_to_rotmat(q_ned))
    assert (roll, pitch) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert yaw == pytest.approx(math.pi / 2)
    # Nose up 10 deg: FLU pitch -10 deg (about +y left), FRD pitch +10 deg.
    q = rotmat_to_quat(rotmat_from_euler_zyx(0.0, math.radians(-10.0), 0.0))
    roll, pitch, yaw = euler_zyx_from_rotmat(quat_to_rotmat(frames.quat_enu_flu_to_ned_frd(q)))
    assert pitch == pytest.approx(math.radians(10.0))
    # Right wing down: FLU roll -x... a roll of +5 deg in FLU (left wing up? no: right side down) is +5 in FRD.
    q = rotmat_to_quat(rotmat_from_euler_zyx(math.radians(5.0), 0.0, 0.0))
    roll, _, _ = euler_zyx_from_rotmat(quat_to_rotmat(frames.quat_enu_flu_to_ned_frd(q)))
    assert roll == pytest.approx(math.radians(5.0))


@pytest.mark.parametrize("yaw", [-3.0, -1.0, 0.0, 0.5, 2.0, 3.1])
def test_that_yaw_converts_both_ways(yaw: float) -> None:
    assert frames.yaw_ned_to_enu(frames.yaw_enu_to_ned(yaw)) == pytest.approx(yaw)
    rot = rotmat_from_euler_zyx(0.0, 0.0, yaw)
    q_ned = frames.quat_enu_flu_to_ned_frd(rotmat_to_quat(rot))
    _, _, yaw_ned = euler_zyx_from_rotmat(quat_to_rotmat(q_ned))
    assert math.cos(yaw_ned - frames.yaw_enu_to_ned(yaw)) == pytest.approx(1.0)


def test_that_rotmat_quaternion_round_trips_near_half_turns() -> None:
    for rot in (np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])):
        np.testing.assert_allclose(quat_to_rotmat(rotmat_to_quat(rot)), rot, atol=1e-12)
