"""The feedback linearization: chain-of-integrators identity, round trip, hover."""

import math

import numpy as np
import pytest

from offboard.linearization import (
    SingularLinearization,
    beta_matrix,
    chain_matrices,
    inverse,
    linearize,
)
from offboard.model import VehicleModel
from offboard.mpc import discretize
from offboard.rotations import quat_multiply, quat_to_rotmat, rotmat_from_euler_zyx, rotmat_to_quat

PAPER = VehicleModel(
    mass_kg=2.0, inertia_kg_m2=(1.25, 1.25, 2.5), thrust_min_n=0.0, thrust_max_n=64.0,
    torque_max_n_m=(3.4, 3.4, 0.4),
)  # fmt: skip


def random_state(rng: np.random.Generator):
    rot = rotmat_from_euler_zyx(*rng.uniform(-0.5, 0.5, 2), rng.uniform(-1.0, 1.0))
    return (
        rng.normal(size=3),
        rng.normal(size=3),
        rot,
        rng.normal(scale=0.5, size=3),
        PAPER.hover_thrust_n * rng.uniform(0.7, 1.4),
        rng.normal(scale=2.0),
    )


def closed_loop_derivative(
    x: np.ndarray, V: np.ndarray, model: VehicleModel, yaw_near: float
) -> np.ndarray:
    """Rigid body (z-up, FLU) under the FL inverse; x = [p, v, q, w, xi1, xi2]."""
    p, v, q, w, xi1, xi2 = x[0:3], x[3:6], x[6:10], x[10:13], x[13], x[14]
    rot = quat_to_rotmat(q)
    lin = linearize(p, v, rot, w, xi1, xi2, model, yaw_near_rad=yaw_near)
    u1, tau = inverse(lin, V, model)
    inertia = np.asarray(model.inertia_kg_m2)
    acc = xi1 / model.mass_kg * rot[:, 2] - np.array([0.0, 0.0, model.gravity_m_s2])
    q_dot = 0.5 * quat_multiply(q, np.array([0.0, *w]))
    w_dot = (tau - np.cross(w, inertia * w)) / inertia
    return np.concatenate([v, acc, q_dot, w_dot, [xi2, u1]])


def test_that_the_inverse_makes_every_output_an_exact_chain_of_integrators() -> None:
    rng = np.random.default_rng(7)
    p, v, rot, w, xi1, xi2 = random_state(rng)
    V = np.array([0.8, -0.5, 1.2, 0.3])
    x = np.concatenate([p, v, rotmat_to_quat(rot), w, [xi1, xi2]])
    yaw0 = math.atan2(rot[1, 0], rot[0, 0])
    W0 = linearize(p, v, rot, w, xi1, xi2, PAPER, yaw_near_rad=yaw0).W
    dt, duration = 1e-4, 0.5
    for _ in range(round(duration / dt)):
        k1 = closed_loop_derivative(x, V, PAPER, yaw0)
        k2 = closed_loop_derivative(x + dt / 2 * k1, V, PAPER, yaw0)
        k3 = closed_loop_derivative(x + dt / 2 * k2, V, PAPER, yaw0)
        k4 = closed_loop_derivative(x + dt * k3, V, PAPER, yaw0)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    W_end = linearize(
        x[0:3], x[3:6], quat_to_rotmat(x[6:10]), x[10:13], x[13], x[14], PAPER, yaw0
    ).W
    A, B, Bd = chain_matrices()
    Ad, Bv, _ = discretize(A, B, Bd, duration)
    np.testing.assert_allclose(W_end, Ad @ W0 + Bv @ V, atol=1e-9, rtol=0)


def test_that_inverse_undoes_the_forward_map() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        p, v, rot, w, xi1, xi2 = random_state(rng)
        lin = linearize(p, v, rot, w, xi1, xi2, PAPER, yaw_near_rad=0.0)
        inputs = rng.normal(size=4)
        V = lin.alpha + beta_matrix(lin, PAPER) @ inputs
        u1, tau = inverse(lin, V, PAPER)
        np.testing.assert_allclose([u1, *tau], inputs, atol=1e-9)


def test_that_hover_is_an_equilibrium() -> None:
    lin = linearize(
        np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3), PAPER.hover_thrust_n, 0.0, PAPER
    )
    np.testing.assert_allclose(lin.W, 0.0, atol=1e-12)
    np.testing.assert_allclose(lin.alpha, 0.0, atol=1e-12)
    u1, tau = inverse(lin, np.zeros(4), PAPER)
    assert u1 == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(tau, 0.0, atol=1e-12)


def test_that_yaw_is_unwrapped_next_to_the_reference() -> None:
    rot = rotmat_from_euler_zyx(0.0, 0.0, math.pi - 0.1)
    lin = linearize(
        np.zeros(3), np.zeros(3), rot, np.zeros(3), 20.0, 0.0, PAPER, yaw_near_rad=-math.pi + 0.1
    )
    assert lin.W[12] == pytest.approx(-math.pi - 0.1)


@pytest.mark.parametrize(
    ("rot", "thrust", "reason"),
    [
        (rotmat_from_euler_zyx(math.radians(85.0), 0.0, 0.0), 19.62, "tilt_limit"),
        (rotmat_from_euler_zyx(0.0, math.radians(-85.0), 0.0), 19.62, "tilt_limit"),
        (np.eye(3), 0.0, "thrust_low"),
    ],
)
def test_that_singular_states_are_refused(rot: np.ndarray, thrust: float, reason: str) -> None:
    with pytest.raises(SingularLinearization) as err:
        linearize(np.zeros(3), np.zeros(3), rot, np.zeros(3), thrust, 0.0, PAPER)
    assert err.value.reason == reason
