"""Condensed linear MPC on the feedback-linearized chains (docs/math.md, section "MPC").

Prediction over ``p`` steps of ``T`` (exact zero-order-hold discretisation):

    W(k+1..k+p) = Psi W(k) + Theta V + Gamma d_hat        (offset-free: d_hat held)

Cost ``sum (W_i - R_i)' Q (W_i - R_i) + (V_i - Vref_i)' F (V_i - Vref_i)`` with a DARE
terminal weight on ``W_p`` (short horizons are unstable without it). ``Q`` and ``F`` are
constant, so the Hessian is constant: OSQP is set up once; each step updates the linear
term and the bounds, warm-started with the shifted previous plan.

Constraints: ``|V| <= V_max`` (paper), and box bounds on the predicted nominal
acceleration states that imply the tilt bound and the thrust range (hard, but
dropped for a step where it cannot be met from the current state, so the QP always
has an answer). A box keeps the four output chains (x, y, z,
yaw) decoupled, so the QP separates into four small ones, one per chain; each is solved
only when its unconstrained optimum (a precomputed gain) violates a constraint, because
otherwise that optimum *is* the QP's solution (fast path).
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import osqp
import scipy.linalg
import scipy.sparse as sp
from numpy.typing import NDArray

Vec = NDArray[np.float64]


@dataclass(frozen=True)
class MpcWeights:
    """Stage weights per output chain and input weights."""

    position: float
    velocity: float
    acceleration: float
    jerk: float
    yaw: float
    yaw_rate: float
    snap: float
    yaw_acceleration: float
    # the z chain's snap weight (None: ``snap``): its thrust goes to the rotors, not through
    # an autopilot's attitude or rate loop whose lag the x and y chains' weight allows for
    snap_vertical: float | None = None


@dataclass(frozen=True)
class MpcBounds:
    """Bounds on ``V`` and on the nominal acceleration states (m/s^2, z up)."""

    snap_horizontal_max_m_s4: float
    snap_vertical_max_m_s4: float
    yaw_acceleration_max_rad_s2: float
    horizontal_acceleration_max_m_s2: float
    vertical_acceleration_min_m_s2: float
    vertical_acceleration_max_m_s2: float


def acceleration_bounds(
    tilt_max_rad: float,
    thrust_min_per_mass: float,
    thrust_max_per_mass: float,
    gravity: float,
    hover_fraction_min: float,
) -> tuple[float, float, float]:
    """Box ``|ax|, |ay| <= h``, ``az in [lo, hi]`` inside the tilt cone and thrust range.

    The thrust vector per mass is ``(ax, ay, az + g)``. The box's worst corner has
    horizontal norm ``sqrt(2) h``; keeping it within ``tan(tilt) (g + lo)`` bounds the
    tilt everywhere in the box, and ``|(h, h, g + hi)| <= thrust_max`` the thrust.
    """
    # Thrust is kept above a share of hover: below it the rotors have little torque left
    # and every unit of horizontal snap costs more torque (tau ~ snap / thrust).
    lo = max(thrust_min_per_mass, hover_fraction_min * gravity) - gravity
    if thrust_max_per_mass <= gravity:
        raise ValueError("thrust range too small: cannot hover")
    h = math.tan(tilt_max_rad) * (gravity + lo) / math.sqrt(2.0)
    # A heavy vehicle (hover near its top thrust) cannot have the whole tilt box and climb:
    # the box gives way so that three quarters of the margin above hover stay for climbing.
    climb_min = 0.75 * (thrust_max_per_mass - gravity)
    h = min(h, math.sqrt(0.5 * (thrust_max_per_mass**2 - (gravity + climb_min) ** 2)))
    hi = math.sqrt(thrust_max_per_mass**2 - 2.0 * h * h) - gravity
    return h, lo, hi


def _state_weights(Ad: Vec, Bv: Vec, Q: Vec, F: Vec, horizon_steps: int) -> tuple[Vec, Vec]:
    """The terminal weight (the unconstrained chain's cost-to-go, the DARE's solution) and
    the horizon's block-diagonal state weight with it as the last block."""
    terminal = scipy.linalg.solve_discrete_are(Ad, Bv, Q, F)
    return terminal, scipy.linalg.block_diag(*([Q] * (horizon_steps - 1) + [terminal]))


def discretize(A: Vec, B: Vec, Bd: Vec, T: float) -> tuple[Vec, Vec, Vec]:
    """Exact ZOH discretisation of ``x_dot = A x + B u + Bd d``."""
    n, m, md = A.shape[0], B.shape[1], Bd.shape[1]
    aug = np.zeros((n + m + md, n + m + md))
    aug[:n, :n] = A
    aug[:n, n : n + m] = B
    aug[:n, n + m :] = Bd
    phi = scipy.linalg.expm(aug * T)
    return phi[:n, :n], phi[:n, n : n + m], phi[:n, n + m :]


def integrator_chain(order: int, velocity_damping_1_s: float = 0.0) -> tuple[Vec, Vec, Vec]:
    """``order`` integrators; the disturbance enters the second state (velocity), which
    may be damped by linear drag (``v_dot = a - c v + d``, still linear)."""
    A = np.eye(order, k=1)
    if order >= 3:
        A[1, 1] = -velocity_damping_1_s
    B = np.zeros((order, 1))
    B[-1, 0] = 1.0
    Bd = np.zeros((order, 1))
    Bd[1, 0] = 1.0
    return A, B, Bd


@dataclass(frozen=True)
class CondensedChain:
    """One chain's horizon in closed form: ``x(k+1..k+p) = Psi x0 + Theta z + Gamma d``,
    the condensed Hessian and the unconstrained optimum's gains (read-only arrays, shared
    by every planner of the same chain)."""

    Ad: Vec
    Bv: Vec
    Bdist: Vec
    terminal_weight: Vec
    Psi: Vec
    Theta: Vec
    Gamma: Vec
    Qbar: Vec
    Fbar: Vec
    hessian: Vec
    gain_x0: Vec
    gain_d: Vec
    gain_ref: Vec
    gain_zref: Vec


@functools.lru_cache(maxsize=64)
def condense_chain(
    order: int,
    sample_time_s: float,
    horizon_steps: int,
    state_weights: tuple[float, ...],
    input_weight: float,
    velocity_damping_1_s: float,
) -> CondensedChain:
    """The chain's condensed horizon. Pure and cached: a process that builds many planners
    of one vehicle (a campaign's cases, a test worker's flights) pays the DARE and the
    condensation once per chain, not once per planner."""
    A, B, Bd = integrator_chain(order, velocity_damping_1_s)
    Ad, Bv, Bdist = discretize(A, B, Bd, sample_time_s)
    p, n = horizon_steps, order
    Q = np.diag(state_weights)
    F = np.array([[input_weight]])
    terminal, Qbar = _state_weights(Ad, Bv, Q, F, p)
    Psi = np.zeros((p * n, n))
    Theta = np.zeros((p * n, p))
    Gamma = np.zeros((p * n, 1))
    power = np.eye(n)
    powers = []
    gamma = np.zeros((n, 1))
    for i in range(p):
        powers.append(power)
        gamma = Ad @ gamma + Bdist
        power = Ad @ power
        Psi[i * n : (i + 1) * n] = power
        Gamma[i * n : (i + 1) * n] = gamma
    for i in range(p):
        for j in range(i + 1):
            Theta[i * n : (i + 1) * n, j] = (powers[i - j] @ Bv)[:, 0]
    Fbar = input_weight * np.eye(p)
    H = Theta.T @ Qbar @ Theta + Fbar
    hessian = 0.5 * (H + H.T)
    H_inv = np.linalg.inv(hessian)
    G = H_inv @ Theta.T @ Qbar
    # z* = gain_x0 x0 + gain_d d + gain_ref r + gain_zref zref
    arrays = (Ad, Bv, Bdist, terminal, Psi, Theta, Gamma[:, 0], Qbar, Fbar, hessian,
              -G @ Psi, -G @ Gamma[:, 0], G, H_inv @ Fbar)  # fmt: skip
    for array in arrays:
        array.setflags(write=False)
    return CondensedChain(*arrays)


# OSQP's own "no limit" (it refuses 0): the default, so that a solve is a function of its
# inputs; the real-time loop alone passes a wall-clock budget (controller.py)
NO_TIME_LIMIT_S = 1e10


@dataclass
class ChainSolution:
    plan: Vec  # (p,) inputs over the horizon
    status: str  # "fast_path", "solved", "relaxed", "failed", "time_budget"


class ChainMpc:
    """Condensed MPC of one integrator chain with a scalar input and disturbance.

    ``x(k+1..k+p) = Psi x0 + Theta z + Gamma d``; cost
    ``sum_i (x_i - r_i)' Q (x_i - r_i) + F (z_i - zref_i)^2`` with terminal ``P`` (DARE).
    Constraints ``|z| <= z_max`` and, optionally, a box on one state over the horizon
    (dropped for the step if it cannot be met from the current state: status "relaxed").
    """

    def __init__(
        self,
        order: int,
        sample_time_s: float,
        horizon_steps: int,
        state_weights: list[float],
        input_weight: float,
        input_max: float,
        bounded_state: int | None = None,
        state_bounds: tuple[float, float] = (-np.inf, np.inf),
        solver_time_limit_s: float = NO_TIME_LIMIT_S,
        solver_max_iter: int = 4000,
        eps: float = 1e-4,
        velocity_damping_1_s: float = 0.0,
    ) -> None:
        chain = condense_chain(order, sample_time_s, horizon_steps,
                               tuple(float(w) for w in state_weights), float(input_weight),
                               float(velocity_damping_1_s))  # fmt: skip
        self.order, self.p = order, horizon_steps
        self.Ad, self.Bv, self.Bdist = chain.Ad, chain.Bv, chain.Bdist
        self.terminal_weight, self.hessian = chain.terminal_weight, chain.hessian
        self.Psi, self.Theta, self.Gamma = chain.Psi, chain.Theta, chain.Gamma
        self.Qbar, self.Fbar = chain.Qbar, chain.Fbar
        self.gain_x0, self.gain_d = chain.gain_x0, chain.gain_d
        self.gain_ref, self.gain_zref = chain.gain_ref, chain.gain_zref
        p, n, Theta, Psi = horizon_steps, order, chain.Theta, chain.Psi
        self.input_max = input_max
        self.bounded_state = bounded_state
        if bounded_state is not None:
            rows = np.arange(p) * n + bounded_state
            self.box_Theta = Theta[rows]
            self.box_Psi = Psi[rows]
            self.box_Gamma = self.Gamma[rows]
            self.box_lo, self.box_hi = state_bounds
        self._setup_solver(solver_time_limit_s, solver_max_iter, eps)
        self._previous: Vec | None = None

    def _setup_solver(self, time_limit: float, max_iter: int, eps: float) -> None:
        p = self.p
        if self.bounded_state is None:
            P = self.hessian
            A = np.eye(p)
            self._l = np.full(p, -self.input_max)
            self._u = np.full(p, self.input_max)
            self._q = np.zeros(p)
            self._nx = p
        else:
            P = self.hessian
            A = np.vstack([np.eye(p), self.box_Theta])
            self._l = np.concatenate([np.full(p, -self.input_max), np.full(p, self.box_lo)])
            self._u = np.concatenate([np.full(p, self.input_max), np.full(p, self.box_hi)])
            self._q = np.zeros(p)
            self._nx = p
        self._P, self._A = P, A
        self.last_q, self.last_l, self.last_u = self._q, self._l, self._u
        self.last_x: Vec | None = None
        self.last_y: Vec | None = None
        self._solver = osqp.OSQP()
        self._solver.setup(
            sp.csc_matrix(np.triu(P)), self._q.copy(), sp.csc_matrix(A), self._l.copy(), self._u.copy(),
            verbose=False, warm_starting=True, polishing=False, eps_abs=eps, eps_rel=eps,
            max_iter=max_iter, time_limit=time_limit,
        )  # fmt: skip

    def solve(
        self, x0: Vec, d: float, ref: Vec, zref: Vec, force_solver: bool = False
    ) -> ChainSolution:
        """``ref`` (p*order,) stacked reference of steps 1..p, ``zref`` (p,) of steps 0..p-1."""
        if not force_solver:
            z = self.gain_x0 @ x0 + self.gain_d * d + self.gain_ref @ ref + self.gain_zref @ zref
            if self._feasible(z, x0, d):
                self.remember(z)
                return ChainSolution(z, "fast_path")
        p = self.p
        q = self._q.copy()
        free = self.Psi @ x0 + self.Gamma * d - ref
        q[:p] = self.Theta.T @ (self.Qbar @ free) - self.Fbar @ zref
        lower, upper = self._l.copy(), self._u.copy()
        if self.bounded_state is not None:
            box_free = self.box_Psi @ x0 + self.box_Gamma * d
            lower[p:] = self.box_lo - box_free
            upper[p:] = self.box_hi - box_free
        status, x = self._run_solver(q, lower, upper)
        if status == "primal infeasible" and self.bounded_state is not None:
            # The state box cannot be met from here (e.g. after a gust): keep only the
            # input bounds, which are always feasible, rather than dropping the plan.
            lower[p:], upper[p:] = -np.inf, np.inf
            status, x = self._run_solver(q, lower, upper)
            if status == "solved":
                status = "relaxed"
        if status not in ("solved", "relaxed"):
            reason = "time_budget" if "time limit" in status else "failed"
            return ChainSolution(self.fallback_plan(), reason)
        assert x is not None
        z = np.asarray(x[:p])
        self.remember(z)
        return ChainSolution(z, status)

    def _run_solver(self, q: Vec, lower: Vec, upper: Vec) -> tuple[str, Vec | None]:
        self.last_q, self.last_l, self.last_u = q, lower, upper
        self._solver.update(q=q, l=lower, u=upper)
        if self._previous is not None:
            self._solver.warm_start(x=self._previous)
        result = self._solver.solve(raise_error=False)
        status = str(result.info.status)
        if status == "solved inaccurate":
            status = "solved"
        x = result.x
        if status == "solved" and (x is None or not np.isfinite(x).all()):
            status = "failed"
        if status == "solved":
            self.last_x, self.last_y = np.asarray(x), np.asarray(result.y)
        return status, x

    def _feasible(self, z: Vec, x0: Vec, d: float) -> bool:
        if np.max(np.abs(z)) > self.input_max:
            return False
        if self.bounded_state is None:
            return True
        box = self.box_Psi @ x0 + self.box_Gamma * d + self.box_Theta @ z
        return bool(np.min(box) >= self.box_lo and np.max(box) <= self.box_hi)

    def remember(self, z: Vec) -> None:
        """Keep ``z`` (shifted by one step) as the next warm start and fallback."""
        self.keep_shifted(np.concatenate([z[1:], z[-1:]]))

    def keep_shifted(self, shifted: Vec) -> None:
        """Keep a plan already shifted by one step (contiguous, (p,)): :meth:`remember`'s
        result, for a caller that shifts several chains' plans at once."""
        self._previous = shifted

    def fallback_plan(self) -> Vec:
        """The previous plan shifted by one step (zeros before any plan), within bounds."""
        if self._previous is None:
            return np.zeros(self.p)
        return np.clip(self._previous[: self.p], -self.input_max, self.input_max)

    def last_qp(self) -> tuple[Vec, Vec, Vec, Vec, Vec]:
        """``(P, q, A, l, u)`` of the QP last sent to OSQP, for KKT checks."""
        return self._P, self.last_q, self._A, self.last_l, self.last_u


@dataclass
class MpcSolution:
    V: Vec  # (4,) first input
    plan: Vec  # (p, 4)
    used_solver: bool
    status: str  # worst chain status: "fast_path" < "solved" < "time_budget" < "failed"
    solve_time_s: float


_STATUS_RANK = {"fast_path": 0, "solved": 1, "relaxed": 2, "time_budget": 3, "failed": 4}
CHAIN_SLICES = (slice(0, 4), slice(4, 8), slice(8, 12), slice(12, 14))


class CondensedMpc:
    """The FL-MPC's predictive controller: one :class:`ChainMpc` per output (x, y, z, yaw)."""

    def __init__(
        self,
        sample_time_s: float,
        horizon_steps: int,
        weights: MpcWeights,
        bounds: MpcBounds,
        solver_time_limit_s: float = NO_TIME_LIMIT_S,
        fast_path: bool = True,
        velocity_damping_1_s: float = 0.0,
    ) -> None:
        self.T, self.p, self.fast_path = sample_time_s, horizon_steps, fast_path
        w, b = weights, bounds
        position = [w.position, w.velocity, w.acceleration, w.jerk]
        common: dict[str, Any] = {"solver_time_limit_s": solver_time_limit_s}
        damped: dict[str, Any] = {**common, "velocity_damping_1_s": velocity_damping_1_s}
        horizontal = (-b.horizontal_acceleration_max_m_s2, b.horizontal_acceleration_max_m_s2)
        vertical = (b.vertical_acceleration_min_m_s2, b.vertical_acceleration_max_m_s2)
        self.chains = (
            ChainMpc(4, sample_time_s, horizon_steps, position, w.snap, b.snap_horizontal_max_m_s4, 2, horizontal, **damped),
            ChainMpc(4, sample_time_s, horizon_steps, position, w.snap, b.snap_horizontal_max_m_s4, 2, horizontal, **damped),
            ChainMpc(4, sample_time_s, horizon_steps, position, w.snap if w.snap_vertical is None else w.snap_vertical,
                     b.snap_vertical_max_m_s4, 2, vertical, **damped),
            ChainMpc(2, sample_time_s, horizon_steps, [w.yaw, w.yaw_rate], w.yaw_acceleration, b.yaw_acceleration_max_rad_s2, **common),
        )  # fmt: skip

        self._build_stacked_gain()

    def _build_stacked_gain(self) -> None:
        """One matrix for all four chains' unconstrained optima and predicted boxes, so the
        fast path costs two matrix-vector products instead of a dozen small ones.

        Data vector: ``[W0 (14), d_hat (3), W_ref (p*14, step-major), V_ref (p*4)]``;
        plan ``z`` is (p*4,) step-major.
        """
        p = self.p
        n_data = 14 + 3 + 14 * p + 4 * p
        gain = np.zeros((4 * p, n_data))
        n_box = 3 * p
        box_gain = np.zeros((n_box, n_data))
        box_plan = np.zeros((n_box, 4 * p))
        box_lo = np.empty(n_box)
        box_hi = np.empty(n_box)
        input_max = np.empty(4 * p)
        for c, (chain, cols) in enumerate(zip(self.chains, CHAIN_SLICES, strict=True)):
            w_cols = np.arange(14)[cols]
            order = len(w_cols)
            ref_cols = np.array([17 + 14 * i + w for i in range(p) for w in w_cols])
            vref_cols = 17 + 14 * p + 4 * np.arange(p) + c
            z_rows = 4 * np.arange(p) + c
            gain[np.ix_(z_rows, w_cols)] = chain.gain_x0
            if c < 3:
                gain[z_rows, 14 + c] = chain.gain_d
            gain[np.ix_(z_rows, ref_cols)] = chain.gain_ref
            gain[np.ix_(z_rows, vref_cols)] = chain.gain_zref
            input_max[z_rows] = chain.input_max
            if chain.bounded_state is not None:
                b_rows = 3 * np.arange(p) + c
                box_gain[np.ix_(b_rows, w_cols)] = chain.box_Psi
                box_gain[b_rows, 14 + c] = chain.box_Gamma
                box_plan[np.ix_(b_rows, z_rows)] = chain.box_Theta
                box_lo[b_rows], box_hi[b_rows] = chain.box_lo, chain.box_hi
            assert order == chain.order
        self._gain, self._box_gain, self._box_plan = gain, box_gain, box_plan
        self._box_lo, self._box_hi, self._input_max = box_lo, box_hi, input_max
        # each chain's entries of [z (4p), box (3p)], to find which one left its bounds
        self._chain_rows = [
            np.concatenate((4 * np.arange(p) + c, 4 * p + 3 * np.arange(p) + c if c < 3 else []))
            .astype(np.int64)
            for c in range(4)
        ]  # fmt: skip
        self._set_bound_vectors()

    def _set_bound_vectors(self) -> None:
        """The bounds of ``[z (4p), box (3p)]`` entry by entry."""
        self._lower = np.concatenate((-self._input_max, self._box_lo))
        self._upper = np.concatenate((self._input_max, self._box_hi))

    def set_acceleration_bounds(self, horizontal_max_m_s2: float, vertical_max_m_s2: float) -> None:
        """Move the x and y chains' acceleration bound and the z chain's upper one: the
        vehicle's thrust range, as its hover thrust estimate tells it, follows the estimate."""
        rows = 3 * np.arange(self.p)
        for c, (lo, hi) in enumerate(((-horizontal_max_m_s2, horizontal_max_m_s2),
                                      (-horizontal_max_m_s2, horizontal_max_m_s2),
                                      (self.chains[2].box_lo, vertical_max_m_s2))):  # fmt: skip
            self.chains[c].box_lo, self.chains[c].box_hi = lo, hi
            self._box_lo[rows + c], self._box_hi[rows + c] = lo, hi
        self._set_bound_vectors()

    def set_data_map(self, data_map: Vec) -> None:
        """A caller's own vector ``raw`` of which the data vector ``[W0 (14), d_hat (3),
        W_ref (p*14, step-major), V_ref (p*4)]`` is the linear function ``data_map @ raw``:
        :meth:`solve_mapped` then takes ``raw``, and the fast path's products come from it
        by one product with the composed matrix (the FL-MPC's reference, its disturbance
        and drag terms and its shift within reach are linear in the flat reference)."""
        self._data_map = data_map
        self._mapped_gain = (
            np.vstack((self._gain, self._box_gain + self._box_plan @ self._gain)) @ data_map
        )

    def solve(
        self, W0: Vec, d_hat: Vec, W_ref: Vec, V_ref: Vec, force_solver: bool = False
    ) -> MpcSolution:
        """``W_ref`` (p, 14) at steps 1..p, ``V_ref`` (p, 4) at steps 0..p-1, ``d_hat`` (3,)."""
        start = time.perf_counter()
        data = np.concatenate([W0, d_hat, W_ref.reshape(-1), V_ref.reshape(-1)])
        z = self._gain @ data
        products = np.concatenate((z, self._box_gain @ data + self._box_plan @ z))
        return self._finish(start, products, force_solver, lambda: (W0, d_hat, W_ref, V_ref))

    def solve_mapped(self, raw: Vec) -> MpcSolution:
        """:meth:`solve` on the data vector ``data_map @ raw`` (:meth:`set_data_map`): the
        unconstrained optima and their boxes by one product with ``raw``, the data vector
        itself built only for a chain that needs the solver. The products' rounding is
        another than :meth:`solve`'s (within 1e-12 relative, tests/offboard/test_mpc.py)."""
        start = time.perf_counter()
        products = self._mapped_gain @ raw
        return self._finish(start, products, False, lambda: self._inputs(raw))

    def _inputs(self, raw: Vec) -> tuple[Vec, Vec, Vec, Vec]:
        """``(W0, d_hat, W_ref, V_ref)`` of the data vector ``data_map @ raw``."""
        p = self.p
        data = self._data_map @ raw
        W_ref = data[17 : 17 + 14 * p].reshape(p, 14)
        return data[:14], data[14:17], W_ref, data[17 + 14 * p :].reshape(p, 4)

    def _finish(
        self,
        start: float,
        products: Vec,
        force_solver: bool,
        inputs: Callable[[], tuple[Vec, Vec, Vec, Vec]],
    ) -> MpcSolution:
        """The plan from ``products``, the unconstrained optima ``z`` (p*4, step-major)
        then their predicted boxes (p*3): a chain whose optimum keeps its bounds flies it
        (fast path), the others are solved from ``inputs()`` (called only then)."""
        p = self.p
        plan = products[: 4 * p].reshape(p, 4)
        if self.fast_path and not force_solver:
            # every input within its bound and every predicted box entry in its box: one
            # test of every entry, and per chain only when some entry failed
            ok = (products >= self._lower) & (products <= self._upper)
            if ok.all():
                chain_ok = [True] * 4
            else:
                chain_ok = [bool(ok[rows].all()) for rows in self._chain_rows]
        else:
            chain_ok = [False] * 4
        # the fast-path chains' next warm start, all at once: each plan shifted by a step
        shifted = np.concatenate((plan[1:], plan[-1:])).T.copy()
        worst = "fast_path"
        if not all(chain_ok):
            W0, d_hat, W_ref, V_ref = inputs()
        for c, (chain, cols) in enumerate(zip(self.chains, CHAIN_SLICES, strict=True)):
            if chain_ok[c]:
                chain.keep_shifted(shifted[c])
                continue
            d = float(d_hat[c]) if c < 3 else 0.0
            result = chain.solve(
                W0[cols], d, W_ref[:, cols].reshape(-1), V_ref[:, c], force_solver=True
            )
            plan[:, c] = result.plan
            if _STATUS_RANK[result.status] > _STATUS_RANK[worst]:
                worst = result.status
        return MpcSolution(
            plan[0].copy(), plan, worst != "fast_path", worst, time.perf_counter() - start
        )
