"""The vehicle's hover thrust, estimated in flight from the thrust sent and the vertical
velocity measured. Pure: no I/O.

Attitude and rates setpoints carry a normalised thrust, and what turns it into
acceleration is the vehicle's, not the airframe file's: a payload or another battery
moves the hover thrust by 20-50 %. The law works in the file's units (``U1`` in N for
the file's mass); the setpoint normalises by the hover thrust,
``thrust_norm = U1 / (m g) * hover``, so a right ``hover`` makes the vehicle accelerate as
the law planned whatever its mass and rotors. PX4 (``mc_hover_thrust_estimator``) and
ArduPilot (``MOT_THST_HOVER``) estimate it in flight for the same reason.

A Kalman filter on ``x = [v_z, k, c]``: ``k = g / hover`` the vertical acceleration of a
unit of normalised thrust along world up, ``c`` the vertical drag per mass::

    v_z' = k T_z - g - c v_z + w_a        k' = w_k (a slow random walk: battery sag)   c' = 0

with ``T_z`` the normalised thrust the rotors give (the thrust sent, through the file's
motor lag: ``offboard.controller.SentThrust``) times the body z axis' world-up component. The
measurement is ``v_z``. Drag is estimated with it, from the file's value: a vehicle of
another mass has another drag per mass, and a file's drag taken as true biases the hover
thrust by ``(c - c_file) v_z / g`` in a climb (7 % at 1 m/s for a 3 kg vehicle on a 1 kg
vehicle's file). A vertical disturbance that stays (wind, ground effect) is taken into
``k``: at one thrust the two cannot be told apart, and this estimate, like PX4's, assumes
the air is still on average.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from offboard.validation import require

Vec = NDArray[np.float64]

HOVER_SOURCES = ("estimate", "vehicle", "file")
ESTIMATE_STARTS = ("vehicle", "file")
HOVER_RANGE = (0.05, 0.95)  # normalised hover thrust a vehicle can fly with
AGREEMENT = 0.1  # the vehicle's and the file's hover thrust within this share agree


@dataclass(frozen=True)
class HoverThrustParams:
    """Where the hover thrust comes from (docs/controller-parameters.md, "Hover thrust").

    ``source``: "estimate" (default; online, started from ``estimate_from``), "vehicle"
    (the autopilot's parameter, MPC_THR_HOVER or MOT_THST_HOVER, held) or "file" (the
    airframe's, held). ``estimate_from``: "vehicle" (its parameter when it was read and
    lies in the flyable range, else the file's) or "file"."""

    source: str = "estimate"
    estimate_from: str = "vehicle"
    # relative uncertainty of the starting value: the file's, and the vehicle's parameter
    # (the autopilot's own figure for this vehicle, as PX4's estimator starts from it)
    initial_std: float = 0.15
    vehicle_std: float = 0.05
    drift_per_sqrt_s: float = 0.002  # relative random walk of the true hover thrust
    acceleration_noise_m_s2: float = 0.5  # vertical acceleration the model leaves out
    velocity_noise_m_s: float = 0.05  # of the velocity estimate
    # prior standard deviation of the vertical drag per mass: this share of the file's, plus
    drag_std_fraction: float = 0.5
    drag_std_1_s: float = 0.1
    gate_sigmas: float = 5.0  # innovations beyond this are outliers (a jolt, a stale sample)
    # relative standard deviation of a settled estimate: until then the pilot holds the
    # trajectory's start (a plan that climbs or turns needs the thrust scale), at most
    settled_std: float = 0.05
    max_settle_s: float = 5.0

    def _validate(self) -> None:
        require(self.source in HOVER_SOURCES, "source", self.source, " or ".join(HOVER_SOURCES))
        require(
            self.estimate_from in ESTIMATE_STARTS,
            "estimate_from",
            self.estimate_from,
            " or ".join(ESTIMATE_STARTS),
        )
        for key in ("initial_std", "vehicle_std"):
            value = getattr(self, key)
            require(0 < value <= 1, key, value, "0 < std <= 1 (relative)")
        require(0 <= self.max_settle_s <= 60, "max_settle_s", self.max_settle_s, "0 to 60 s")
        require(
            self.drag_std_fraction >= 0, "drag_std_fraction", self.drag_std_fraction, "a value >= 0"
        )
        require(self.drag_std_1_s >= 0, "drag_std_1_s", self.drag_std_1_s, "a value >= 0")
        for key in (
            "drift_per_sqrt_s",
            "acceleration_noise_m_s2",
            "velocity_noise_m_s",
            "settled_std",
        ):
            value = getattr(self, key)
            require(value > 0, key, value, "a positive number")
        require(self.gate_sigmas >= 2, "gate_sigmas", self.gate_sigmas, "at least 2")


def plausible_hover(value: float | None) -> bool:
    """Whether a reported hover thrust is one a vehicle can fly with."""
    return value is not None and math.isfinite(value) and HOVER_RANGE[0] <= value <= HOVER_RANGE[1]


def starting_hover(
    params: HoverThrustParams, file_hover: float, vehicle_hover: float | None
) -> tuple[float, float]:
    """The hover thrust the flight starts from (and keeps, unless ``source`` is estimate),
    and its relative uncertainty."""
    wants_vehicle = params.source == "vehicle" or (
        params.source == "estimate" and params.estimate_from == "vehicle"
    )
    if wants_vehicle and vehicle_hover is not None and plausible_hover(vehicle_hover):
        # Where the vehicle and the file disagree, either may be stale (an MPC_THR_HOVER
        # never updated for a payload): the vehicle's is the better start, not a sure one.
        agree = abs(vehicle_hover - file_hover) <= AGREEMENT * file_hover
        return float(vehicle_hover), params.vehicle_std if agree else params.initial_std
    return file_hover, params.initial_std


class HoverThrustEstimator:
    """``update`` once a sample; ``hover`` is the normalised thrust that holds the vehicle
    (held at its start unless ``params.source`` is "estimate")."""

    def __init__(
        self,
        hover: float,
        params: HoverThrustParams,
        gravity_m_s2: float,
        drag_per_mass_1_s: float,
        relative_std: float | None = None,
    ) -> None:
        """``relative_std``: of ``hover`` (default ``params.initial_std``, the file's)."""
        self.params = params
        self.gravity = gravity_m_s2
        k = gravity_m_s2 / hover
        self.x = np.array([math.nan, k, drag_per_mass_1_s])
        drag_std = params.drag_std_fraction * drag_per_mass_1_s + params.drag_std_1_s
        start_std = params.initial_std if relative_std is None else relative_std
        self.P = np.diag([params.velocity_noise_m_s**2, (start_std * k) ** 2, drag_std**2])
        self._t_s: float | None = None
        self.rejected = 0  # innovations beyond the gate

    @property
    def hover(self) -> float:
        return self.gravity / float(self.x[1])

    @property
    def drag_per_mass_1_s(self) -> float:
        return float(self.x[2])

    @property
    def relative_std(self) -> float:
        return math.sqrt(float(self.P[1, 1])) / float(self.x[1])

    @property
    def settled(self) -> bool:
        return self.relative_std <= self.params.settled_std

    def restart(self) -> None:
        """Forget the last sample (a gap, another controller flying): keep the estimate."""
        self._t_s = None

    def update(self, t_s: float, vel_up_m_s: float, thrust_up_norm: float) -> float:
        """Fold in the vertical velocity (m/s, up) measured at ``t_s``, the thrust since the
        last sample having been ``thrust_up_norm`` (normalised, times the body z axis'
        world-up component). Returns the hover thrust."""
        finite = math.isfinite(t_s) and math.isfinite(vel_up_m_s) and math.isfinite(thrust_up_norm)
        if self.params.source != "estimate" or not finite:
            return self.hover
        last, self._t_s = self._t_s, t_s
        dt = math.nan if last is None else t_s - last
        if not (0.0 < dt <= 0.5 and math.isfinite(float(self.x[0]))):
            self.x[0] = vel_up_m_s  # a first, repeated or far older sample: start from it
            return self.hover
        p = self.params
        v, k, c = (float(value) for value in self.x)
        F = np.array(
            [[1.0 - c * dt, thrust_up_norm * dt, -v * dt], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
        )
        x = np.array([v + dt * (k * thrust_up_norm - self.gravity - c * v), k, c])
        Q = np.diag([p.acceleration_noise_m_s2**2 * dt, (p.drift_per_sqrt_s * k) ** 2 * dt, 0.0])
        P = F @ self.P @ F.T + Q
        innovation = vel_up_m_s - float(x[0])
        S = float(P[0, 0]) + p.velocity_noise_m_s**2
        if innovation * innovation > p.gate_sigmas**2 * S:
            self.rejected += 1
            x[0] = vel_up_m_s
            self.x, self.P = x, P
            return self.hover
        gain = P[:, 0] / S
        x = x + gain * innovation
        P = P - np.outer(gain, P[0, :])
        x[1] = min(max(float(x[1]), self.gravity / HOVER_RANGE[1]), self.gravity / HOVER_RANGE[0])
        x[2] = max(float(x[2]), 0.0)
        self.x, self.P = x, 0.5 * (P + P.T)
        return self.hover
