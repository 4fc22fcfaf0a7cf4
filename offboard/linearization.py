"""Feedback linearization of the quadrotor with dynamic extension (docs/math.md, section
"Dynamic extension and feedback linearisation").

Outputs ``y = [x, y, z, psi]``; thrust ``U1`` is delayed by two controller integrators
(``xi1 = U1``, ``xi2 = dU1/dt``, input ``u1 = d2U1/dt2``) so that every output has a full
relative degree. The linear coordinates are

    W = [x, vx, ax, jx,  y, vy, ay, jy,  z, vz, az, jz,  psi, psi_dot]   (14,)

with the *nominal* acceleration and jerk (without the disturbance), and
``V = [snap_x, snap_y, snap_z, psi_ddot] = alpha + beta [u1, tau]``.

World frame z up, body FLU. Pure functions of the state: no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from offboard.model import VehicleModel

Vec = NDArray[np.float64]

W_SIZE = 14
V_SIZE = 4


class SingularLinearization(ValueError):
    """``beta`` is (nearly) singular: thrust too low or attitude beyond the guard."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason  # "thrust_low" or "tilt_limit"


@dataclass(frozen=True)
class Linearized:
    """``W`` and the pieces of ``alpha``/``beta`` needed by the inverse."""

    W: Vec  # (14,)
    alpha: Vec  # (4,)
    rot: Vec  # (3, 3) body -> world
    k1: float  # psi_dot = k1 q + k2 r
    k2: float
    xi1_n: float


def wrap_angle(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def thrust_acceleration(rot: Vec, thrust_n: float, model: VehicleModel) -> Vec:
    """Nominal acceleration (world, z up) of thrust ``thrust_n`` along the body z axis of
    ``rot``, with gravity: the acceleration entries of ``W``."""
    return np.array(thrust_acceleration_floats(rot.tolist(), thrust_n, model))


def thrust_acceleration_floats(
    rot_rows: list[list[float]], thrust_n: float, model: VehicleModel
) -> tuple[float, float, float]:
    """:func:`thrust_acceleration` on plain floats (``rot`` as its rows): the control
    step's own form, where numpy on a 3-vector costs more than its arithmetic."""
    per_mass = thrust_n / model.mass_kg
    return (
        per_mass * rot_rows[0][2],
        per_mass * rot_rows[1][2],
        per_mass * rot_rows[2][2] - model.gravity_m_s2,
    )


def linearize(
    pos_m: Vec,
    vel_m_s: Vec,
    rot: Vec,
    rates_rad_s: Vec,
    xi1_n: float,
    xi2_n_s: float,
    model: VehicleModel,
    yaw_near_rad: float = 0.0,
    min_cos_tilt: float = math.cos(math.radians(80.0)),
) -> Linearized:
    """``W`` and ``alpha`` at a state; ``psi`` is unwrapped to lie within pi of
    ``yaw_near_rad`` (the reference yaw), so the yaw chain never sees a 2 pi jump.

    Raises SingularLinearization where ``beta`` is not safely invertible.
    """
    # Plain floats: numpy on 3-vectors and 3x3 products costs more than their sums.
    p, q, r = rates_rad_s.tolist()
    rows = rot.tolist()
    angles = _tilt_angles(rows, min_cos_tilt)
    if xi1_n < 1e-3 * model.hover_thrust_n:
        raise SingularLinearization("thrust_low")
    gyro = _gyroscopic_acceleration(p, q, r, model)
    psi_dot, k1, k2, alpha_yaw = _yaw_terms(angles, p, q, r, gyro)
    acc, jerk, alpha_xyz = _translational_terms(rows, (p, q, r), gyro, xi1_n, xi2_n_s, model)

    psi_unwrapped = yaw_near_rad + wrap_angle(angles[4] - yaw_near_rad)
    px, py, pz = pos_m.tolist()
    vx, vy, vz = vel_m_s.tolist()
    W = np.array(
        [
            px, vx, acc[0], jerk[0],
            py, vy, acc[1], jerk[1],
            pz, vz, acc[2], jerk[2],
            psi_unwrapped, psi_dot,
        ]
    )  # fmt: skip
    alpha = np.array([*alpha_xyz, alpha_yaw])
    return Linearized(W=W, alpha=alpha, rot=rot, k1=k1, k2=k2, xi1_n=xi1_n)


# (sin theta, cos theta, sin phi, cos phi, psi) of the ZYX Euler angles
_Angles = tuple[float, float, float, float, float]


def _tilt_angles(rows: list[list[float]], min_cos_tilt: float) -> _Angles:
    """The ZYX Euler angles of ``rot`` (as its rows), only as the yaw output needs them;
    SingularLinearization("tilt_limit") where roll or pitch is beyond the guard."""
    sin_theta = -rows[2][0]
    cos_theta = math.sqrt(max(0.0, 1.0 - sin_theta * sin_theta))
    phi = math.atan2(rows[2][1], rows[2][2])
    psi = math.atan2(rows[1][0], rows[0][0])
    sin_phi, cos_phi = math.sin(phi), math.cos(phi)
    if cos_theta < min_cos_tilt or abs(cos_phi) < min_cos_tilt:
        raise SingularLinearization("tilt_limit")
    return sin_theta, cos_theta, sin_phi, cos_phi, psi


def _gyroscopic_acceleration(
    p: float, q: float, r: float, model: VehicleModel
) -> tuple[float, float, float]:
    """``J^-1 (w x J w)`` (rad/s^2, body FLU) at the body rates ``(p, q, r)``."""
    ix, iy, iz = model.inertia_kg_m2
    return (iz - iy) * q * r / ix, (ix - iz) * p * r / iy, (iy - ix) * p * q / iz


def _yaw_terms(
    angles: _Angles, p: float, q: float, r: float, gyro: tuple[float, float, float]
) -> tuple[float, float, float, float]:
    """``(psi_dot, k1, k2, alpha_yaw)``: the yaw rate ``psi_dot = k1 q + k2 r`` and the
    yaw chain's entry of ``alpha`` (its drift, without the torque)."""
    sin_theta, cos_theta, sin_phi, cos_phi, _ = angles
    tan_theta = sin_theta / cos_theta
    k1 = sin_phi / cos_theta
    k2 = cos_phi / cos_theta
    phi_dot = p + (sin_phi * q + cos_phi * r) * tan_theta
    theta_dot = cos_phi * q - sin_phi * r
    psi_dot = k1 * q + k2 * r
    dk1 = (cos_phi * phi_dot + sin_phi * tan_theta * theta_dot) / cos_theta
    dk2 = (-sin_phi * phi_dot + cos_phi * tan_theta * theta_dot) / cos_theta
    alpha_yaw = -(k1 * gyro[1] + k2 * gyro[2]) + dk1 * q + dk2 * r
    return psi_dot, k1, k2, alpha_yaw


def _translational_terms(
    rows: list[list[float]],
    rates: tuple[float, float, float],
    gyro: tuple[float, float, float],
    xi1_n: float,
    xi2_n_s: float,
    model: VehicleModel,
) -> tuple[tuple[float, float, float], list[float], list[float]]:
    """The x, y and z chains' nominal acceleration and jerk (world, z up) and their
    entries of ``alpha`` (the snap's drift, without the inputs), from ``rot`` as its
    rows: body-frame vectors mapped to the world a row at a time, on floats (a 3x3
    product in numpy cost more than its 18 products)."""
    p, q, r = rates
    gx, gy, _ = gyro
    a_body = xi1_n / model.mass_kg
    da_body = xi2_n_s / model.mass_kg
    # [w]x e3 = (q, -p, 0) and the snap's drift in the body frame
    drift = (
        2.0 * da_body * q + a_body * (p * r - gy),
        -2.0 * da_body * p + a_body * (q * r + gx),
        -a_body * (p * p + q * q),
    )
    acc = thrust_acceleration_floats(rows, xi1_n, model)
    # jerk = da_body R e3 + a_body R [w]x e3
    jerk = [da_body * row[2] + a_body * (row[0] * q - row[1] * p) for row in rows]
    return acc, jerk, [row[0] * drift[0] + row[1] * drift[1] + row[2] * drift[2] for row in rows]


def beta_matrix(lin: Linearized, model: VehicleModel) -> Vec:
    """``beta`` (4x4) such that ``V = alpha + beta [u1, U2, U3, U4]``."""
    m = model.mass_kg
    ix, iy, iz = model.inertia_kg_m2
    rot = lin.rot
    # -(xi1/m) R [e3]x J^-1 : columns for U2, U3 (U4 does not move the thrust axis)
    e3x_jinv = np.array([[0.0, -1.0 / iy, 0.0], [1.0 / ix, 0.0, 0.0], [0.0, 0.0, 0.0]])
    beta = np.zeros((4, 4))
    beta[:3, 0] = rot[:, 2] / m
    beta[:3, 1:] = -(lin.xi1_n / m) * rot @ e3x_jinv
    beta[3, 1:] = [0.0, lin.k1 / iy, lin.k2 / iz]
    return beta


def inverse(lin: Linearized, V: Vec, model: VehicleModel) -> tuple[float, Vec]:
    """``[u1, tau] = beta^-1 (V - alpha)`` in closed form.

    Returns ``u1`` (N/s^2, second derivative of thrust) and ``tau`` (N m, body FLU).
    """
    m = model.mass_kg
    ix, iy, iz = model.inertia_kg_m2
    # R^T (V - alpha) on floats, a column of R at a time
    rows, v, alpha = lin.rot.tolist(), V.tolist(), lin.alpha.tolist()
    e0, e1, e2 = v[0] - alpha[0], v[1] - alpha[1], v[2] - alpha[2]
    s0, s1, s2 = (rows[0][j] * e0 + rows[1][j] * e1 + rows[2][j] * e2 for j in range(3))
    u1 = m * s2
    tau_y = m * s0 * iy / lin.xi1_n
    tau_x = -m * s1 * ix / lin.xi1_n
    tau_z = (v[3] - alpha[3] - lin.k1 * tau_y / iy) * iz / lin.k2
    return u1, np.array([tau_x, tau_y, tau_z])


def chain_matrices() -> tuple[Vec, Vec, Vec]:
    """Continuous ``W_dot = A W + B V + Bd d`` (docs/math.md, paper (15) and (28))."""
    A = np.zeros((W_SIZE, W_SIZE))
    B = np.zeros((W_SIZE, V_SIZE))
    Bd = np.zeros((W_SIZE, 3))
    for axis in range(3):
        base = 4 * axis
        A[base, base + 1] = A[base + 1, base + 2] = A[base + 2, base + 3] = 1.0
        B[base + 3, axis] = 1.0
        Bd[base + 1, axis] = 1.0
    A[12, 13] = 1.0
    B[13, 3] = 1.0
    return A, B, Bd
