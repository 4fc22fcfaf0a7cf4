"""The condensed MPC: closed-form gain, LQR equivalence, KKT with active constraints,
fast path equal to the solver."""

import numpy as np
import scipy.linalg

from offboard.mpc import ChainMpc, CondensedMpc, MpcBounds, MpcWeights

WEIGHTS = [400.0, 40.0, 2.0, 0.05]


def chain(**kwargs) -> ChainMpc:
    settings = dict(order=4, sample_time_s=0.05, horizon_steps=20, state_weights=WEIGHTS,
                    input_weight=1e-3, input_max=1e6, eps=1e-9)  # fmt: skip
    settings.update(kwargs)
    return ChainMpc(**settings)


def test_that_the_unconstrained_solution_equals_the_closed_form_gain() -> None:
    mpc = chain()
    rng = np.random.default_rng(0)
    x0, d = rng.normal(size=4), 0.3
    ref, zref = rng.normal(size=80), rng.normal(size=20)
    solved = mpc.solve(x0, d, ref, zref, force_solver=True)
    # Independent closed form: least squares on the stacked cost.
    Qh = scipy.linalg.sqrtm(mpc.Qbar).real
    A = np.vstack([Qh @ mpc.Theta, np.sqrt(1e-3) * np.eye(20)])
    b = np.concatenate([Qh @ (ref - mpc.Psi @ x0 - mpc.Gamma * d), np.sqrt(1e-3) * zref])
    closed_form = np.linalg.lstsq(A, b, rcond=None)[0]
    assert solved.status == "solved"
    np.testing.assert_allclose(
        solved.plan, closed_form, rtol=1e-5, atol=1e-5 * np.abs(closed_form).max()
    )
    fast = mpc.solve(x0, d, ref, zref)
    assert fast.status == "fast_path"
    np.testing.assert_allclose(
        fast.plan, closed_form, rtol=1e-8, atol=1e-8 * np.abs(closed_form).max()
    )


def test_that_a_riccati_terminal_weight_makes_the_first_move_the_lqr_gain() -> None:
    mpc = chain(horizon_steps=5)
    P = mpc.terminal_weight
    R = np.array([[1e-3]])
    K = np.linalg.solve(R + mpc.Bv.T @ P @ mpc.Bv, mpc.Bv.T @ P @ mpc.Ad)
    x0 = np.array([1.0, -0.5, 0.2, 0.1])
    plan = mpc.solve(x0, 0.0, np.zeros(20), np.zeros(5)).plan
    np.testing.assert_allclose(plan[0], -(K @ x0)[0], rtol=1e-8)


def test_that_the_closed_loop_is_stable_with_a_short_horizon() -> None:
    mpc = chain(horizon_steps=4)  # 0.2 s: unstable without the terminal weight
    closed = mpc.Ad + mpc.Bv @ mpc.gain_x0[0:1]
    assert np.max(np.abs(np.linalg.eigvals(closed))) < 1.0


def test_that_the_constrained_answer_satisfies_the_kkt_conditions() -> None:
    mpc = chain(
        input_max=30.0, bounded_state=2, state_bounds=(-1.0, 1.0), eps=1e-6, solver_max_iter=100000
    )
    x0 = np.array([-2.0, 0.0, 0.0, 0.0])  # 2 m away: the plan wants more than 2 m/s^2
    result = mpc.solve(x0, 0.0, np.zeros(80), np.zeros(20), force_solver=True)
    assert result.status == "solved"
    P, q, A, lower, upper = mpc.last_qp()
    x, y = mpc.last_x, mpc.last_y
    Ax = A @ x
    scale = max(1.0, np.abs(q).max())
    # OSQP stops at eps = 1e-6 (ADMM, no polishing): KKT holds to that order.
    np.testing.assert_allclose(P @ x + q + A.T @ y, 0.0, atol=1e-4 * scale)
    assert np.all(Ax >= lower - 1e-4) and np.all(Ax <= upper + 1e-4)
    upper_active = y > 1e-3
    lower_active = y < -1e-3
    np.testing.assert_allclose(Ax[upper_active], upper[upper_active], atol=1e-4)
    np.testing.assert_allclose(Ax[lower_active], lower[lower_active], atol=1e-4)
    assert upper_active.any() or lower_active.any(), "the test must exercise active constraints"
    box = mpc.box_Psi @ x0 + mpc.box_Theta @ result.plan
    assert box.max() <= 1.0 + 1e-4 and box.min() >= -1.0 - 1e-4


def full_mpc(fast_path: bool) -> CondensedMpc:
    weights = MpcWeights(400.0, 40.0, 2.0, 0.05, 100.0, 10.0, 1e-3, 1e-2)
    bounds = MpcBounds(40.0, 1000.0, 20.0, 4.8, -6.4, 17.0)
    return CondensedMpc(0.05, 20, weights, bounds, fast_path=fast_path)


def test_that_the_fast_path_equals_the_solver_when_no_constraint_is_active() -> None:
    rng = np.random.default_rng(5)
    fast, solver = full_mpc(True), full_mpc(False)
    for chain_mpc in solver.chains:
        chain_mpc._solver.update_settings(eps_abs=1e-9, eps_rel=1e-9)
    for _ in range(5):
        W0 = rng.normal(scale=0.01, size=14)
        W_ref = rng.normal(scale=0.01, size=(20, 14))
        V_ref = rng.normal(scale=0.01, size=(20, 4))
        d = rng.normal(scale=0.01, size=3)
        a = fast.solve(W0, d, W_ref, V_ref)
        b = solver.solve(W0, d, W_ref, V_ref)
        assert a.status == "fast_path" and b.used_solver
        np.testing.assert_allclose(a.plan, b.plan, atol=1e-5 * max(1.0, np.abs(b.plan).max()))


def test_that_a_failed_solve_falls_back_to_the_shifted_previous_plan() -> None:
    mpc = chain(input_max=30.0, bounded_state=2, state_bounds=(-2.0, 2.0))
    first = mpc.solve(
        np.array([-3.0, 0.0, 0.0, 0.0]), 0.0, np.zeros(80), np.zeros(20), force_solver=True
    )
    mpc._solver.update_settings(max_iter=1)
    second = mpc.solve(
        np.array([-2.9, 0.1, 0.5, 0.0]), 0.0, np.zeros(80), np.zeros(20), force_solver=True
    )
    assert second.status == "failed"
    np.testing.assert_allclose(second.plan[:-1], first.plan[1:])


def test_that_the_mapped_products_give_the_plan_of_the_data_vector_within_round_off() -> None:
    # solve_mapped's one product with data_map composed into the gains against solve()
    # on the data vector itself: the same plan to 1e-9 relative, fast path or solver
    from offboard.flmpc_planners import reference_data_map

    rng = np.random.default_rng(8)
    data_map, _ = reference_data_map(20, 0.1)
    weights = MpcWeights(400.0, 40.0, 2.0, 0.05, 100.0, 10.0, 1e-3, 1e-2)
    bounds = MpcBounds(40.0, 1000.0, 20.0, 4.8, -6.4, 17.0)
    mapped, direct = (CondensedMpc(0.05, 20, weights, bounds) for _ in range(2))
    mapped.set_data_map(data_map)
    for scale, status in ((0.01, "fast_path"), (0.01, "fast_path"), (3.0, None)):
        raw = rng.normal(scale=scale, size=data_map.shape[1])
        data = data_map @ raw
        W_ref, V_ref = data[17:297].reshape(20, 14), data[297:].reshape(20, 4)
        a = mapped.solve_mapped(raw)
        b = direct.solve(data[:14], data[14:17], W_ref, V_ref)
        assert a.status == b.status and (status is None or a.status == status)
        np.testing.assert_allclose(a.plan, b.plan, rtol=0.0, atol=1e-9 * np.abs(b.plan).max())
    assert a.used_solver  # the last, far from the reference, met a bound


def test_that_the_reference_map_moves_the_accelerations_and_positions_as_the_law_does() -> None:
    from offboard.flmpc_planners import V_FROM_FLAT, W_FROM_FLAT, reference_data_map

    rng = np.random.default_rng(9)
    p, drag = 3, 0.25
    data_map, first_map = reference_data_map(p, drag)
    W0, d_hat, flat, shift = (rng.normal(size=n) for n in (14, 3, (p + 1) * 18, 3))
    data = data_map @ np.concatenate((W0, d_hat, flat, shift))
    table = flat.reshape(p + 1, 18).copy()
    table[:, 6:9] += drag * table[:, 3:6] - d_hat
    table[:, 0:3] += shift
    W_ref = table[:, list(W_FROM_FLAT)]
    np.testing.assert_allclose(data[:17], np.concatenate((W0, d_hat)), rtol=1e-15)
    np.testing.assert_allclose(data[17 : 17 + 14 * p], W_ref[1:].reshape(-1), rtol=1e-12)
    np.testing.assert_allclose(
        data[17 + 14 * p :], flat.reshape(p + 1, 18)[:-1, list(V_FROM_FLAT)].reshape(-1)
    )
    np.testing.assert_allclose(
        first_map @ np.concatenate((W0, d_hat, flat, shift)), W_ref[0], rtol=1e-12
    )
