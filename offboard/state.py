"""The vehicle state as the controller sees it (z-up world ENU, body FLU, SI units)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Vec = NDArray[np.float64]


@dataclass(frozen=True)
class VehicleState:
    """``q_wxyz`` rotates body FLU vectors into the world ENU frame."""

    t_s: float
    pos_m: Vec
    vel_m_s: Vec
    q_wxyz: Vec
    rates_rad_s: Vec

    def is_finite(self) -> bool:
        # A sum is finite only if every term is (inf - inf is NaN): one check, not four.
        total = (
            self.t_s
            + self.pos_m.sum()
            + self.vel_m_s.sum()
            + self.q_wxyz.sum()
            + self.rates_rad_s.sum()
        )
        return math.isfinite(float(total)) and float(np.dot(self.q_wxyz, self.q_wxyz)) > 0.5
