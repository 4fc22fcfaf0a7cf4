"""What the law trusts of an estimated state: velocity from the position's rate of change
at low frequency, from the velocity estimate only above ``bandwidth_rad_s``. Pure.

An autopilot's published velocity is not the derivative of its published position: on
PX4 SIH, EKF2's velocity carries a slow error of 0.16 / 0.32 m/s (north / east) that its
position does not integrate (the reference capture, docs/sitl-vehicle.md). Fed to the law
as it is, a velocity error ``b`` holds the vehicle ``~(K_v / K_p) b`` off its reference,
and the disturbance observer reads its drift as wind. The complementary filter

    v_used = s / (s + w) (v_est + w p_est)

is ``v_est`` above ``w`` and ``d/dt p_est`` below it; a velocity consistent with the
position passes unchanged (``v = s p`` gives ``v_used = v``). One first-order high-pass
of ``v_est + w p_est`` a sample, per axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from offboard.state import VehicleState
from offboard.validation import require

Vec = NDArray[np.float64]


@dataclass(frozen=True)
class StateFilterParams:
    """``velocity_bandwidth_rad_s``: below it velocity comes from the position (0: the
    velocity estimate as it is). Too high and position noise differentiated reaches the
    law; too low and the velocity estimate's slow error does (docs/controller-parameters.md,
    "On an estimated state")."""

    velocity_bandwidth_rad_s: float = 4.0

    def _validate(self) -> None:
        bandwidth = self.velocity_bandwidth_rad_s
        require(0 <= bandwidth <= 20, "velocity_bandwidth_rad_s", bandwidth, "0 (off) to 20 rad/s")


class VelocityFromPosition:
    """``filter(state)`` once a sample: the state with its velocity complemented."""

    def __init__(self, bandwidth_rad_s: float) -> None:
        self.bandwidth = bandwidth_rad_s
        self._last: tuple[float, Vec, Vec] | None = None  # t, input z, output

    def reset(self) -> None:
        self._last = None

    def filter(self, state: VehicleState) -> VehicleState:
        if self.bandwidth <= 0.0 or not state.is_finite():
            return state
        z = state.vel_m_s + self.bandwidth * state.pos_m
        last, vel = self._last, state.vel_m_s
        if last is not None and 0.0 < state.t_s - last[0] <= 0.5:
            t_prev, z_prev, y_prev = last
            # exact for z piecewise linear over the sample: y' = z' - w y
            decay = math.exp(-self.bandwidth * (state.t_s - t_prev))
            slope = (z - z_prev) / (state.t_s - t_prev)
            vel = y_prev * decay + slope * (1.0 - decay) / self.bandwidth
        elif last is not None and state.t_s == last[0]:
            return VehicleState(
                state.t_s, state.pos_m, last[2].copy(), state.q_wxyz, state.rates_rad_s
            )
        self._last = (state.t_s, z, vel)
        return VehicleState(state.t_s, state.pos_m, vel, state.q_wxyz, state.rates_rad_s)
