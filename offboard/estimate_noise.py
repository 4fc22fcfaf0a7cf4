"""Whether the state the law flies on is a noisy estimate: measured from the estimate
itself, since a real vehicle always publishes one and no flag says how good it is. Pure.

An estimator's position and velocity are corrected at every measurement it fuses, and the
corrections are not consistent with each other: the position moves between two samples by
something else than the velocity it published integrates to. The residual of one sample,

    r_k = p_k - p_{k-1} - (t_k - t_{k-1}) (v_k + v_{k-1}) / 2,

is the trapezoid rule's error on a consistent state, ``-dt^3 / 12`` times the jerk's
(1e-8 m for 10 m/s^3 at 100 Hz; the clean paper helix's largest 1.6e-6 m, lockstep), and
the corrections' size on an estimate (the SITL's EKF2-like one on PX4 SIH's noisy sensors:
3.5-5e-3 m RMS, 3D, docs/results.md, "No.3 / No.4 on a noisy estimate"). Its exponentially
weighted RMS against a threshold, with hysteresis, says which of the two the law has.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from offboard.state import VehicleState
from offboard.validation import require

Vec = NDArray[np.float64]
MAX_GAP_S = 0.5  # samples further apart are not differenced (a lost link, a pause)


@dataclass(frozen=True)
class EstimateNoiseParams:
    """``threshold_m``: the residual's RMS above which the estimate counts as noisy; it
    counts as clean again below ``clear_fraction`` of it. ``time_constant_s``: the RMS's
    averaging time. Used only where ``mpc.weight_snap_noisy_estimate`` is set
    (docs/controller-parameters.md, "On an estimated state")."""

    threshold_m: float = 2e-4
    clear_fraction: float = 0.5
    time_constant_s: float = 0.5

    def _validate(self) -> None:
        require(self.threshold_m > 0, "threshold_m", self.threshold_m, "a positive number")
        fraction = self.clear_fraction
        require(0 < fraction < 1, "clear_fraction", fraction, "0 < fraction < 1")
        tau = self.time_constant_s
        require(0 < tau <= 60, "time_constant_s", tau, "0 < time constant <= 60 s")


class EstimateNoise:
    """``update(state)`` once a sample (the state as the vehicle published it, before any
    filter of the law's): whether the estimate is noisy, after that sample."""

    def __init__(self, params: EstimateNoiseParams) -> None:
        self.params = params
        self.mean_square_m2 = 0.0  # the residual's exponentially weighted mean square
        self.noisy = False
        self._last: tuple[float, Vec, Vec] | None = None  # t, position, velocity

    @property
    def rms_m(self) -> float:
        return math.sqrt(self.mean_square_m2)

    def update(self, state: VehicleState) -> bool:
        if not state.is_finite():
            return self.noisy
        last = self._last
        if last is not None and state.t_s == last[0]:
            return self.noisy  # the same sample again
        self._last = (state.t_s, state.pos_m, state.vel_m_s)
        if last is None or not 0.0 < state.t_s - last[0] <= MAX_GAP_S:
            return self.noisy
        t_prev, pos_prev, vel_prev = last
        dt = state.t_s - t_prev
        residual = state.pos_m - pos_prev - 0.5 * dt * (state.vel_m_s + vel_prev)
        weight = 1.0 - math.exp(-dt / self.params.time_constant_s)
        self.mean_square_m2 += weight * (float(residual @ residual) - self.mean_square_m2)
        threshold = self.params.threshold_m
        if self.noisy:
            self.noisy = self.rms_m >= self.params.clear_fraction * threshold
        else:
            self.noisy = self.rms_m > threshold
        return self.noisy
