"""Identification of the autopilot's inner loop: a first-order response with a dead time,
``y(t) = 1 - exp(-(t - delay) / tau)`` for ``t > delay``, fitted to measured steps.

The controller predicts with the time constants (docs/math.md, last section); `flmpc
identify` flies the steps (:class:`StepTestPilot`) and writes what this module fits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from offboard import frames
from offboard.model import VehicleModel
from offboard.pilots import PilotStep
from offboard.reference import Trajectory
from offboard.rotations import rotmat_from_euler_zyx, rotmat_to_quat
from offboard.setpoints import AttitudeSetpoint, RatesSetpoint
from offboard.state import VehicleState

Array = NDArray[np.float64]


@dataclass(frozen=True)
class FirstOrderFit:
    tau_s: float
    delay_s: float
    rms_residual: float  # of the normalised response


def fit_first_order(t_s: Array, response: Array) -> FirstOrderFit:
    """Least-squares ``tau`` and ``delay`` of a normalised step response (target 1) over a
    grid (1 ms in delay, 2.5 % steps in tau); robust and exact enough for a lag model."""
    best = FirstOrderFit(math.nan, math.nan, math.inf)
    for delay in np.arange(0.0, 0.15, 0.001):
        shifted = np.maximum(t_s - delay, 0.0)
        for tau in 0.01 * 1.025 ** np.arange(0, 180):
            model = 1.0 - np.exp(-shifted / tau)
            rms = float(np.sqrt(np.mean((model - response) ** 2)))
            if rms < best.rms_residual:
                best = FirstOrderFit(float(tau), float(delay), rms)
    return best


@dataclass(frozen=True)
class StepPlan:
    """Steps, in s from the start of the offboard phase: attitude steps of ``angle_rad``
    about roll then pitch, then body-rate steps of ``rate_rad_s`` lasting ``rate_step_s``."""

    angle_rad: float = math.radians(10.0)
    rate_rad_s: float = math.radians(60.0)
    settle_s: float = 2.0
    hold_s: float = 2.0
    rate_step_s: float = 0.25

    def segments(self) -> list[tuple[float, float, str, int]]:
        """``(start, end, kind, axis)`` with kind 'attitude' or 'rate'; axis 0 roll, 1 pitch."""
        out = []
        t = self.settle_s
        for axis in (0, 1):
            out.append((t, t + self.hold_s, "attitude", axis))
            t += self.hold_s + self.settle_s
        for axis in (0, 1):
            out.append((t, t + self.rate_step_s, "rate", axis))
            t += self.rate_step_s + self.settle_s
        return out

    @property
    def duration_s(self) -> float:
        return self.segments()[-1][1] + self.settle_s


class StepTestPilot:
    """Level hover at the start heading with hover thrust, and the plan's steps; angles
    and rates in the body FRD frame of MAVLink (roll right, pitch nose up positive)."""

    def __init__(
        self, plan: StepPlan, model: VehicleModel, start_yaw_enu_rad: float, trajectory: Trajectory
    ) -> None:
        self.plan = plan
        self.trajectory = trajectory  # holds the start position: what the log compares with
        self.thrust = model.hover_thrust_normalized
        self.yaw_ned = frames.yaw_enu_to_ned(start_yaw_enu_rad)
        self.segments = plan.segments()

    def step(self, state: VehicleState, age_s: float = 0.0) -> PilotStep:
        t = state.t_s + age_s
        angles = [0.0, 0.0]
        for start, end, kind, axis in self.segments:
            if start <= t < end:
                if kind == "rate":
                    rates = np.zeros(3)
                    rates[axis] = self.plan.rate_rad_s
                    return PilotStep(RatesSetpoint(rates, self.thrust), None, self._ref(t))
                angles[axis] = self.plan.angle_rad
        q = rotmat_to_quat(rotmat_from_euler_zyx(angles[0], angles[1], self.yaw_ned))
        return PilotStep(AttitudeSetpoint(q, np.zeros(3), self.thrust), None, self._ref(t))

    def resume(self, state: VehicleState) -> None:
        pass  # open loop on the plan's clock: nothing refers to the last setpoints

    def set_observing(self, on: bool) -> None:
        pass

    def _ref(self, t: float) -> Array:
        return self.trajectory.evaluate(np.array([t])).pos_derivs_m[0, 0]


def fit_plan(
    plan: StepPlan, t_s: Array, euler_frd_rad: Array, rates_frd_rad_s: Array
) -> dict[str, float]:
    """Time constants and delays from a flown plan: the mean over roll and pitch."""
    attitude, rate = [], []
    t90: dict[str, float] = {}
    for start, end, kind, axis in plan.segments():
        window = (t_s >= start) & (t_s < end)
        t = t_s[window] - start
        if kind == "attitude":
            response = euler_frd_rad[window, axis] / plan.angle_rad
            attitude.append(fit_first_order(t, response))
        else:
            response = rates_frd_rad_s[window, axis] / plan.rate_rad_s
            rate.append(fit_first_order(t, response))
        reached = np.flatnonzero(response >= 0.9)
        t90[f"{kind}_{'roll' if axis == 0 else 'pitch'}_t90_s"] = (
            float(t[reached[0]]) if reached.size else math.nan
        )
    return {
        **t90,
        "attitude_time_constant_s": float(np.mean([f.tau_s + f.delay_s for f in attitude])),
        "rate_time_constant_s": float(np.mean([f.tau_s + f.delay_s for f in rate])),
        "attitude_delay_s": float(np.mean([f.delay_s for f in attitude])),
        "rate_delay_s": float(np.mean([f.delay_s for f in rate])),
        "attitude_fit_rms": float(np.mean([f.rms_residual for f in attitude])),
        "rate_fit_rms": float(np.mean([f.rms_residual for f in rate])),
    }
