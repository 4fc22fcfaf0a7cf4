"""Settings of the control law (``controller`` in a mission file): the FL-MPC's
(``controller.mpc``), its disturbance observer's, and the law's own, with those of the
hover thrust estimate, the state filter, the estimate's noise detector and the nonlinear
MPC nested in them. Why each value: docs/controller-parameters.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from offboard.estimate_noise import EstimateNoiseParams
from offboard.hover_thrust import HoverThrustParams
from offboard.nmpc_params import NmpcParams
from offboard.state_filter import StateFilterParams
from offboard.validation import require

JERK_FEEDBACK = ("auto", "measured", "planned")


@dataclass(frozen=True)
class MpcParams:
    """MPC settings; see docs/controller-parameters.md for why each value."""

    sample_time_s: float = 0.05
    horizon_steps: int = 20
    weight_position: float = 400.0
    weight_velocity: float = 40.0
    weight_acceleration: float = 2.0
    weight_jerk: float = 0.05
    weight_yaw: float = 100.0
    weight_yaw_rate: float = 10.0
    weight_snap: float = 1e-3
    # with an autopilot's inner loop between the law and the rotors (attitude and rates
    # setpoints): its lag is known only roughly, and a plan that leans on snap asks it for
    # what it cannot do (None: weight_snap; docs/controller-parameters.md, "Per airframe")
    weight_snap_inner_loop: float | None = None
    # through a rate loop (rates setpoints; None: weight_snap_inner_loop): the vehicle's
    # rate loop is what its motors' and inertia's lag reach first, and nothing of the
    # attitude is held by the autopilot there ("Model mismatch")
    weight_snap_rates: float | None = None
    # the z chain's through an inner loop, once the hover thrust estimate has settled (None:
    # the x and y chains'): its thrust reaches the rotors without the autopilot's loop, but
    # a stiff z chain on a thrust scale 43 % off failed its QPs into the tracking guard
    weight_snap_vertical: float | None = None
    # every chain's (but a settled z chain's weight_snap_vertical) through an inner loop
    # while the estimate is measured noisy (offboard.estimate_noise; None: never): on the
    # paper airframe's slow loop the estimate's noise held the plan's snap on its bound,
    # bang-bang, into the tracking guard (No.3 / No.4, docs/results.md)
    weight_snap_noisy_estimate: float | None = None
    weight_yaw_acceleration: float = 1e-2
    snap_vertical_max_m_s4: float = 1000.0
    torque_fraction_for_snap: float = 0.25  # share of the roll/pitch torque the plan may use
    thrust_min_hover_fraction: float = 0.8  # planned thrust stays above this share of hover
    yaw_acceleration_max_rad_s2: float = 20.0
    tilt_max_deg: float = 45.0
    thrust_headroom: float = 0.85  # fraction of max thrust the plan may use (torque margin)
    # The reference position is pulled to within this distance of the vehicle, per axis, so
    # a far waypoint asks for a feasible approach instead of a plan the bounds would chop.
    max_position_error_m: float = 1.0
    # the same through an autopilot's attitude or rate loop (attitude and rates setpoints):
    # a far waypoint's approach rides the snap bound, and through the loop's lag a plan
    # that does so for longer grew into an oscillation on a noisy estimate (No.1's 14 m
    # steps, docs/results.md)
    max_position_error_inner_loop_m: float = 0.7
    solver_time_limit_s: float = 2e-3  # per chain, in a real-time flight only (wall_clock)
    fast_path: bool = True

    def _validate(self) -> None:
        require(self.sample_time_s > 0, "sample_time_s", self.sample_time_s, "a positive number")
        require(self.horizon_steps >= 2, "horizon_steps", self.horizon_steps, "an integer >= 2")
        require(0 < self.tilt_max_deg < 80, "tilt_max_deg", self.tilt_max_deg, "0 < tilt < 80")
        require(0 < self.thrust_headroom <= 1, "thrust_headroom", self.thrust_headroom, "in (0, 1]")
        fraction = self.thrust_min_hover_fraction
        require(0 < fraction < 1, "thrust_min_hover_fraction", fraction, "0 < fraction < 1")
        require(
            0 < self.torque_fraction_for_snap <= 1,
            "torque_fraction_for_snap",
            self.torque_fraction_for_snap,
            "in (0, 1]",
        )
        for name in (
            "max_position_error_m",
            "max_position_error_inner_loop_m",
            "weight_position",
            "weight_velocity",
            "weight_snap",
            "weight_yaw",
            "weight_yaw_acceleration",
        ):
            value = getattr(self, name)
            require(value > 0, name, value, "a positive number")
        for name in (
            "weight_snap_inner_loop",
            "weight_snap_rates",
            "weight_snap_vertical",
            "weight_snap_noisy_estimate",
        ):
            value = getattr(self, name)
            require(value is None or value > 0, name, value, "a positive number or null")


@dataclass(frozen=True)
class ObserverParams:
    enabled: bool = True
    bandwidth_rad_s: float = 2.0

    def _validate(self) -> None:
        # above ~100 rad/s the estimate follows sensor noise, not the wind
        require(
            0 < self.bandwidth_rad_s <= 100,
            "bandwidth_rad_s",
            self.bandwidth_rad_s,
            "0 < bandwidth <= 100 rad/s",
        )


@dataclass(frozen=True)
class ControllerParams:
    rate_hz: float = 100.0
    mpc: MpcParams = field(default_factory=MpcParams)
    observer: ObserverParams = field(default_factory=ObserverParams)
    # the vehicle's hover thrust, which normalises thrust setpoints (offboard.hover_thrust)
    hover_thrust: HoverThrustParams = field(default_factory=HoverThrustParams)
    # what the law trusts of an estimated state's velocity (offboard.state_filter)
    state_filter: StateFilterParams = field(default_factory=StateFilterParams)
    # when the estimate counts as noisy (offboard.estimate_noise; mpc.weight_snap_noisy_estimate)
    estimate_noise: EstimateNoiseParams = field(default_factory=EstimateNoiseParams)
    # the nonlinear MPC's own settings (--controller nmpc; docs/nmpc.md)
    nmpc: NmpcParams = field(default_factory=NmpcParams)
    tilt_guard_deg: float = 75.0  # beyond it the inverse is refused (hover-hold law)
    # Where the x and y chains' jerk comes from: "measured" (the body rates), "planned"
    # (the controller's own plan, propagated), or "auto": planned when an autopilot's
    # attitude or rate loop sits between the law and the rotors, measured in torque mode.
    jerk_feedback: str = "auto"
    # Send the thrust the motors' time constant ahead (model.motor_time_constant_s), as
    # ``xi1 + tau xi2``: through a first-order lag that gives the rotors the law's own
    # thrust ``xi1``, which its rate ``xi2`` (the dynamic extension's state) makes exact.
    motor_lead: bool = True

    def _validate(self) -> None:
        require(1 <= self.rate_hz <= 1000, "rate_hz", self.rate_hz, "1 to 1000 Hz")
        require(
            self.jerk_feedback in JERK_FEEDBACK,
            "jerk_feedback",
            self.jerk_feedback,
            " or ".join(JERK_FEEDBACK),
        )
        require(
            0 < self.tilt_guard_deg < 89, "tilt_guard_deg", self.tilt_guard_deg, "0 < guard < 89"
        )
