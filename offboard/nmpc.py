"""Nonlinear MPC of the rigid body, multiple shooting, solved with CasADi (docs/nmpc.md).

State ``x = [p (3), v (3), q_wxyz (4), w (3)]`` (z-up world, body FLU), input
``u = [U1, tau (3)]`` (N, N m) held over each of ``N`` intervals of ``dt``:

    p' = v,  v' = (U1/m) R(q) e3 - g e3 - c v + d,  q' = q [0, w] / 2,
    J w' = tau - w x J w

the model the FL-MPC linearises (same airframe, drag ``c`` and disturbance estimate
``d``, held over the horizon). Through an autopilot's attitude or rate loop
(``NmpcProblem.inner_loop_lag_s`` > 0) the last three inputs are commanded body rates
``w_c`` instead, ``w' = (w_c - w) / lag``: that loop, not the plan, turns the vehicle, and
with the rotors' torque the plan's own bound knows nothing of. Decision vector, node by node:
``z = [s_0, u_0, s_1, u_1, ..., s_N]``, ``s_k = [x_k, T_k]`` with ``T_k`` the thrust of
the interval that ends at node ``k`` (``T_0`` that of the first): the cost of a node then
depends on that node's variables only, the block structure a Riccati-based QP solver
(HPIPM) needs. Constraints, stage by stage (``[gap_0, path_0, gap_1, path_1, ...,
path_N]``, the order HPIPM reads): ``x_0`` is the measured state and ``T_0 = U1_0``; each
interval's RK4 end meets the next node, ``T_{k+1} = U1_k``; the body z axis within the
tilt bound at nodes 1..N; bounds on ``U1`` and ``tau``. The cost is a sum of squares ``|r(z)|^2 / 2``:
position, velocity, the nominal acceleration ``(U1/m) R e3 - g e3`` and jerk
``(U1/m) R [w]x e3`` (the FL-MPC's chain states, with its weights), yaw (``sin`` of its
error, through the heading of the body x axis), yaw rate and roll/pitch rates against the
reference, thrust against the reference's, torque against zero, and a terminal weight
on the last node. Without the acceleration and jerk terms a horizon of 1 s leaves the
paper's vehicle tilted and turning at its end, and the waypoint runs diverge.

Two solvers of one problem: :class:`RtiSolver`, one SQP step with the Gauss-Newton
Hessian ``Jr' Jr`` (a QP through CasADi's conic interface), and :class:`IpoptSolver`,
the full solve. Pure: no clock, no I/O; CasADi is imported by :func:`import_casadi`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from offboard.model import VehicleModel
from offboard.validation import InvalidValue

Vec = NDArray[np.float64]

NX, NU = 13, 4
NS = NX + 1  # a node: the rigid body's state and the thrust of the interval ending there
# per node: position (3), velocity (3), nominal acceleration (3), jerk (3), yaw, yaw rate,
# thrust (N)
REF_WIDTH = 15
INSTALL_HINT = "pip install -e '.[nmpc]'"


def import_casadi() -> Any:
    """The casadi module, or InvalidValue naming the install command (one line)."""
    try:
        import casadi
    except ImportError:
        raise InvalidValue("--controller", "nmpc", f"CasADi installed: {INSTALL_HINT}") from None
    return casadi


@dataclass(frozen=True)
class NmpcWeights:
    position: float
    velocity: float
    acceleration: float
    jerk: float
    yaw: float
    yaw_rate: float
    rates: float
    thrust: float  # on (U1 - U1_ref) / (m g)
    torque: float  # on tau_i / torque_max_i
    terminal_factor: float


@dataclass(frozen=True)
class NmpcProblem:
    """Horizon ``horizon_steps`` of ``sample_time_s``; tilt bound at the nodes."""

    sample_time_s: float
    horizon_steps: int
    weights: NmpcWeights
    tilt_max_rad: float
    rk4_steps: int = 1
    # 0: the inputs are torques (torque setpoints, or in process); > 0: they are body
    # rates commanded to an autopilot's loop, which the vehicle's rates follow with this
    # time constant (s)
    inner_loop_lag_s: float = 0.0


@dataclass
class NmpcResult:
    z: Vec  # the new iterate (decision vector)
    status: str  # "solved", "failed" or "time_budget"
    iterations: int


def _dynamics(ca: Any, x: Any, u: Any, d: Any, model: VehicleModel, lag_s: float) -> Any:
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    p, q, r = x[10], x[11], x[12]
    thrust_per_mass = u[0] / model.mass_kg
    # R(q) e3, the body z axis in the world
    b3 = ca.vertcat(2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy))
    acc = thrust_per_mass * b3 - model.drag_per_mass_1_s * x[3:6] + d
    acc[2] -= model.gravity_m_s2
    q_dot = 0.5 * ca.vertcat(
        -qx * p - qy * q - qz * r,
        qw * p + qy * r - qz * q,
        qw * q + qz * p - qx * r,
        qw * r + qx * q - qy * p,
    )
    if lag_s > 0.0:
        # an autopilot's loop between: the rates follow the commanded ones, first order
        w_dot = (u[1:4] - x[10:13]) / lag_s
    else:
        ix, iy, iz = model.inertia_kg_m2
        w_dot = ca.vertcat(
            (u[1] - (iz - iy) * q * r) / ix,
            (u[2] - (ix - iz) * p * r) / iy,
            (u[3] - (iy - ix) * p * q) / iz,
        )
    return ca.vertcat(x[3:6], acc, q_dot, w_dot)


def _rk4(ca: Any, x: Any, u: Any, d: Any, h: Any, problem: NmpcProblem, model: VehicleModel) -> Any:
    steps, lag = problem.rk4_steps, problem.inner_loop_lag_s
    step = h / steps
    for _ in range(steps):
        k1 = _dynamics(ca, x, u, d, model, lag)
        k2 = _dynamics(ca, x + 0.5 * step * k1, u, d, model, lag)
        k3 = _dynamics(ca, x + 0.5 * step * k2, u, d, model, lag)
        k4 = _dynamics(ca, x + step * k3, u, d, model, lag)
        x = x + step / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def _rotation(xk: Any, ca: Any) -> Any:
    """R(q) of a node's quaternion (body to world), as a CasADi matrix."""
    qw, qx, qy, qz = xk[6], xk[7], xk[8], xk[9]
    return ca.vertcat(
        ca.horzcat(1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)),
        ca.horzcat(2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)),
        ca.horzcat(2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)),
    )


def _cos_tilt(xk: Any) -> Any:
    """The body z axis' vertical component at a node: the cosine of its tilt."""
    return 1 - 2 * (xk[7] ** 2 + xk[8] ** 2)


class _Rows:
    """Constraint rows with their bounds, in the order they are added."""

    def __init__(self) -> None:
        self.rows: list[Any] = []
        self.lower: list[float] = []
        self.upper: list[float] = []

    def add(self, row: Any, lower: float, upper: float) -> None:
        self.rows.append(row)
        self.lower.extend([lower] * row.numel())
        self.upper.extend([upper] * row.numel())


class RigidBodyOcp:
    """The optimal control problem as CasADi expressions of ``z`` and the parameter
    vector ``[x0 (13), d (3), ref (15, N+1) column-major]``."""

    def __init__(self, model: VehicleModel, problem: NmpcProblem) -> None:
        ca = import_casadi()
        self.ca, self.model, self.problem = ca, model, problem
        n = self.n = problem.horizon_steps
        self.n_z = (n + 1) * NS + n * NU
        self.z = z = ca.SX.sym("z", self.n_z)
        self.par = par = ca.SX.sym("par", NX + 3 + REF_WIDTH * (n + 1))
        xs = [z[k * (NS + NU) : k * (NS + NU) + NS] for k in range(n + 1)]
        us = [z[k * (NS + NU) + NS : (k + 1) * (NS + NU)] for k in range(n)]
        x, u, d, h = (
            ca.SX.sym(name, size) for name, size in (("x", NX), ("u", NU), ("d", 3), ("h", 1))
        )
        # one interval of the model, of any length: the plan between its nodes
        self.propagate = ca.Function(
            "propagate", [x, u, d, h], [_rk4(ca, x, u, d, h, problem, model)]
        )
        dt = problem.sample_time_s
        interval = ca.Function("interval", [x, u, d], [_rk4(ca, x, u, d, dt, problem, model)])
        self._constrain(interval, xs, us, par[:NX], par[NX : NX + 3])
        ref = ca.reshape(par[NX + 3 :], REF_WIDTH, n + 1)
        self.residual = ca.vertcat(
            *self._node_residuals(xs, ref), *self._input_residuals(xs, us, ref)
        )
        self._gauss_newton_terms()

    def _constrain(self, step: Any, xs: list[Any], us: list[Any], x0: Any, dist: Any) -> None:
        """``g``, ``lbg``, ``ubg``: stage by stage, the gap to the next node (as
        "next = f(node)": HPIPM reads -I on the next node), the first node at ``x0``, the
        tilt bound at nodes 1..N; ``lbg_untilted`` the same without the tilt rows."""
        ca, n = self.ca, self.n
        cos_tilt = math.cos(self.problem.tilt_max_rad)
        rows = _Rows()
        for k in range(n):
            rows.add(ca.vertcat(step(xs[k][:NX], us[k], dist), us[k][0]) - xs[k + 1], 0.0, 0.0)
            if k == 0:
                rows.add(ca.vertcat(xs[0][:NX] - x0, xs[0][NX] - us[0][0]), 0.0, 0.0)
            else:
                rows.add(_cos_tilt(xs[k]), cos_tilt, np.inf)
        rows.add(_cos_tilt(xs[n]), cos_tilt, np.inf)
        self.g = ca.vertcat(*rows.rows)
        self.lbg, self.ubg = np.array(rows.lower), np.array(rows.upper)
        self.lbg_untilted = np.where(np.isinf(self.ubg), -np.inf, self.lbg)  # the tilt rows' off

    def _node_residuals(self, xs: list[Any], ref: Any) -> list[Any]:
        """Nodes 1..N against the reference (the last ``terminal_factor`` times)."""
        ca, model, w, n = self.ca, self.model, self.problem.weights, self.n
        residuals = []
        for k in range(1, n + 1):
            xk, rk = xs[k], ref[:, k]
            s = math.sqrt(w.terminal_factor) if k == n else 1.0
            rot = _rotation(xk, ca)
            # heading error: sin(psi - psi_ref) for a level body x axis R e1
            yaw_error = rot[1, 0] * ca.cos(rk[12]) - rot[0, 0] * ca.sin(rk[12])
            # the thrust of the interval that ends here, as the FL-MPC's acceleration state
            thrust_per_mass = xk[NX] / model.mass_kg
            acc = thrust_per_mass * rot[:, 2] - ca.vertcat(0, 0, model.gravity_m_s2)
            jerk = thrust_per_mass * ca.mtimes(rot, ca.vertcat(xk[11], -xk[10], 0))
            residuals += [
                s * math.sqrt(w.position) * (xk[0:3] - rk[0:3]),
                s * math.sqrt(w.velocity) * (xk[3:6] - rk[3:6]),
                s * math.sqrt(w.acceleration) * (acc - rk[6:9]),
                s * math.sqrt(w.jerk) * (jerk - rk[9:12]),
                s * math.sqrt(w.yaw) * yaw_error,
                s * math.sqrt(w.yaw_rate) * (xk[12] - rk[13]),
                s * math.sqrt(w.rates) * xk[10:12],
            ]
        return residuals

    def _input_residuals(self, xs: list[Any], us: list[Any], ref: Any) -> list[Any]:
        """Thrust against the reference's (over hover), torque against zero (over the
        rotors' per axis); with an inner loop the torque its rate command asks for."""
        w, model = self.problem.weights, self.model
        hover = model.hover_thrust_n
        torque_max = np.asarray(model.torque_max_n_m, dtype=float)
        lag = self.problem.inner_loop_lag_s
        inertia = np.asarray(model.inertia_kg_m2, dtype=float)
        residuals = []
        for k in range(self.n):
            torque = us[k][1:4] if lag <= 0.0 else inertia * (us[k][1:4] - xs[k][10:13]) / lag
            residuals += [
                math.sqrt(w.thrust) * (us[k][0] - ref[14, k]) / hover,
                math.sqrt(w.torque) * torque / torque_max,
            ]
        return residuals

    def _gauss_newton_terms(self) -> None:
        """The QP's terms at an iterate (Gauss-Newton Hessian ``Jr' Jr``), their
        sparsities, and the cost."""
        ca, z, par, r = self.ca, self.z, self.par, self.residual
        jr = ca.jacobian(r, z)
        jg = ca.jacobian(self.g, z)
        hessian = ca.mtimes(jr.T, jr)
        gradient = ca.mtimes(jr.T, r)
        self.qp_terms = ca.Function("qp_terms", [z, par], [hessian, gradient, jg, self.g])
        self.hessian_sparsity = hessian.sparsity()
        self.jacobian_sparsity = jg.sparsity()
        self.cost = ca.Function("cost", [z, par], [0.5 * ca.dot(r, r)])

    def parameters(self, x0: Vec, d_hat: Vec, ref: Vec) -> Vec:
        """``ref`` (N+1, 15): per node position, velocity, nominal acceleration, jerk, yaw,
        yaw rate, thrust (N)."""
        return np.concatenate([x0, d_hat, np.asarray(ref, dtype=float).reshape(-1)])

    def bounds(
        self, thrust_min_n: float, thrust_max_n: float, rotation_max: Vec
    ) -> tuple[Vec, Vec]:
        """Bounds on ``z``: the states free, the inputs boxed (the rotation inputs,
        torques or commanded rates, within +-``rotation_max`` per axis)."""
        lower = np.full(self.n_z, -np.inf)
        upper = np.full(self.n_z, np.inf)
        for k in range(self.n):
            base = k * (NS + NU) + NS
            lower[base], upper[base] = thrust_min_n, thrust_max_n
            lower[base + 1 : base + 4], upper[base + 1 : base + 4] = -rotation_max, rotation_max
        return lower, upper

    def split(self, z: Vec) -> tuple[Vec, Vec]:
        """States (N+1, 13) and inputs (N, 4) of ``z``."""
        body = np.asarray(z[: self.n * (NS + NU)]).reshape(self.n, NS + NU)
        states = np.vstack([body[:, :NX], np.asarray(z[-NS:-1]).reshape(1, NX)])
        return states, body[:, NS:].copy()

    def join(self, states: Vec, inputs: Vec) -> Vec:
        """``z`` of states (N+1, 13) and inputs (N, 4), each node's thrust slot that of
        its interval (the constraints' values: the QP of such a ``z`` is the unlifted one's)."""
        thrust = np.concatenate([inputs[:1, 0], inputs[:, 0]])[:, None]
        nodes = np.hstack([states, thrust])
        body = np.hstack([nodes[:-1], inputs]).reshape(-1)
        return np.concatenate([body, nodes[-1]])

    def initial_guess(self, x0: Vec, thrust_n: float) -> Vec:
        """Every node at ``x0``, every input ``thrust_n`` without torque: a cold start."""
        inputs = np.tile(np.array([thrust_n, 0.0, 0.0, 0.0]), (self.n, 1))
        return self.join(np.tile(x0, (self.n + 1, 1)), inputs)

    def shifted(self, z: Vec, by_s: float) -> Vec:
        """The plan ``z`` started ``by_s`` later: nodes interpolated along it (the last
        held), inputs of the interval each new node falls in, quaternions renormalised."""
        states, inputs = self.split(z)
        dt, n = self.problem.sample_time_s, self.n
        when = np.arange(n + 1) * dt + by_s
        knots = np.arange(n + 1) * dt
        moved = np.column_stack([np.interp(when, knots, states[:, i]) for i in range(NX)])
        quat = moved[:, 6:10]
        moved[:, 6:10] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
        index = np.minimum((when[:-1] / dt + 1e-9).astype(int), n - 1)
        return self.join(moved, inputs[index])

    def first_torque(self, z: Vec) -> Vec:
        """The torque (3,) of the plan's first input: the input itself, or through an inner
        loop the torque its rate command asks of the rotors, ``J w' + w x J w``."""
        states, inputs = self.split(z)
        lag = self.problem.inner_loop_lag_s
        if lag <= 0.0:
            return inputs[0, 1:].copy()
        inertia = np.asarray(self.model.inertia_kg_m2, dtype=float)
        w = states[0, 10:13]
        return inertia * (inputs[0, 1:] - w) / lag + np.cross(w, inertia * w)

    def ahead(self, z: Vec, d_hat: Vec, lead_s: float) -> Vec:
        """The plan's state ``lead_s`` after its first node (13,)."""
        states, inputs = self.split(z)
        dt = self.problem.sample_time_s
        k = min(int(lead_s / dt + 1e-9), self.n - 1)
        rest = lead_s - k * dt
        if rest <= 0.0:
            return states[k].copy()
        return np.asarray(self.propagate(states[k], inputs[k], d_hat, rest)).reshape(-1)


class RtiSolver:
    """One SQP step per call: the QP of the Gauss-Newton model at ``z``, full step."""

    def __init__(
        self,
        ocp: RigidBodyOcp,
        qp_solver: str = "osqp",
        eps: float = 1e-4,
        time_limit_s: float | None = None,
        terms: Any = None,
    ) -> None:
        """``time_limit_s``: a step that took longer is refused ("time_budget"): a QP of
        CasADi's cannot be stopped on the way. ``terms``: ``ocp.qp_terms`` (default) or
        its compiled copy (:mod:`offboard.nmpc_compile`)."""
        ca = ocp.ca
        self.ocp = ocp
        self.terms = ocp.qp_terms if terms is None else terms
        self.time_limit_s = time_limit_s
        if not ca.has_conic(qp_solver):
            raise InvalidValue(
                "controller.nmpc.qp_solver",
                qp_solver,
                f"a QP plugin of this CasADi ({ca.__version__})",
            )
        options: dict[str, Any] = {"error_on_fail": False}
        if qp_solver == "qrqp":
            options.update({"print_iter": False, "print_header": False, "print_info": False})
        elif qp_solver == "hpipm":
            # "robust": the only mode that converged on every QP of No.1's start (its free
            # states are boxed at +-1e8 by the interface, which slows the faster modes)
            tolerance = {key: 1e-6 for key in ("res_g_max", "res_b_max", "res_d_max", "res_m_max")}
            options["hpipm"] = {"mode": "robust", "iter_max": 50, **tolerance}
        else:
            options["osqp"] = {"verbose": False, "eps_abs": eps, "eps_rel": eps, "polish": False}
        self.qp = ca.conic(
            "rti",
            qp_solver,
            {"h": ocp.hessian_sparsity, "a": ocp.jacobian_sparsity},
            options,
        )

    def solve(self, z: Vec, par: Vec, lower: Vec, upper: Vec) -> NmpcResult:
        """Status "solved"; "relaxed" when the QP could not keep the tilt bound and was
        solved again without it; "failed"; "time_budget"."""
        start = time.perf_counter()
        ocp = self.ocp
        hessian, gradient, jac, g = self.terms(z, par)
        g = np.asarray(g).reshape(-1)
        status = "solved"
        step = self._step(hessian, gradient, jac, ocp.lbg - g, ocp.ubg - g, lower - z, upper - z)
        if step is None:
            # The tilt bound cannot be met from here (over MAVLink the autopilot's attitude
            # loop turns the vehicle faster than the plan's torque bound could stop): keep
            # the dynamics and input bounds, as the FL-MPC drops its state box (ChainMpc)
            status = "relaxed"
            lba = ocp.lbg_untilted - g
            step = self._step(hessian, gradient, jac, lba, ocp.ubg - g, lower - z, upper - z)
        if step is None:
            return NmpcResult(z, "failed", 1)
        limit = self.time_limit_s
        if limit is not None and time.perf_counter() - start > limit:
            return NmpcResult(z, "time_budget", 1)
        return NmpcResult(z + step, status, 1)

    def _step(self, h: Any, g: Any, a: Any, lba: Vec, uba: Vec, lbx: Vec, ubx: Vec) -> Vec | None:
        """The QP's solution, or None if the solver did not return one."""
        sol = self.qp(h=h, g=g, a=a, lba=lba, uba=uba, lbx=lbx, ubx=ubx, x0=np.zeros(self.ocp.n_z))
        step = np.asarray(sol["x"]).reshape(-1)
        if not self.qp.stats().get("success", False) or not np.isfinite(step).all():
            return None
        return step


class IpoptSolver:
    """The full nonlinear solve (exact Hessian), warm started from ``z``."""

    def __init__(
        self,
        ocp: RigidBodyOcp,
        max_iter: int = 100,
        tol: float = 1e-8,
        time_limit_s: float | None = None,
        jit: bool = False,
    ) -> None:
        """``time_limit_s``: IPOPT's own wall-time limit ("time_budget" when it stops);
        ``jit``: CasADi compiles IPOPT's functions as it builds the solver (no cache)."""
        ca = ocp.ca
        self.ocp = ocp
        nlp = {"x": ocp.z, "p": ocp.par, "f": 0.5 * ca.dot(ocp.residual, ocp.residual), "g": ocp.g}
        options: dict[str, Any] = {
            **(
                {"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O1"]}} if jit else {}
            ),
            "error_on_fail": False,
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.max_iter": max_iter,
            "ipopt.tol": tol,
        }
        if time_limit_s is not None:
            options["ipopt.max_wall_time"] = time_limit_s
        self.nlp = ca.nlpsol("nmpc", "ipopt", nlp, options)

    def solve(self, z: Vec, par: Vec, lower: Vec, upper: Vec) -> NmpcResult:
        """As :meth:`RtiSolver.solve`: "relaxed" when solved again without the tilt bound."""
        result = self._solve(z, par, lower, upper, self.ocp.lbg, "solved")
        if result.status == "failed":
            result = self._solve(z, par, lower, upper, self.ocp.lbg_untilted, "relaxed")
        return result

    def _solve(self, z: Vec, par: Vec, lower: Vec, upper: Vec, lbg: Vec, status: str) -> NmpcResult:
        sol = self.nlp(x0=z, p=par, lbx=lower, ubx=upper, lbg=lbg, ubg=self.ocp.ubg)
        stats = self.nlp.stats()
        new = np.asarray(sol["x"]).reshape(-1)
        iterations = int(stats.get("iter_count", 0))
        if stats.get("return_status") == "Maximum_WallTime_Exceeded":
            return NmpcResult(z, "time_budget", iterations)
        if not stats.get("success", False) or not np.isfinite(new).all():
            return NmpcResult(z, "failed", iterations)
        return NmpcResult(new, status, iterations)
