"""PX4's mathlib filters on float tuples: ``LowPass2p`` (``LowPassFilter2p``),
``AlphaFilter``, ``BlockDerivative``. Each ``apply`` / ``update`` takes its sample period
``dt_s``."""

from __future__ import annotations

import math

from sitl_plant.floats import FLT_EPSILON, V3


class LowPass2p:
    """2nd-order Butterworth low-pass (bilinear transform, direct form II), PX4's
    ``LowPassFilter2p``, on 3-vectors (float tuples). Passes through when the cutoff is
    0 or not below Nyquist. Coefficients follow the sample period ``dt_s`` of each call."""

    def __init__(self, cutoff_hz: float) -> None:
        self._cutoff_hz = float(cutoff_hz)
        self._dt_s = math.nan
        self._enabled = False
        self._b = (1.0, 0.0, 0.0)
        self._a = (0.0, 0.0)
        self._d1: V3 | None = None
        self._d2: V3 | None = None

    def _set_sample_period(self, dt_s: float) -> None:
        self._dt_s = dt_s
        fs = 1.0 / dt_s
        self._enabled = 0.0 < self._cutoff_hz < 0.5 * fs
        if not self._enabled:
            return
        ohm = math.tan(math.pi * self._cutoff_hz / fs)
        k = 2.0 * math.cos(math.pi / 4.0) * ohm
        c = 1.0 + k + ohm * ohm
        b0 = ohm * ohm / c
        self._b = (b0, 2.0 * b0, b0)
        self._a = (2.0 * (ohm * ohm - 1.0) / c, (1.0 - k + ohm * ohm) / c)

    def reset(self, sample: V3 | None = None) -> None:
        """Forget the history; with ``sample``, start in steady state at that value."""
        if sample is None or not self._enabled:
            self._d1 = self._d2 = None
            return
        gain = sum(self._b)
        d = (sample[0] / gain, sample[1] / gain, sample[2] / gain)
        self._d1 = self._d2 = d

    def apply(self, sample: V3, dt_s: float) -> V3:
        if dt_s != self._dt_s:
            self._set_sample_period(dt_s)
        if not self._enabled:
            return sample
        if self._d1 is None or self._d2 is None:
            self.reset(sample)
        assert self._d1 is not None and self._d2 is not None
        a1, a2 = self._a
        b0, b1, b2 = self._b
        (x0, x1, x2), (p0, p1, p2), (q0, q1, q2) = sample, self._d1, self._d2
        d0 = (x0 - p0 * a1 - q0 * a2, x1 - p1 * a1 - q1 * a2, x2 - p2 * a1 - q2 * a2)
        self._d2 = self._d1
        self._d1 = d0
        return (
            d0[0] * b0 + p0 * b1 + q0 * b2,
            d0[1] * b0 + p1 * b1 + q1 * b2,
            d0[2] * b0 + p2 * b1 + q2 * b2,
        )


class AlphaFilter:
    """First-order low-pass ``y += dt / (dt + tau) (x - y)``, ``tau = 1 / (2 pi fc)``:
    PX4's ``AlphaFilter`` with a cutoff frequency; starts at 0 like PX4's."""

    def __init__(self, cutoff_hz: float) -> None:
        self._tau_s = 1.0 / (2.0 * math.pi * cutoff_hz) if cutoff_hz > FLT_EPSILON else 0.0
        self._state = 0.0

    def reset(self, value: float = 0.0) -> None:
        self._state = float(value)

    def update(self, sample: float, dt_s: float) -> float:
        alpha = dt_s / (dt_s + self._tau_s) if dt_s + self._tau_s > 0.0 else 1.0
        self._state += alpha * (float(sample) - self._state)
        return self._state


class BlockDerivative:
    """PX4's ``BlockDerivative`` on 3-vectors: backward difference through a first-order
    low-pass (``BlockLowPass``: ``a = b / (1 + b)``, ``b = 2 pi fc dt``); 0 on the first
    call."""

    def __init__(self, cutoff_hz: float) -> None:
        self._cutoff_hz = float(cutoff_hz)
        self._u: V3 | None = None
        self._state: V3 = (0.0, 0.0, 0.0)

    def reset(self) -> None:
        self._u = None
        self._state = (0.0, 0.0, 0.0)

    def update(self, value: V3, dt_s: float) -> V3:
        u = self._u
        if u is None:
            raw = (0.0, 0.0, 0.0)
        else:
            raw = ((value[0] - u[0]) / dt_s, (value[1] - u[1]) / dt_s, (value[2] - u[2]) / dt_s)
        self._u = value
        if self._cutoff_hz > 0.0:
            b = 2.0 * math.pi * self._cutoff_hz * dt_s
            a = b / (1.0 + b)
            s = self._state
            self._state = (
                a * raw[0] + (1.0 - a) * s[0],
                a * raw[1] + (1.0 - a) * s[1],
                a * raw[2] + (1.0 - a) * s[2],
            )
        else:
            self._state = raw
        return self._state
