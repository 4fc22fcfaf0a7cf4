"""The vehicle's own quaternion helpers (Hamilton, ``q = [w, x, y, z]``, body -> world).

In ``sitl_plant`` the body is FRD and the world NED. Kept separate from
``offboard.rotations`` on purpose: the SITL shares no code with the controller, so a
convention bug cannot hide on both sides of the MAVLink wire.

The ``quat_*`` functions take and return numpy arrays. The ``q*`` functions below them
(``qmul``, ``qconj``, ``qnormalize``) do the same on plain float tuples: the vehicle's
control loop calls them a thousand times a second, where numpy's per-call overhead on
4-element arrays would dominate.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

Vec = NDArray[np.float64]
Quat = tuple[float, float, float, float]


def _floats4(q_wxyz: ArrayLike) -> Quat:
    w, x, y, z = np.asarray(q_wxyz, dtype=float).tolist()
    return w, x, y, z


def quat_normalize(q_wxyz: ArrayLike) -> Vec:
    """Unit quaternion of ``q_wxyz`` (shape (4,)); raises ValueError for a zero quaternion."""
    q = np.asarray(q_wxyz, dtype=float)
    norm = float(np.linalg.norm(q))
    if not norm > 0.0:
        raise ValueError(f"cannot normalise quaternion {q!r}")
    return q / norm


def quat_multiply(a_wxyz: ArrayLike, b_wxyz: ArrayLike) -> Vec:
    """Hamilton product ``a * b`` (rotation ``b`` applied first, then ``a``)."""
    return np.array(qmul(_floats4(a_wxyz), _floats4(b_wxyz)))


def quat_conjugate(q_wxyz: ArrayLike) -> Vec:
    """Conjugate (the inverse rotation for a unit quaternion)."""
    q = np.asarray(q_wxyz, dtype=float)
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_to_rotation_matrix(q_wxyz: ArrayLike) -> Vec:
    """3x3 matrix R with ``v_world = R @ v_body``; ``q`` need not be unit."""
    w, x, y, z = quat_normalize(q_wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_rotate(q_wxyz: ArrayLike, v_body: ArrayLike) -> Vec:
    """Rotate a body vector (3,) into the world frame."""
    return quat_to_rotation_matrix(q_wxyz) @ np.asarray(v_body, dtype=float)


def quat_rotate_inverse(q_wxyz: ArrayLike, v_world: ArrayLike) -> Vec:
    """Rotate a world vector (3,) into the body frame."""
    return quat_to_rotation_matrix(q_wxyz).T @ np.asarray(v_world, dtype=float)


def quat_from_axis_angle(axis: ArrayLike, angle_rad: float) -> Vec:
    """Rotation by ``angle_rad`` about ``axis`` (any non-zero length, in the body frame)."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    half = 0.5 * angle_rad
    return np.concatenate(([math.cos(half)], math.sin(half) * a))


def quat_from_euler_zyx(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Vec:
    """FRD -> NED quaternion from ZYX Euler angles (yaw about down, then pitch, then roll)."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def quat_to_euler_zyx(q_wxyz: ArrayLike) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad of an FRD -> NED quaternion; pitch clamped to +-pi/2."""
    w, x, y, z = qnormalize(_floats4(q_wxyz))
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def quat_angle_between(a_wxyz: ArrayLike, b_wxyz: ArrayLike) -> float:
    """Angle (rad, in [0, pi]) of the rotation taking ``a`` to ``b``; sign of q ignored."""
    rel = quat_multiply(quat_conjugate(quat_normalize(a_wxyz)), quat_normalize(b_wxyz))
    # atan2 instead of acos(w): accurate for tiny angles too
    return 2.0 * math.atan2(float(np.linalg.norm(rel[1:])), abs(float(rel[0])))


# -- plain-float forms for the control loop ---------------------------------------------


def qmul(a: Quat, b: Quat) -> Quat:
    """Hamilton product ``a * b`` of float tuples (as ``quat_multiply``)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def qconj(q: Quat) -> Quat:
    """Conjugate of a float tuple (as ``quat_conjugate``)."""
    w, x, y, z = q
    return w, -x, -y, -z


def qnormalize(q: Quat) -> Quat:
    """Unit quaternion of a float tuple (as ``quat_normalize``); ValueError if zero."""
    w, x, y, z = q
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if not norm > 0.0:
        raise ValueError(f"cannot normalise quaternion {q!r}")
    return w / norm, x / norm, y / norm, z / norm
