"""What flies the offboard phase: one ``step(state)`` per telemetry sample, returning the
setpoint to send.

- :class:`FlmpcPilot`: the FL-MPC law, its output turned into an attitude, rate or
  torque setpoint (:mod:`offboard.setpoints`);
- :class:`PositionTargetPilot`: the baseline a user would otherwise fly: the same
  reference sent as position, velocity and acceleration targets to the autopilot's own
  position controller (PX4's, or the SITL's PX4-style one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from offboard import frames
from offboard.controller import THRUST_HISTORY_S, ControlOutput, ObservedLaw, SentThrust
from offboard.estimate_noise import EstimateNoise
from offboard.hover_thrust import HoverThrustEstimator
from offboard.model import VehicleModel
from offboard.reference import HeldStart, Trajectory
from offboard.rotations import quat_multiply
from offboard.setpoints import (
    AttitudeSetpoint,
    PositionSetpoint,
    RatesSetpoint,
    Setpoint,
    SetpointMode,
    TorqueSetpoint,
    make_setpoint,
)
from offboard.state import VehicleState
from offboard.state_filter import VelocityFromPosition

Array = NDArray[np.float64]
MAX_PREDICTION_S = 0.2  # older telemetry is not extrapolated further (stale-link logic acts)


@dataclass(frozen=True)
class PilotStep:
    setpoint: Setpoint
    output: ControlOutput | None  # the FL-MPC's step; None for the baseline
    # the reference where the sample is: at its own time, not the step's (z-up world)
    ref_pos_m: Array
    hover_thrust: float = math.nan  # the vehicle's, normalised, that the setpoint assumed


class Pilot(Protocol):
    trajectory: Trajectory

    def step(self, state: VehicleState, age_s: float = 0.0) -> PilotStep:
        """The setpoint for a state measured ``age_s`` ago (link latency and waiting)."""
        ...

    def resume(self, state: VehicleState) -> None:
        """Commanding again after a stretch in which the vehicle flew without us."""
        ...

    def set_observing(self, on: bool) -> None:
        """Off: learn nothing from what the vehicle does (it may not be flying our
        setpoints); on by default."""
        ...


def predict_state(state: VehicleState, age_s: float, acc_m_s2: Array) -> VehicleState:
    """The state ``age_s`` later with constant acceleration (world) and body rates: what
    the vehicle is doing now, when its telemetry took ``age_s`` to be used."""
    if age_s <= 0.0:
        return state
    w = state.rates_rad_s
    angle = float(np.linalg.norm(w)) * age_s
    if angle > 1e-12:
        axis = w / np.linalg.norm(w)
        turn = np.concatenate([[math.cos(angle / 2.0)], math.sin(angle / 2.0) * axis])
        q = quat_multiply(state.q_wxyz, turn)
    else:
        q = state.q_wxyz
    return VehicleState(
        t_s=state.t_s + age_s,
        pos_m=state.pos_m + state.vel_m_s * age_s + 0.5 * acc_m_s2 * age_s * age_s,
        vel_m_s=state.vel_m_s + acc_m_s2 * age_s,
        q_wxyz=q,
        rates_rad_s=w,
    )


class FlmpcPilot:
    """The FL-MPC (or the NMPC, the same way) over MAVLink: the vehicle's hover thrust
    (estimated from each sample, or held: ``hover``) sets the law's thrust range and
    normalises its thrust setpoints."""

    def __init__(
        self,
        controller: ObservedLaw,
        model: VehicleModel,
        mode: SetpointMode,
        lead_s: float,
        hover: HoverThrustEstimator | None = None,
    ) -> None:
        self.controller = controller
        self.trajectory = controller.trajectory
        self.model = model
        self.mode = mode
        self.lead_s = lead_s
        self.hover = hover
        self._released = False  # the trajectory runs (its start no longer held)
        self._velocity = VelocityFromPosition(
            controller.params.state_filter.velocity_bandwidth_rad_s
        )
        # whether the estimate is noisy, measured only where the law would act on it
        self.noise = (
            EstimateNoise(controller.params.estimate_noise)
            if controller.params.mpc.weight_snap_noisy_estimate is not None
            else None
        )
        self._last_acc: Array | None = None
        # the normalised thrust sent, and through the motors' lag what the vehicle flew
        # when a sample was measured
        self._sent = SentThrust(
            model.motor_time_constant_s, round(THRUST_HISTORY_S * controller.params.rate_hz) + 2
        )
        if hover is not None:
            controller.set_hover_thrust(hover.hover)
            controller.set_hover_settled(hover.settled)

    @property
    def hover_thrust(self) -> float:
        return self.model.hover_thrust_normalized if self.hover is None else self.hover.hover

    def step(self, state: VehicleState, age_s: float = 0.0) -> PilotStep:
        if self.hover is not None and self.controller.observing and self._sent:
            # the vertical velocity as measured: the filter's own lag would read as thrust lag
            self.hover.update(state.t_s, float(state.vel_m_s[2]),
                              self._sent.at(state.t_s, self.hover_thrust) * _up_component(state.q_wxyz))  # fmt: skip
            self.controller.set_hover_thrust(self.hover.hover)
            self.controller.set_hover_settled(self.hover.settled)
        if self.noise is not None:
            # the state as published: the residual is the estimator's corrections
            self.controller.set_estimate_noisy(self.noise.update(state))
        state = self._velocity.filter(state)
        measured = state
        self._hold_start_until_settled(state.t_s + age_s)
        if age_s > 0.0 and self._last_acc is not None:
            state = predict_state(state, min(age_s, MAX_PREDICTION_S), self._last_acc)
        out = self.controller.update(state, measured)
        if np.isfinite(out.W).all():
            self._last_acc = out.W[[2, 6, 10]] + out.d_hat
        setpoint = make_setpoint(self.mode, out, state, self.model, self.lead_s, self.hover_thrust)
        if isinstance(
            setpoint, AttitudeSetpoint | RatesSetpoint | TorqueSetpoint
        ) and math.isfinite(out.t_s):
            self._sent.append(out.t_s, setpoint.thrust_norm)
        ref = out.ref_pos_m if state is measured else _reference_at(self.trajectory, measured)
        return PilotStep(setpoint, out, ref, self.hover_thrust)

    def _hold_start_until_settled(self, t_s: float) -> None:
        """A plan that climbs or turns on a thrust scale 15 % off flies it 15 % off: the
        trajectory (a ``HeldStart``) waits at its start until the hover thrust estimate has
        settled, or for ``max_settle_s`` at most; then it runs, from where it was."""
        trajectory = self.trajectory
        if self._released or self.hover is None or not isinstance(trajectory, HeldStart):
            return
        params = self.hover.params
        if self.hover.settled or params.source != "estimate" or t_s >= params.max_settle_s:
            self._released = True
            return
        trajectory.hold_s = max(trajectory.hold_s, t_s)

    def resume(self, state: VehicleState) -> None:
        self.controller.resume(state)
        self._last_acc = None  # the law's last acceleration was not what the vehicle did
        self._forget_thrust()

    def set_observing(self, on: bool) -> None:
        if on != self.controller.observing:
            self._forget_thrust()  # what was sent meanwhile was not what the vehicle flew
        self.controller.set_observing(on)

    def _forget_thrust(self) -> None:
        self._sent.clear()
        if self.hover is not None:
            self.hover.restart()


def _up_component(q_wxyz: Array) -> float:
    """World-up component of the body z axis of ``q_wxyz`` (FLU -> ENU): cos of the tilt."""
    _, x, y, _ = (float(c) for c in q_wxyz)
    return 1.0 - 2.0 * (x * x + y * y)


def _reference_at(trajectory: Trajectory, sample: VehicleState) -> Array:
    """The reference position at the sample's time: a sample ``age`` old compared with the
    reference now would count the reference's motion meanwhile as error."""
    return trajectory.evaluate(np.array([sample.t_s])).pos_derivs_m[0, 0]


class PositionTargetPilot:
    """The reference as SET_POSITION_TARGET_LOCAL_NED with position, velocity,
    acceleration (feed-forward), yaw and yaw rate."""

    def __init__(self, trajectory: Trajectory) -> None:
        self.trajectory = trajectory

    def step(self, state: VehicleState, age_s: float = 0.0) -> PilotStep:
        # The autopilot controls on its own, current estimate: the reference is for now.
        ref = self.trajectory.evaluate(np.array([state.t_s + age_s]))
        pos, vel, acc = ref.pos_derivs_m[0, 0], ref.pos_derivs_m[0, 1], ref.pos_derivs_m[0, 2]
        yaw, yaw_rate = float(ref.yaw_derivs[0, 0]), float(ref.yaw_derivs[0, 1])
        setpoint = PositionSetpoint(
            pos_ned_m=frames.enu_to_ned(pos),
            vel_ned_m_s=frames.enu_to_ned(vel),
            acc_ned_m_s2=frames.enu_to_ned(acc),
            yaw_ned_rad=frames.yaw_enu_to_ned(yaw),
            yaw_rate_ned_rad_s=-yaw_rate,  # ENU yaw turns counter-clockwise, NED clockwise
        )
        return PilotStep(
            setpoint, None, pos if age_s <= 0.0 else _reference_at(self.trajectory, state)
        )

    def resume(self, state: VehicleState) -> None:
        pass  # the autopilot's own controller holds all the state

    def set_observing(self, on: bool) -> None:
        pass
