"""The vehicle's quaternion maths (Hamilton, ``q = [w, x, y, z]``, body -> world), the
one module in ``sitl_plant`` that rotates vectors by quaternions.

In ``sitl_plant`` the body is FRD and the world NED. Kept separate from
``offboard.rotations`` on purpose: the SITL shares no code with the controller, so a
convention bug cannot hide on both sides of the MAVLink wire.

The ``quat_*`` functions take and return numpy arrays. The ``q*`` functions below them
do the same on plain float tuples: the vehicle's control loop, physics, estimator and
telemetry call them thousands of times a second, where numpy's per-call overhead on
4-element arrays would dominate. The last of them are the constructions PX4's matrix
library has (``qcanonical``, ``qbetween``, ``qfrom_dcm``), as the control cascade uses
them.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from sitl_plant.floats import FLT_EPSILON, V3, Quat, Vec, cross, div, dot3, norm3, quat4


def quat_normalize(q_wxyz: ArrayLike) -> Vec:
    """Unit quaternion of ``q_wxyz`` (shape (4,)); raises ValueError for a zero quaternion."""
    q = np.asarray(q_wxyz, dtype=float)
    norm = float(np.linalg.norm(q))
    if not norm > 0.0:
        raise ValueError(f"cannot normalise quaternion {q!r}")
    return q / norm


def quat_multiply(a_wxyz: ArrayLike, b_wxyz: ArrayLike) -> Vec:
    """Hamilton product ``a * b`` (rotation ``b`` applied first, then ``a``)."""
    return np.array(qmul(quat4(a_wxyz), quat4(b_wxyz)))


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


def quat_from_axis_angle(axis: ArrayLike, angle_rad: float) -> Vec:
    """Rotation by ``angle_rad`` about ``axis`` (any non-zero length, in the body frame)."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    half = 0.5 * angle_rad
    return np.concatenate(([math.cos(half)], math.sin(half) * a))


def quat_from_euler_zyx(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Vec:
    """FRD -> NED quaternion from ZYX Euler angles (yaw about down, then pitch, then roll)."""
    return np.array(qfrom_euler_zyx(roll_rad, pitch_rad, yaw_rad))


def quat_to_euler_zyx(q_wxyz: ArrayLike) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad of an FRD -> NED quaternion; pitch clamped to +-pi/2."""
    return qeuler_zyx(qnormalize(quat4(q_wxyz)))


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


def qexp(rx: float, ry: float, rz: float) -> Quat:
    """Quaternion of the rotation vector (rx, ry, rz) (rad)."""
    angle2 = rx * rx + ry * ry + rz * rz
    if angle2 < 1e-12:
        return 1.0 - angle2 / 8.0, 0.5 * rx, 0.5 * ry, 0.5 * rz
    angle = math.sqrt(angle2)
    s = math.sin(0.5 * angle) / angle
    return math.cos(0.5 * angle), rx * s, ry * s, rz * s


def qrotate(q: Quat, v: V3) -> V3:
    """Body vector -> world for the unit quaternion ``q`` (``R(q) v``; as ``quat_rotate``)."""
    w, x, y, z = q
    vx, vy, vz = v
    return (
        (1 - 2 * (y * y + z * z)) * vx + 2 * (x * y - w * z) * vy + 2 * (x * z + w * y) * vz,
        2 * (x * y + w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z - w * x) * vz,
        2 * (x * z - w * y) * vx + 2 * (y * z + w * x) * vy + (1 - 2 * (x * x + y * y)) * vz,
    )


def qrotate_inverse(q: Quat, v: V3) -> V3:
    """World vector -> body for the unit quaternion ``q`` (``R(q)^T v``)."""
    w, x, y, z = q
    return qrotate((w, -x, -y, -z), v)


def qfrom_euler_zyx(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quat:
    """FRD -> NED quaternion of ZYX Euler angles (rad; as ``quat_from_euler_zyx``)."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def qfrom_yaw(yaw_rad: float) -> Quat:
    """FRD -> NED quaternion of a heading alone (rad, from north towards east): a turn
    about the down axis."""
    return math.cos(0.5 * yaw_rad), 0.0, 0.0, math.sin(0.5 * yaw_rad)


def qeuler_zyx(q: Quat) -> V3:
    """(roll, pitch, yaw) in rad of a unit FRD -> NED quaternion (as ``quat_to_euler_zyx``)."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    return roll, pitch, qyaw(q)


def qyaw(q: Quat) -> float:
    """Heading (rad) of a unit FRD -> NED quaternion: the yaw of its ZYX Euler angles."""
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def qcanonical(q: Quat) -> Quat:
    """PX4 ``Quaternion::canonical``: sign such that the first non-zero component is > 0."""
    for c in q:
        if abs(c) > FLT_EPSILON:
            return q if c > 0.0 else (-q[0], -q[1], -q[2], -q[3])
    return q


def qbody_z(q: Quat) -> V3:
    """Third column of R(q): body z axis in world coordinates."""
    w, x, y, z = q
    return 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)


def qbetween(src: V3, dst: V3) -> Quat:
    """Shortest rotation taking ``src`` to ``dst`` (PX4 ``Quaternion(src, dst)``)."""
    cr = cross(src, dst)
    dt = dot3(src, dst)
    if norm3(cr) < 1e-5 and dt < 0.0:
        # antiparallel: rotate by pi about an axis perpendicular to src
        s0, s1, s2 = src
        a0, a1, a2 = abs(s0), abs(s1), abs(s2)
        if a0 < a1:
            axis = (0.0, s2, -s1) if a0 < a2 else (s1, -s0, 0.0)
        elif a1 < a2:
            axis = (-s2, 0.0, s0)
        else:
            axis = (s1, -s0, 0.0)
        n = norm3(axis)
        q = (0.0, div(axis[0], n), div(axis[1], n), div(axis[2], n))
    else:
        q = (dt + math.sqrt(dot3(src, src) * dot3(dst, dst)), *cr)
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return div(w, n), div(x, n), div(y, n), div(z, n)


def qfrom_dcm(r: tuple[V3, V3, V3]) -> Quat:
    """Unit quaternion (w >= 0 branch choice as PX4 ``Quaternion(Dcm)``) of rotation ``r``
    (rows)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r
    tr = r00 + r11 + r22
    q: Quat
    if tr > 0.0:
        t = math.sqrt(1.0 + tr)
        s = 0.5 / t
        q = (0.5 * t, (r21 - r12) * s, (r02 - r20) * s, (r10 - r01) * s)
    elif r00 > r11 and r00 > r22:
        t = math.sqrt(1.0 + r00 - r11 - r22)
        s = 0.5 / t
        q = ((r21 - r12) * s, 0.5 * t, (r10 + r01) * s, (r02 + r20) * s)
    elif r11 > r22:
        t = math.sqrt(1.0 - r00 + r11 - r22)
        s = 0.5 / t
        q = ((r02 - r20) * s, (r10 + r01) * s, 0.5 * t, (r21 + r12) * s)
    else:
        t = math.sqrt(1.0 - r00 - r11 + r22)
        s = 0.5 / t
        q = ((r10 - r01) * s, (r02 + r20) * s, (r21 + r12) * s, 0.5 * t)
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return div(w, n), div(x, n), div(y, n), div(z, n)
