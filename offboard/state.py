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
        # A sum is finite only if every term is (inf - inf is NaN): one check, not four;
        # on floats (a step's worth of numpy reductions on 3-vectors cost more)
        qw, qx, qy, qz = self.q_wxyz.tolist()
        total = (
            sum(self.pos_m.tolist()) + sum(self.vel_m_s.tolist()) + sum(self.rates_rad_s.tolist())
        )
        total += self.t_s + qw + qx + qy + qz
        return math.isfinite(total) and qw * qw + qx * qx + qy * qy + qz * qz > 0.5
