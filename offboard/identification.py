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


# the time constants fitted, 2.5 % apart up to 0.83 s: one at the edge is no fit
_TAU_GRID_S = 0.01 * 1.025 ** np.arange(0, 180)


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
        for tau in _TAU_GRID_S:
            model = 1.0 - np.exp(-shifted / tau)
            rms = float(np.sqrt(np.mean((model - response) ** 2)))
            if rms < best.rms_residual:
                best = FirstOrderFit(float(tau), float(delay), rms)
    return best


# PX4's Commander refreshes the control mode from the offboard messages at 2 Hz: a switch
# from attitude to rate setpoints takes effect up to this late (tests/data/px4-sih/README.md)
CONTROL_MODE_REFRESH_S = 0.5


@dataclass(frozen=True)
class StepPlan:
    """Steps, in s from the start of the offboard phase: attitude steps of ``angle_rad``
    about roll then pitch, then body-rate steps of ``rate_rad_s`` lasting ``rate_step_s``.

    Each attitude step is followed by the opposite step for as long (``hold_s``), then
    level: flown open loop, the first step's velocity is taken back (on an airframe with
    little drag, the paper's, a single 10 deg step left the vehicle at 3.4 m/s, 50 m away
    by the rate steps).

    Each rate step is flown in a rate-only segment, as a rates-mode flight sends: zero
    rates from ``rate_lead_s`` before the step (more than PX4's 0.5 s control-mode
    refresh, so the vehicle runs its rate loop by then), the step, the opposite step
    back to level, zero rates for ``CONTROL_MODE_REFRESH_S``; attitude setpoints around."""

    angle_rad: float = math.radians(10.0)
    rate_rad_s: float = math.radians(60.0)
    settle_s: float = 2.0
    hold_s: float = 2.0
    rate_step_s: float = 0.25
    rate_lead_s: float = 1.0

    def __post_init__(self) -> None:
        if not self.rate_lead_s > CONTROL_MODE_REFRESH_S:
            raise ValueError(
                f"rate_lead_s {self.rate_lead_s!r}: more than {CONTROL_MODE_REFRESH_S} s, "
                "the autopilot's control-mode refresh"
            )

    def segments(self) -> list[tuple[float, float, str, int]]:
        """``(start, end, kind, axis)`` of the measured steps, kind 'attitude' or 'rate';
        axis 0 roll, 1 pitch."""
        out = []
        t = self.settle_s
        for axis in (0, 1):
            out.append((t, t + self.hold_s, "attitude", axis))
            t += 2.0 * self.hold_s + self.settle_s  # the step, the opposite step, level
        for axis in (0, 1):
            t += self.rate_lead_s
            out.append((t, t + self.rate_step_s, "rate", axis))
            t += 2.0 * self.rate_step_s + CONTROL_MODE_REFRESH_S + self.settle_s
        return out

    def rates_at(self, t_s: float) -> Array | None:
        """The body rates (3,) rad/s FRD of the rate-only segment ``t_s`` is in, None
        outside them (attitude setpoints)."""
        for start, end, kind, axis in self.segments():
            if (
                kind != "rate"
                or not start - self.rate_lead_s
                <= t_s
                < end + self.rate_step_s + CONTROL_MODE_REFRESH_S
            ):
                continue
            rates = np.zeros(3)
            if start <= t_s < end:
                rates[axis] = self.rate_rad_s
            elif end <= t_s < end + self.rate_step_s:
                rates[axis] = -self.rate_rad_s  # back to level
            return rates
        return None

    @property
    def duration_s(self) -> float:
        return self.segments()[-1][1] + self.rate_step_s + CONTROL_MODE_REFRESH_S + self.settle_s


class StepTestPilot:
    """Level hover at the start heading with hover thrust (over the cosine of the tilt
    while tilted), and the plan's steps; angles
    and rates in the body FRD frame of MAVLink (roll right, pitch nose up positive).
    Attitude and rate setpoints go out as a flight's do (the same link, type_mask and
    rate)."""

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
        rates = self.plan.rates_at(t)
        if rates is not None:
            return PilotStep(RatesSetpoint(rates, self.thrust), None, self._ref(t))
        angles = [0.0, 0.0]
        for start, end, kind, axis in self.segments:
            if kind == "attitude" and start <= t < end:
                angles[axis] = self.plan.angle_rad
            elif kind == "attitude" and end <= t < end + self.plan.hold_s:
                angles[axis] = -self.plan.angle_rad  # back: the velocity of the step undone
        q = rotmat_to_quat(rotmat_from_euler_zyx(angles[0], angles[1], self.yaw_ned))
        # tilted, the hover thrust over the cosine holds the height: open loop, a 1.5 %
        # deficit per 10 deg step sank the paper airframe (little drag) 5 m in 15 s
        thrust = self.thrust / (math.cos(angles[0]) * math.cos(angles[1]))
        return PilotStep(AttitudeSetpoint(q, np.zeros(3), thrust), None, self._ref(t))

    def resume(self, state: VehicleState) -> None:
        pass  # open loop on the plan's clock: nothing refers to the last setpoints

    def set_observing(self, on: bool) -> None:
        pass

    def _ref(self, t: float) -> Array:
        return self.trajectory.evaluate(np.array([t])).pos_derivs_m[0, 0]


# A first-order fit whose residual is above this (RMS, in units of the step) does not
# describe the loop: what the controller would predict with it is not what flies. The
# SITL's PX4 loops fit to 0.01 (attitude) and 0.05 (rate, its overshoot).
MAX_FIT_RMS = 0.1


@dataclass(frozen=True)
class PlanFit:
    """The fitted figures of a flown plan and what makes them unusable (empty: usable)."""

    figures: dict[str, float]
    problems: tuple[str, ...]


def fit_plan(plan: StepPlan, t_s: Array, euler_frd_rad: Array, rates_frd_rad_s: Array) -> PlanFit:
    """Time constants and delays from a flown plan, the mean over roll and pitch, each
    step's fit checked: a step that never reached 90 % or a fit residual above
    ``MAX_FIT_RMS`` is a problem, named."""
    fits: dict[str, list[FirstOrderFit]] = {"attitude": [], "rate": []}
    figures: dict[str, float] = {}
    problems: list[str] = []
    for start, end, kind, axis in plan.segments():
        window = (t_s >= start) & (t_s < end)
        t = t_s[window] - start
        if kind == "attitude":
            response = euler_frd_rad[window, axis] / plan.angle_rad
        else:
            response = rates_frd_rad_s[window, axis] / plan.rate_rad_s
        name = f"{kind}_{'roll' if axis == 0 else 'pitch'}"
        if t.size < 10 or not np.isfinite(response).all():
            problems.append(f"{name} step: {t.size} samples, not all finite")
            figures[f"{name}_t90_s"] = math.nan
            continue
        fit = fit_first_order(t, response)
        fits[kind].append(fit)
        reached = np.flatnonzero(response >= 0.9)
        figures[f"{name}_t90_s"] = float(t[reached[0]]) if reached.size else math.nan
        if not reached.size:
            problems.append(
                f"{name} step: never reached 90 % of the step (at most {response.max():.0%})"
            )
        if not fit.rms_residual <= MAX_FIT_RMS:
            problems.append(f"{name} step: first-order fit residual {fit.rms_residual:.3f} of the step (RMS), "
                            f"above {MAX_FIT_RMS}")  # fmt: skip
        elif not fit.tau_s < _TAU_GRID_S[-1]:
            problems.append(f"{name} step: time constant beyond the fit's {_TAU_GRID_S[-1]:.2f} s")
    for kind in ("attitude", "rate"):
        kind_fits = fits[kind]
        figures[f"{kind}_time_constant_s"] = _mean([f.tau_s + f.delay_s for f in kind_fits])
        figures[f"{kind}_delay_s"] = _mean([f.delay_s for f in kind_fits])
        figures[f"{kind}_fit_rms"] = _mean([f.rms_residual for f in kind_fits])
    return PlanFit(figures, tuple(problems))


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else math.nan
