"""The published velocity's error (``OutputVelocityError``): an empirical fit to the
reference capture's hover, not part of EKF2 (``sitl_plant.ekf2``, "The output velocity
error")."""

from __future__ import annotations

import math

from sitl_plant.ekf2.spec import EstimatorSpec
from sitl_plant.sensors import NoiseStream

V3 = tuple[float, float, float]

_ZERO3: V3 = (0.0, 0.0, 0.0)
_OUTPUT_VEL_ERR_STREAM = 5  # the seed's noise stream (the sensors draw streams 1-4)


class OutputVelocityError:
    """The published velocity's error (``sitl_plant.ekf2``, "The output velocity error"),
    NED floats: per axis, white noise through two equal first-order lags of
    ``spec.output_vel_err_tau_s``, scaled to the steady-state SD
    ``spec.output_vel_err_sd_m_s``; ``step`` once per IMU tick of ``dt_s``. Drawn from the
    seed's noise stream 5 (the sensors draw 1-4). On the ground it fades without drive:
    EKF2 at rest shows no such error (0.04 m/s RMS before the capture's takeoff)."""

    __slots__ = ("_decay", "_drive", "_noise", "_stage", "value")

    def __init__(self, spec: EstimatorSpec, dt_s: float, seed: int) -> None:
        self._noise = NoiseStream(seed, _OUTPUT_VEL_ERR_STREAM)
        a = self._decay = math.exp(-dt_s / spec.output_vel_err_tau_s)
        # the second lag's steady-state variance is (1 - a)^2 (1 + a^2) / (1 - a^2)^3 times
        # the drive's: scale the drive so that the error's SD is the spec's
        gain = math.sqrt((1.0 - a * a) ** 3 / (1.0 + a * a)) / (1.0 - a)
        sn, se, sd = spec.output_vel_err_sd_m_s
        self._drive: V3 = (sn * gain, se * gain, sd * gain)
        self._stage: V3 = _ZERO3  # the first lag's output
        self.value: V3 = _ZERO3

    def step(self, in_air: bool) -> V3:
        """The error after one more tick."""
        a = self._decay
        sn, se, sd = self._stage
        if in_air:
            wn, we, wd = self._noise.normal3(*self._drive)
            sn, se, sd = a * sn + wn, a * se + we, a * sd + wd
        else:
            sn, se, sd = a * sn, a * se, a * sd
        self._stage = (sn, se, sd)
        b = 1.0 - a
        en, ee, ed = self.value
        value = self.value = (a * en + b * sn, a * ee + b * se, a * ed + b * sd)
        return value
