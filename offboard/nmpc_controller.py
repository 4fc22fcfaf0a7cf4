"""The nonlinear MPC as a control law beside the FL-MPC (``--controller nmpc``).

``NmpcController.update(state)`` is one control step: the disturbance estimate (the
FL-MPC's observer, fed with the thrust sent), the reference over the horizon, one
solve (:mod:`offboard.nmpc`: RTI or IPOPT), and the first input of the plan as thrust and
torques, with the plan's attitude and rates ``lead_s`` ahead for an attitude or rate
setpoint. Faults and fallbacks are the FL-MPC's: a failed or late solve flies the
previous plan, shifted (counted as ``qp_failed`` / ``qp_time_budget``); a non-finite
state or output, or a tilt beyond the guard, the hover-hold law.
"""

from __future__ import annotations

import math
import time

import numpy as np
from numpy.typing import NDArray

from offboard.controller import ControlOutput, ObservedLaw
from offboard.controller_params import ControllerParams
from offboard.faults import Fault
from offboard.linearization import SingularLinearization, linearize
from offboard.model import VehicleModel
from offboard.nmpc import (
    NX,
    IpoptSolver,
    NmpcProblem,
    NmpcWeights,
    RigidBodyOcp,
    RtiSolver,
)
from offboard.nmpc_compile import compiled, default_cache_dir
from offboard.nmpc_params import NmpcParams
from offboard.reference import Trajectory
from offboard.rotations import quat_to_rotmat
from offboard.state import VehicleState

Vec = NDArray[np.float64]
# share of the control period a real-time solve may take when the mission sets no limit
DEFAULT_PERIOD_SHARE = 0.8


class NmpcPlanner:
    """The problem and its solver for ``model`` and ``params``: CasADi takes about a second
    to build them (more on a loaded computer), so a flight builds them before it enters
    offboard, where the vehicle's offboard-loss failsafe would not wait (PX4: 0.5 s).
    ``wall_clock``: the solve is limited to ``nmpc.solver_time_limit_s`` (real time).
    ``lead_s``: the setpoint's lead (``offboard.setpoints.lead_time_s``): one control period
    plus the time constant of the autopilot's loop between, which the plan then models
    (0: torques, no loop between)."""

    def __init__(
        self, model: VehicleModel, params: ControllerParams, wall_clock: bool, lead_s: float = 0.0
    ) -> None:
        mp, nm = params.mpc, params.nmpc
        self.wall_clock, self.lead_s = wall_clock, lead_s
        self.sample_time_s = mp.sample_time_s if nm.sample_time_s is None else nm.sample_time_s
        self.horizon_steps = mp.horizon_steps if nm.horizon_steps is None else nm.horizon_steps
        self.inner_loop_lag_s = max(lead_s - 1.0 / params.rate_hz, 0.0)
        problem = NmpcProblem(
            self.sample_time_s, self.horizon_steps, _weights(params), math.radians(mp.tilt_max_deg),
            nm.rk4_steps, self.inner_loop_lag_s,
        )  # fmt: skip
        self.ocp = RigidBodyOcp(model, problem)
        limit = nm.solver_time_limit_s
        self.time_limit_s = (
            (DEFAULT_PERIOD_SHARE / params.rate_hz if limit is None else limit)
            if wall_clock
            else None
        )
        self.solver = _solver(self.ocp, nm, self.time_limit_s)

    def rotation_bound(self, model: VehicleModel, nm: NmpcParams) -> Vec:
        """Per axis, the bound on the plan's rotation inputs: the commanded rates (rad/s)
        through an inner loop, else ``torque_fraction`` of the rotors' torque."""
        if self.inner_loop_lag_s > 0.0:
            return np.full(3, math.radians(nm.rate_max_deg_s))
        return nm.torque_fraction * np.asarray(model.torque_max_n_m, dtype=float)


def _weights(params: ControllerParams) -> NmpcWeights:
    """The FL-MPC's weights on the chain's states, the NMPC's own on its inputs and rates."""
    mp, nm = params.mpc, params.nmpc
    return NmpcWeights(
        position=mp.weight_position, velocity=mp.weight_velocity,
        acceleration=mp.weight_acceleration, jerk=mp.weight_jerk, yaw=mp.weight_yaw,
        yaw_rate=mp.weight_yaw_rate, rates=nm.weight_rates, thrust=nm.weight_thrust,
        torque=nm.weight_torque, terminal_factor=nm.terminal_factor,
    )  # fmt: skip


def _solver(
    ocp: RigidBodyOcp, nm: NmpcParams, time_limit_s: float | None
) -> RtiSolver | IpoptSolver:
    if nm.solver == "ipopt":
        return IpoptSolver(ocp, nm.ipopt_max_iter, nm.ipopt_tol, time_limit_s, jit=nm.jit)
    terms = compiled(ocp.ca, ocp.qp_terms, default_cache_dir()) if nm.jit else None
    return RtiSolver(ocp, nm.qp_solver, time_limit_s=time_limit_s, terms=terms)


class NmpcController(ObservedLaw):
    """Nonlinear MPC tracking ``trajectory`` (z-up world), one ``update`` per period.

    ``lead_s``: how far ahead of the step the attitude and rates of the setpoint are taken
    from the plan (``offboard.setpoints.lead_time_s``, as for the FL-MPC).
    ``wall_clock``: a real-time flight, where a solve is limited to
    ``nmpc.solver_time_limit_s``; in process and in lockstep nothing limits it, so that
    the result depends on the inputs only."""

    def __init__(
        self,
        model: VehicleModel,
        params: ControllerParams,
        trajectory: Trajectory,
        *,
        wall_clock: bool = False,
        lead_s: float = 0.0,
        planner: NmpcPlanner | None = None,
    ) -> None:
        """``planner``: the problem and solver built beforehand (:class:`NmpcPlanner`),
        used if it was built for the same ``wall_clock`` and ``lead_s``."""
        super().__init__(model, params, trajectory)
        if planner is None or (planner.wall_clock, planner.lead_s) != (wall_clock, lead_s):
            planner = NmpcPlanner(model, params, wall_clock, lead_s)
        self.ocp, self.solver, self.time_limit_s = planner.ocp, planner.solver, planner.time_limit_s
        self._rotation_max = planner.rotation_bound(model, params.nmpc)
        mp = params.mpc
        dt, steps = planner.sample_time_s, planner.horizon_steps
        self.lead_s = lead_s
        self._offsets = dt * np.arange(steps + 1, dtype=np.float64)
        # Thrust kept above a share of hover, as the FL-MPC's plan: below it the rotors have
        # little torque left
        self._thrust_min_n = max(
            model.thrust_min_n, mp.thrust_min_hover_fraction * model.hover_thrust_n
        )
        self._set_bounds()
        self.reset()

    def _set_bounds(self) -> None:
        upper = self.params.mpc.thrust_headroom * self.thrust_max_n
        self._lower, self._upper = self.ocp.bounds(self._thrust_min_n, upper, self._rotation_max)

    def set_hover_thrust(self, hover_norm: float) -> None:
        """The vehicle's normalised hover thrust: its thrust range becomes ``m g / hover``
        (the law's units stay the file's, hover is ``m g``)."""
        thrust_max = self.model.hover_thrust_n / hover_norm
        headroom = self.params.mpc.thrust_headroom
        if thrust_max == self.thrust_max_n or headroom * thrust_max <= self._thrust_min_n:
            return  # unchanged, or a vehicle that cannot hover: keep the last range
        self.thrust_max_n = thrust_max
        self._set_bounds()

    def reset(self, thrust_n: float | None = None) -> None:
        """Forget the plan; the next step starts cold from ``thrust_n`` (default hover)."""
        self._plan: tuple[float, Vec] | None = None  # (step time, decision vector)
        self._thrust_n = self.model.hover_thrust_n if thrust_n is None else thrust_n
        self._thrust_history.clear()
        if self.observer is not None:
            self.observer.reset()

    def resume(self, state: VehicleState) -> None:
        """Take over again after the failsafe flew the vehicle: the plan is stale, the
        disturbance estimate stays (the observer's last sample goes)."""
        d_hat = self.d_hat
        self.reset()
        if self.observer is not None:
            self.observer.reset(d_hat)

    def _thrust_now(self) -> float:
        return self._thrust_n

    def _on_hold(self, thrust_n: float) -> None:
        self._thrust_n = thrust_n
        self._plan = None

    def _references(self, state: VehicleState, t: float, d_hat: Vec) -> tuple[Vec, Vec, Vec]:
        """Per node (N+1, 15) position, velocity, nominal acceleration, jerk, yaw, yaw rate,
        thrust; the reference's
        position at ``t`` as given, and the 14-vector of it in the FL-MPC's coordinates."""
        ref = self.trajectory.evaluate(np.float64(t) + self._offsets)
        pd, yd = ref.pos_derivs_m, ref.yaw_derivs
        model = self.model
        pos = pd[:, 0].copy()
        # Far from the reference, shift it (whole horizon alike) to within reach (FL-MPC).
        reach = self.params.mpc.max_position_error_m
        offset = pos[0] - state.pos_m
        pos += np.clip(offset, -reach, reach) - offset
        # Offset-free, as the FL-MPC's: the nominal acceleration makes up for the disturbance
        # and the drag; the thrust that flies it against gravity is the reference thrust
        acc = pd[:, 2] - d_hat + model.drag_per_mass_1_s * pd[:, 1]
        holding = acc.copy()
        holding[:, 2] += model.gravity_m_s2
        thrust = model.mass_kg * np.linalg.norm(holding, axis=1)
        nodes = np.column_stack([pos, pd[:, 1], acc, pd[:, 3], yd[:, 0], yd[:, 1], thrust])
        flat = np.concatenate(
            [[*pd[0, 0:2, i], acc[0, i], pd[0, 3, i]] for i in range(3)] + [yd[0, 0:2]]
        )
        return nodes, pd[0, 0].copy(), flat

    def _control(self, state: VehicleState, measured: VehicleState | None) -> ControlOutput:
        t = state.t_s
        if not state.is_finite():
            return self._hover_hold(t, None, Fault.NONFINITE_STATE)
        rot = quat_to_rotmat(state.q_wxyz)
        if rot[2, 2] < self._min_cos_tilt:  # the guard of the FL-MPC's inverse, alike
            return self._hover_hold(t, state, Fault.TILT_LIMIT)
        d_hat = self._observe(state, rot, measured)
        nodes, ref_pos, reference_W = self._references(state, t, d_hat)
        q = state.q_wxyz / np.linalg.norm(state.q_wxyz)
        x0 = np.concatenate([state.pos_m, state.vel_m_s, q, state.rates_rad_s])
        if self._plan is None:
            guess = self.ocp.initial_guess(x0, float(nodes[0, 14]))
        else:
            t_last, z_last = self._plan
            guess = self.ocp.shifted(z_last, max(t - t_last, 0.0))
        par = self.ocp.parameters(x0, d_hat, nodes)
        start = time.perf_counter()
        result = self.solver.solve(guess, par, self._lower, self._upper)
        solve_time = time.perf_counter() - start
        fault = self._solver_fault(result.status)
        # the previous plan, shifted (a cold hover plan before any), when the solve failed
        z = result.z if fault is None else guess
        _, inputs = self.ocp.split(z)
        thrust = float(inputs[0, 0])
        torque = self.ocp.first_torque(z)
        ahead = self.ocp.ahead(z, d_hat, self.lead_s)
        if not (math.isfinite(thrust) and np.isfinite(torque).all() and np.isfinite(ahead).all()):
            return self._hover_hold(t, state, Fault.NONFINITE_OUTPUT)
        thrust = min(max(thrust, 0.0), self.thrust_max_n)
        self._plan = (t, z)
        self._thrust_n = thrust
        q_ahead = ahead[6:10] / np.linalg.norm(ahead[6:10])
        return ControlOutput(
            t_s=t, thrust_n=thrust, torque_n_m=torque, V=np.full(4, np.nan),
            W=self._flat_state(state, rot, thrust, float(nodes[0, 12])), reference_W=reference_W,
            ref_pos_m=ref_pos, d_hat=d_hat.copy(), xi1_n=thrust, xi2_n_s=0.0,
            mpc_status=result.status, used_solver=True, solve_time_s=solve_time, fault=fault,
            attitude_ahead=(q_ahead, ahead[NX - 3 :].copy()),
        )  # fmt: skip

    def _flat_state(self, state: VehicleState, rot: Vec, thrust_n: float, yaw_ref: float) -> Vec:
        """The state in the FL-MPC's coordinates W (14,) with this step's thrust, constant
        over the period: the acceleration a pilot extrapolates a delayed sample with."""
        try:
            lin = linearize(state.pos_m, state.vel_m_s, rot, state.rates_rad_s, thrust_n, 0.0,
                            self.model, yaw_near_rad=yaw_ref, min_cos_tilt=self._min_cos_tilt)  # fmt: skip
        except SingularLinearization:
            return np.full(14, np.nan)
        return lin.W
