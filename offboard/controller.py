"""The FL-MPC: state -> feedback linearization -> MPC -> inverse -> thrust and torques.

``FLMPCController.update(state)`` is the whole control step; it never blocks, never
raises on bad input (it records a :class:`~offboard.faults.Fault` and applies a defined
fallback), and holds the dynamic-extension states ``xi1 = U1``, ``xi2 = dU1/dt``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from offboard.controller_params import ControllerParams
from offboard.faults import Fault, FaultCounter
from offboard.flmpc_planners import FlmpcPlanners
from offboard.linearization import (
    SingularLinearization,
    inverse,
    linearize,
    thrust_acceleration_floats,
)
from offboard.model import VehicleModel
from offboard.mpc import MpcBounds
from offboard.observer import DisturbanceObserver
from offboard.reference import FlatReference, Trajectory
from offboard.rotations import quat_to_rotmat
from offboard.state import VehicleState

Vec = NDArray[np.float64]


# a solve that fails, or runs out of its wall-clock budget: the shifted previous plan flies
SOLVER_FAULTS = {"failed": Fault.QP_FAILED, "time_budget": Fault.QP_TIME_BUDGET}
# Steps further apart than this (a stall, lost telemetry) do not take the integrators on
# along the last step's ramp: the vehicle holds the last setpoint meanwhile.
MAX_CATCH_UP_PERIODS = 3.0
THRUST_HISTORY_S = (
    0.5  # the oldest sample stepped on: older telemetry counts as a lost link (0.5 s)
)
# Tilt makes the horizontal jerk, and the autopilot turns the vehicle: those are the
# planned ones. Vertical jerk is the law's own thrust rate (xi2): measured is exact.
PLANNED_JERK = [3, 7]


def horizon_offsets_s(params: ControllerParams) -> Vec:
    """The times of a step's horizon, from the step (0) to its last sample."""
    mp = params.mpc
    return mp.sample_time_s * np.arange(mp.horizon_steps + 1, dtype=np.float64)


class SentThrust:
    """The thrust sent, a step at a time, and what the rotors made of it: a first-order
    lag of ``lag_s`` (the motors') behind each value, held until the next step. What the
    vehicle flew when a (delayed) sample was measured is the rotors' thrust at its time,
    not the value last sent: through a lag the two differ by ``lag_s`` times the thrust
    rate, which an observer would otherwise read as disturbance and feed back."""

    def __init__(self, lag_s: float, keep: int) -> None:
        self.lag_s = lag_s
        # (step time, value sent, the rotors' value at the step time)
        self._steps: deque[tuple[float, float, float]] = deque(maxlen=keep)

    def __bool__(self) -> bool:
        return bool(self._steps)

    def clear(self) -> None:
        self._steps.clear()

    def append(self, t_s: float, value: float) -> None:
        """``value`` sent at ``t_s`` (after the last step's; the rotors start at the first)."""
        rotors = self.at(t_s, value) if self._steps else value
        self._steps.append((t_s, value, rotors))

    def at(self, t_s: float, default: float) -> float:
        """The rotors' value at ``t_s``: the lag from the last step before it (the oldest
        kept if none is before it; ``default`` if nothing was sent)."""
        for step in reversed(self._steps):
            if step[0] < t_s:
                break
        else:
            return self._steps[0][2] if self._steps else default
        step_t, sent, rotors = step
        if self.lag_s <= 0.0:
            return sent
        return sent + (rotors - sent) * math.exp(-(t_s - step_t) / self.lag_s)


@dataclass(frozen=True)
class ControlOutput:
    """One control step's result. Thrust and torques are to be applied over the next
    control period; ``thrust_n`` is the period's mean of the thrust profile."""

    t_s: float
    thrust_n: float
    torque_n_m: Vec  # body FLU
    V: Vec  # (4,) linear input applied
    W: Vec  # (14,) linear state (NaN on a fault before linearization)
    reference_W: Vec  # (14,) reference at this instant (acceleration shifted by -d_hat)
    ref_pos_m: Vec  # (3,) the trajectory's position at this instant, as given
    d_hat: Vec  # (3,) disturbance estimate, m/s^2
    xi1_n: float
    xi2_n_s: float
    mpc_status: str
    used_solver: bool
    solve_time_s: float
    fault: Fault | None
    # (q_wxyz body FLU -> ENU, body rates FLU) that the law's own plan predicts at the
    # setpoint's lead (the NMPC's); None: from W and V by flatness (offboard.setpoints)
    attitude_ahead: tuple[Vec, Vec] | None = None


class ObservedLaw:
    """What a law around a model of the rigid body shares (the FL-MPC's and the NMPC's):
    the disturbance observer fed with the thrust sent, the fault counter, the hover-hold
    fallback and the one ``update`` verb. A subclass sets ``_control`` and ``_on_hold``."""

    def __init__(
        self, model: VehicleModel, params: ControllerParams, trajectory: Trajectory
    ) -> None:
        self.model = model
        self.params = params
        self.trajectory = trajectory
        self.period_s = 1.0 / params.rate_hz
        # The collective thrust the rotors can give: the file's, until the vehicle's hover
        # thrust says otherwise (set_hover_thrust)
        self.thrust_max_n = model.thrust_max_n
        self.observer = (
            DisturbanceObserver(params.observer.bandwidth_rad_s)
            if params.observer.enabled
            else None
        )
        # what the vehicle flew when a (delayed) sample was measured
        self._thrust_history = SentThrust(
            model.motor_time_constant_s, round(THRUST_HISTORY_S * params.rate_hz) + 2
        )
        self._min_cos_tilt = math.cos(math.radians(params.tilt_guard_deg))
        self._xi_min = 0.05 * model.hover_thrust_n
        self.faults = FaultCounter()
        self.observing = True  # whether the observer takes in the samples (set_observing)

    def set_observing(self, on: bool) -> None:
        """Off: steps keep the disturbance estimate as it is (the vehicle may be flying
        something else than this law). Back on, the observer starts from the next sample:
        it would difference across the pause."""
        if on and not self.observing and self.observer is not None:
            self.observer.reset(self.observer.d_hat)
        self.observing = on

    @property
    def d_hat(self) -> Vec:
        return self.observer.d_hat.copy() if self.observer is not None else np.zeros(3)

    def update(self, state: VehicleState, measured: VehicleState | None = None) -> ControlOutput:
        """One control step at ``state.t_s`` (s since the trajectory's start). ``measured``:
        the sample ``state`` was predicted from (over the link's latency), which is what
        the observer takes in: differencing its own predictions would read the law's
        acceleration back as disturbance, and a sample stepped on twice adds nothing."""
        out = self._control(state, measured)
        if math.isfinite(out.t_s) and math.isfinite(out.thrust_n):
            self._thrust_history.append(out.t_s, out.thrust_n)
        return out

    def set_hover_thrust(self, hover_norm: float) -> None:
        """The vehicle's normalised hover thrust: the law's thrust range follows it."""
        raise NotImplementedError

    def set_hover_settled(self, settled: bool) -> None:
        """Whether that hover thrust is known (its estimate settled): until it is, the law
        flies nothing that leans on the thrust scale (none of it by default)."""

    def set_estimate_noisy(self, noisy: bool) -> None:
        """Whether the state is an estimate measured noisy (``offboard.estimate_noise``):
        a law may then trade gain for margin (none by default)."""

    def resume(self, state: VehicleState) -> None:
        """Take over again after something else flew the vehicle."""
        raise NotImplementedError

    def _control(self, state: VehicleState, measured: VehicleState | None) -> ControlOutput:
        raise NotImplementedError

    def _on_hold(self, thrust_n: float) -> None:
        """The hover-hold law flies ``thrust_n``: the law's own states follow it."""
        raise NotImplementedError

    def _solver_fault(self, status: str) -> Fault | None:
        """The fault of a solve that did not succeed ("failed", "time_budget"), counted."""
        fault = SOLVER_FAULTS.get(status)
        if fault is not None:
            self.faults.record(fault)
        return fault

    def _observe(self, state: VehicleState, rot: Vec, measured: VehicleState | None) -> Vec:
        """The disturbance estimate after this step's sample (held while not observing)."""
        if self.observer is None or not self.observing:
            return self.d_hat
        # The acceleration the vehicle had when the sample was measured: its attitude
        # then, and the thrust sent to it before then. The law's own thrust state, or
        # the state predicted over the sample's age, lead the measured velocity; the
        # observer would read that lead as disturbance, in a loop that 40 ms of
        # delay each way made unstable (docs/controller-parameters.md).
        if measured is None or measured is state or not measured.is_finite():
            sample, sample_rot = state, rot
        else:
            sample, sample_rot = measured, quat_to_rotmat(measured.q_wxyz)
        acc = thrust_acceleration_floats(
            sample_rot.tolist(), self._thrust_before(sample.t_s), self.model
        )
        drag = self.model.drag_per_mass_1_s
        vel = sample.vel_m_s.tolist()
        d_hat = self.observer.update(
            sample.t_s, vel, [a - drag * v for a, v in zip(acc, vel, strict=True)]
        )
        if not all(math.isfinite(d) for d in d_hat.tolist()):
            # never let one bad sample poison later steps
            self.observer.reset()
            d_hat = self.observer.d_hat
        return d_hat

    def _thrust_before(self, t_s: float) -> float:
        """The rotors' thrust at ``t_s`` (hover before the first step)."""
        return self._thrust_history.at(t_s, self._thrust_now())

    def _thrust_now(self) -> float:
        return self.model.hover_thrust_n

    def _hover_hold(self, t: float, state: VehicleState | None, fault: Fault) -> ControlOutput:
        """Fallback law: level the vehicle and hold hover thrust; stop the thrust ramp."""
        self.faults.record(fault)
        torque = np.zeros(3)
        thrust = self.model.hover_thrust_n
        if state is not None and state.is_finite():
            rot = quat_to_rotmat(state.q_wxyz)
            z_body = rot[:, 2]
            # Rotation axis taking the body z axis to world up, in body coordinates.
            error_body = rot.T @ np.cross(z_body, [0.0, 0.0, 1.0])
            inertia = np.asarray(self.model.inertia_kg_m2)
            torque = inertia * (16.0 * error_body - 8.0 * np.asarray(state.rates_rad_s))
            torque[2] = -inertia[2] * 8.0 * float(state.rates_rad_s[2])
            thrust = min(self.model.hover_thrust_n / max(float(z_body[2]), 0.5), self.thrust_max_n)
        self._on_hold(thrust)
        nan_w = np.full(14, np.nan)
        return ControlOutput(
            t_s=t, thrust_n=thrust, torque_n_m=torque, V=np.zeros(4), W=nan_w, reference_W=nan_w,
            ref_pos_m=self.trajectory.evaluate(np.array([t])).pos_derivs_m[0, 0]
            if math.isfinite(t) else np.full(3, np.nan),
            d_hat=self.d_hat, xi1_n=thrust, xi2_n_s=0.0, mpc_status="skipped",
            used_solver=False, solve_time_s=0.0, fault=fault,
        )  # fmt: skip


class FLMPCController(ObservedLaw):
    """FL-MPC tracking ``trajectory`` (z-up world), one ``update`` per control period.

    ``inner_loop``: the output goes to an autopilot's attitude or rate loop (attitude and
    rates setpoints), not to the rotors. That loop, not the law, then decides the body
    rates, so the horizontal jerk they imply is not the chain's state: with
    ``jerk_feedback`` "auto" the x and y chains take the plan's own jerk instead. Fed back through a delayed
    link, the measured jerk is a high-gain path that the plan keeps reacting to (the
    paper's helix in attitude mode, 20 +- 10 ms delay and 10 % loss each way: 1.1 m RMSE
    measured, 0.045 m planned; docs/controller-parameters.md)."""

    def __init__(
        self,
        model: VehicleModel,
        params: ControllerParams,
        trajectory: Trajectory,
        *,
        inner_loop: bool = False,
        rate_loop: bool = False,
        wall_clock: bool = False,
        planners: FlmpcPlanners | None = None,
    ) -> None:
        """``rate_loop``: that inner loop is the autopilot's rate loop (rates setpoints).
        ``wall_clock``: the step runs against real time (a real-time flight), and the
        solver stops at ``mpc.solver_time_limit_s``; otherwise (in process, lockstep) only
        OSQP's iteration limit bounds it, so that a result is a function of its inputs and
        never of the machine's load. ``planners``: built ahead for this law's model,
        parameters and setpoint path (``FlmpcPlanners``; a flight builds them before the
        switch), else built here; a law takes them over, they serve it alone."""
        super().__init__(model, params, trajectory)
        feedback = params.jerk_feedback
        self.planned_jerk = feedback == "planned" or (feedback == "auto" and inner_loop)
        self._motor_lead_s = model.motor_time_constant_s if params.motor_lead else 0.0
        mp = params.mpc
        # how far a shifted reference sits from the vehicle (_linear_reference)
        self._reach_m = (
            mp.max_position_error_inner_loop_m if inner_loop else mp.max_position_error_m
        )
        if planners is None:
            planners = FlmpcPlanners(model, params, inner_loop=inner_loop, rate_loop=rate_loop,
                                     wall_clock=wall_clock)  # fmt: skip
        elif (planners.model, planners.params, planners.inner_loop, planners.rate_loop,
              planners.wall_clock) != (model, params, inner_loop, rate_loop, wall_clock):  # fmt: skip
            raise ValueError("planners built for another model, parameters or setpoint path")
        self.planners = planners
        self._hover_settled = False
        self._estimate_noisy = False
        self.mpc = self.planners.by_state[False, False]
        self.horizon_offsets_s = horizon_offsets_s(params)
        self.reset()

    @property
    def bounds(self) -> MpcBounds:
        """The plan's bounds as built (the acceleration bounds then follow the hover thrust)."""
        return self.planners.bounds

    def set_hover_thrust(self, hover_norm: float) -> None:
        """The vehicle's normalised hover thrust (``offboard.hover_thrust``): the law keeps
        the file's units (hover is ``m g``), and its thrust range becomes the vehicle's,
        ``m g / hover``, with the plan's upper acceleration bound. Bounds stated against
        hover (``thrust_min_hover_fraction``) are the same in these units."""
        thrust_max = self.model.hover_thrust_n / hover_norm
        if thrust_max == self.thrust_max_n:
            return
        try:
            self.planners.set_thrust_max(thrust_max)
        except ValueError:  # beyond the headroom: the vehicle cannot hover, keep the last range
            return
        self.thrust_max_n = thrust_max

    def set_hover_settled(self, settled: bool) -> None:
        """The z chain's snap weight: ``weight_snap_vertical`` once the hover thrust is
        known, the x and y chains' until then. Its thrust reaches the rotors without the
        autopilot's loop and a lower weight takes the start's vertical transient faster,
        but from a hover thrust 43 % off (MPC_THR_HOVER 0.70 on sih-quadx, 0.49) it failed
        108 of 500 QPs and climbed into the tracking guard (docs/controller-parameters.md,
        "Model mismatch")."""
        self._hover_settled = settled
        self.mpc = self.planners.by_state[settled, self._estimate_noisy]

    def set_estimate_noisy(self, noisy: bool) -> None:
        """The chains' snap weight: ``weight_snap_noisy_estimate`` while the estimate is
        measured noisy (``offboard.estimate_noise``). Through the paper airframe's 0.31 s
        attitude loop the noise held the plan's snap on its bound, one sign for about a
        second, and the saturated chain grew into the tracking guard (docs/results.md,
        "No.3 / No.4 on a noisy estimate"); on a clean state the law keeps its gain."""
        self._estimate_noisy = noisy
        self.mpc = self.planners.by_state[self._hover_settled, noisy]

    def reset(self, xi1_n: float | None = None, xi2_n_s: float = 0.0) -> None:
        """Start from hover thrust (or ``xi1_n``), as the paper's runs do."""
        self.xi1 = self.model.hover_thrust_n if xi1_n is None else xi1_n
        self.xi2 = xi2_n_s
        self._next_jerk: Vec | None = None  # the plan's x, y jerk at the next step (planned_jerk)
        self._last_inputs: tuple[float, float, Vec] | None = (
            None  # (t, u1, x-y snap) of the last step
        )
        self._thrust_history.clear()
        if self.observer is not None:
            self.observer.reset()

    def resume(self, state: VehicleState) -> None:
        """Take over again after something else flew the vehicle (the failsafe, during a
        link loss). The thrust integrators and the planned jerk refer to this law's last
        commands: restart them from the thrust that holds the vehicle against the estimated
        disturbance. The estimate stays (the wind did not change with the link); only the
        observer's last sample goes, which the gap would difference against."""
        d_hat = self.d_hat
        vel = state.vel_m_s if np.isfinite(state.vel_m_s).all() else np.zeros(3)
        holding = (
            np.array([0.0, 0.0, self.model.gravity_m_s2])
            - d_hat
            + self.model.drag_per_mass_1_s * vel
        )
        thrust = self.model.mass_kg * float(np.linalg.norm(holding))
        self.reset(xi1_n=min(max(thrust, self._xi_min), self.thrust_max_n))
        if self.observer is not None:
            self.observer.reset(d_hat)

    def _control(self, state: VehicleState, measured: VehicleState | None) -> ControlOutput:
        t = state.t_s
        if not state.is_finite():
            return self._hover_hold(t, None, Fault.NONFINITE_STATE)
        self._catch_up(t)
        rot = quat_to_rotmat(state.q_wxyz)
        ref = self.trajectory.evaluate(np.float64(t) + self.horizon_offsets_s)
        pd, yd = ref.pos_derivs_m, ref.yaw_derivs
        try:
            lin = linearize(
                state.pos_m, state.vel_m_s, rot, state.rates_rad_s, self.xi1, self.xi2,
                self.model, yaw_near_rad=float(yd[0, 0]), min_cos_tilt=self._min_cos_tilt,
            )  # fmt: skip
        except SingularLinearization as exc:
            singular = Fault.TILT_LIMIT if exc.reason == "tilt_limit" else Fault.THRUST_LOW
            return self._hover_hold(t, state, singular)

        W = lin.W
        if not all(math.isfinite(w) for w in W.tolist()):
            return self._hover_hold(t, state, Fault.NONFINITE_OUTPUT)
        if self.planned_jerk and self._next_jerk is not None:
            W = W.copy()
            W[PLANNED_JERK] = self._next_jerk
        d_hat = self._observe(state, rot, measured)
        raw, reference_W = self._reference_data(ref, W, d_hat)
        solution = self.mpc.solve_mapped(raw)
        fault = self._solver_fault(solution.status)

        u1, torque = inverse(lin, solution.V, self.model)
        if not all(math.isfinite(v) for v in (u1, *torque.tolist())):
            return self._hover_hold(t, state, Fault.NONFINITE_OUTPUT)
        thrust = self._advance_thrust(u1)
        # constant snap over the period: exact
        jerk_x, jerk_y = W.item(PLANNED_JERK[0]), W.item(PLANNED_JERK[1])
        snap_x, snap_y = solution.V[:2].tolist()
        self._next_jerk = np.array(
            (jerk_x + snap_x * self.period_s, jerk_y + snap_y * self.period_s)
        )
        self._last_inputs = (t, u1, solution.V[:2])
        return ControlOutput(
            t_s=t, thrust_n=thrust, torque_n_m=torque, V=solution.V, W=W, reference_W=reference_W,
            ref_pos_m=pd[0, 0].copy(),
            d_hat=d_hat.copy(), xi1_n=self.xi1, xi2_n_s=self.xi2, mpc_status=solution.status,
            used_solver=solution.used_solver, solve_time_s=solution.solve_time_s, fault=fault,
        )  # fmt: skip

    def _reference_data(self, ref: FlatReference, W: Vec, d_hat: Vec) -> tuple[Vec, Vec]:
        """The MPC's ``raw`` vector ``[W (14), d_hat (3), flat reference ((p + 1) * 18),
        shift (3)]`` (its data vector is ``data_map @ raw``:
        :func:`offboard.flmpc_planners.reference_data_map`)
        and the reference's first row in ``W``'s coordinates. The shift moves the
        reference (whole horizon alike) to within reach when far from it."""
        n = ref.t_s.shape[0]
        flat = np.concatenate((ref.pos_derivs_m.reshape(n, 15), ref.yaw_derivs), axis=1)
        reach = self._reach_m
        w = W.tolist()
        shift = [
            min(max(o, -reach), reach) - o
            for o in (flat[0, 0] - w[0], flat[0, 1] - w[4], flat[0, 2] - w[8])
        ]
        raw = np.concatenate((W, d_hat, flat.reshape(-1), shift))
        return raw, self.planners.first_reference_map @ raw

    def _thrust_now(self) -> float:
        return self.xi1  # the law's own thrust before its first step

    def _catch_up(self, t_s: float) -> None:
        """Steps follow the samples, not a fixed clock (a 100 Hz stream from a 250 Hz
        autopilot tick comes 8 and 12 ms apart), and the last step took the integrators
        and the planned jerk one period on: take them on, or back, to ``t_s`` along that
        step's inputs instead. A fixed period per step left them a few ms off at every
        step, which halved the delay the loop stands (docs/controller-parameters.md)."""
        if self._last_inputs is None:
            return
        t_last, u1, snap = self._last_inputs
        extra = min(max(t_s - t_last, 0.0), MAX_CATCH_UP_PERIODS * self.period_s) - self.period_s
        if abs(extra) < 1e-9:  # lockstep: the step a period on, as planned
            return
        self.xi1 += self.xi2 * extra + 0.5 * u1 * extra * extra
        self.xi2 += u1 * extra
        self._clamp_thrust()
        if self._next_jerk is not None:
            self._next_jerk = self._next_jerk + snap * extra

    def _clamp_thrust(self) -> None:
        low, high = self._xi_min, self.thrust_max_n
        if not low <= self.xi1 <= high:
            # Saturated: stop the thrust ramp so it does not wind up beyond the range.
            self.xi1 = min(max(self.xi1, low), high)
            self.xi2 = 0.0

    def _advance_thrust(self, u1: float) -> float:
        """Integrate the two thrust integrators exactly over one period; returns the thrust
        to send: the period's mean (what a zero-order-hold actuator should get), led by the
        motors' time constant times the period's mean thrust rate (``motor_lead``)."""
        T = self.period_s
        mean = self.xi1 + self.xi2 * T / 2.0 + u1 * T * T / 6.0
        if self._motor_lead_s > 0.0:
            mean += self._motor_lead_s * (self.xi2 + u1 * T / 2.0)
        self.xi1 += self.xi2 * T + u1 * T * T / 2.0
        self.xi2 += u1 * T
        self._clamp_thrust()
        return min(max(mean, 0.0), self.thrust_max_n)

    def _on_hold(self, thrust_n: float) -> None:
        self.xi1 = thrust_n
        self.xi2 = 0.0
        self._next_jerk = None  # the next plan starts from the measured jerk
        self._last_inputs = None
