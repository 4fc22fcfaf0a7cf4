"""Disturbance observer of the paper's (29)-(32) on the linear model.

    gamma_dot = -L Bd (gamma + L W) - L (A W + B V),     d_hat = gamma + L W

With ``L = l Bd^T`` (docs/math.md) the estimation error obeys ``e_dot = -l e + d_dot``:
a first-order estimate of the wind acceleration with bandwidth ``l`` rad/s per axis.
Substituting ``L W = l v`` and ``L (A W + B V) = l a_nominal`` gives
``d_hat_dot = l (v_dot - a_nominal - d_hat)``; it is discretised exactly over a sample
(first-order hold of ``a_nominal``, the measured velocity increment for ``v_dot``), which
keeps the estimate unbiased at any sample time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

Vec = NDArray[np.float64]


class DisturbanceObserver:
    """Estimate of the translational disturbance ``d`` (m/s^2, z-up world)."""

    def __init__(self, bandwidth_rad_s: float) -> None:
        if not bandwidth_rad_s > 0.0:
            raise ValueError("observer bandwidth must be positive")
        self.bandwidth_rad_s = bandwidth_rad_s
        self.d_hat = np.zeros(3)
        # (t, velocity, nominal acceleration) of the last sample, as floats
        self._last: tuple[float, list[float], list[float]] | None = None

    def reset(self, d_hat: Vec | None = None) -> None:
        self.d_hat = np.zeros(3) if d_hat is None else np.asarray(d_hat, dtype=float).copy()
        self._last = None

    def update(
        self, t_s: float, vel_m_s: Sequence[float] | Vec, acc_nominal_m_s2: Sequence[float] | Vec
    ) -> Vec:
        """Fold in a sample of velocity and the modelled acceleration (nominal thrust
        acceleration, less modelled drag); returns ``d_hat``."""
        # Plain floats: this runs every control step, on 3-vectors (the same IEEE
        # operations per entry as numpy's, without its per-call cost).
        vel = [float(v) for v in vel_m_s]
        acc = [float(a) for a in acc_nominal_m_s2]
        if self._last is not None:
            t_prev, v_prev, a_prev = self._last
            dt = t_s - t_prev
            if dt > 0.0:
                blend = 1.0 - math.exp(-self.bandwidth_rad_s * dt)
                self.d_hat = np.array(
                    [
                        d + blend * (((v - vp) / dt - 0.5 * (a + ap)) - d)
                        for d, v, vp, a, ap in zip(
                            self.d_hat.tolist(), vel, v_prev, acc, a_prev, strict=True
                        )
                    ]
                )
        self._last = (t_s, vel, acc)
        return self.d_hat
