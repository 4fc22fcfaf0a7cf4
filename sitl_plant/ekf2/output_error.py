"""The published estimate's errors: empirical fits to the reference captures, not part of
EKF2 (``sitl_plant.ekf2``, "The output errors"). ``OutputVelocityError`` (the hover's
velocity signature) and ``OutputPositionError`` (the position's wander in flight), each
white noise per axis through two equal first-order lags (``TwoLagError``)."""

from __future__ import annotations

import math

from sitl_plant.ekf2.spec import EstimatorSpec
from sitl_plant.sensors import NoiseStream

V3 = tuple[float, float, float]

_ZERO3: V3 = (0.0, 0.0, 0.0)
# the seed's noise streams (the sensors draw streams 1-4)
_OUTPUT_VEL_ERR_STREAM = 5
_OUTPUT_POS_ERR_STREAM = 6


class TwoLagError:
    """A slow error, NED floats: per axis, white noise through two equal first-order lags
    of ``tau_s``, scaled to the steady-state SD ``sd``; ``step`` once per IMU tick of
    ``dt_s``. On the ground it fades without drive: EKF2 at rest shows no such error
    (0.04 m/s RMS before the capture's takeoff). ``rate`` is its derivative over the last
    tick (the second lag's input minus its output, over tau)."""

    __slots__ = ("_decay", "_drive", "_dt", "_noise", "_stage", "rate", "value")

    def __init__(self, sd: V3, tau_s: V3, dt_s: float, seed: int, stream: int) -> None:
        self._noise = NoiseStream(seed, stream)
        decay = [math.exp(-dt_s / tau) for tau in tau_s]
        self._decay: V3 = (decay[0], decay[1], decay[2])
        # the second lag's steady-state variance is (1 - a)^2 (1 + a^2) / (1 - a^2)^3 times
        # the drive's: scale the drive so that the error's SD is ``sd``
        gains = [math.sqrt((1.0 - a * a) ** 3 / (1.0 + a * a)) / (1.0 - a) for a in decay]
        self._drive: V3 = (sd[0] * gains[0], sd[1] * gains[1], sd[2] * gains[2])
        self._stage: V3 = _ZERO3  # the first lag's output
        self.value: V3 = _ZERO3
        self.rate: V3 = _ZERO3
        self._dt = dt_s

    def step(self, in_air: bool) -> V3:
        """The error after one more tick."""
        an, ae, ad = self._decay
        sn, se, sd = self._stage
        if in_air:
            wn, we, wd = self._noise.normal3(*self._drive)
            sn, se, sd = an * sn + wn, ae * se + we, ad * sd + wd
        else:
            sn, se, sd = an * sn, ae * se, ad * sd
        self._stage = (sn, se, sd)
        en, ee, ed = self.value
        value = self.value = (
            an * en + (1.0 - an) * sn,
            ae * ee + (1.0 - ae) * se,
            ad * ed + (1.0 - ad) * sd,
        )
        dt = self._dt
        self.rate = ((value[0] - en) / dt, (value[1] - ee) / dt, (value[2] - ed) / dt)
        return value


class OutputVelocityError(TwoLagError):
    """The published velocity's error (``sitl_plant.ekf2``, "The output errors"):
    ``spec.output_vel_err_sd_m_s`` through two lags of ``spec.output_vel_err_tau_s``,
    drawn from the seed's noise stream 5."""

    __slots__ = ()

    def __init__(self, spec: EstimatorSpec, dt_s: float, seed: int) -> None:
        tau = spec.output_vel_err_tau_s
        super().__init__(
            spec.output_vel_err_sd_m_s, (tau, tau, tau), dt_s, seed, _OUTPUT_VEL_ERR_STREAM
        )


class OutputPositionError(TwoLagError):
    """The published position's error (``sitl_plant.ekf2``, "The output errors"):
    ``spec.output_pos_err_sd_m`` through two lags of ``spec.output_pos_err_tau_s`` per
    axis, drawn from the seed's noise stream 6."""

    __slots__ = ()

    def __init__(self, spec: EstimatorSpec, dt_s: float, seed: int) -> None:
        super().__init__(
            spec.output_pos_err_sd_m, spec.output_pos_err_tau_s, dt_s, seed, _OUTPUT_POS_ERR_STREAM
        )
