"""Wind as an acceleration disturbance on the vehicle (m/s^2, world NED).

The paper models wind as an additive acceleration ``d`` in ``v_dot``; so do these
models. They are queried by the physics loop at every RK4 stage, so ``accel_ned`` takes
and returns plain floats. Mission files state wind in the z-up world; ``mission``
converts to NED before building these.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np

Accel = tuple[float, float, float]


@runtime_checkable
class WindModel(Protocol):
    def accel_ned(self, t_s: float) -> Accel:
        """Wind acceleration (m/s^2, NED) at time ``t_s`` (s); a pure function of t."""
        ...


class NoWind:
    """Calm air."""

    def accel_ned(self, t_s: float) -> Accel:
        return (0.0, 0.0, 0.0)

    def __repr__(self) -> str:
        return "NoWind()"


class ConstantWind:
    """A constant acceleration (m/s^2, NED)."""

    def __init__(self, accel_ned: Sequence[float]) -> None:
        if len(accel_ned) != 3:
            raise ValueError(f"accel_ned must have 3 components, got {accel_ned!r}")
        self.value: Accel = (float(accel_ned[0]), float(accel_ned[1]), float(accel_ned[2]))

    def accel_ned(self, t_s: float) -> Accel:
        return self.value

    def __repr__(self) -> str:
        return f"ConstantWind({self.value!r})"


SineTerm = tuple[float, float, float]  # (amplitude m/s^2, angular frequency rad/s, phase rad)


class SumOfSinesWind:
    """Per NED axis, ``sum_k A_k sin(omega_k t + phi_k)`` (the paper's form).

    ``terms`` has one sequence of ``(A m/s^2, omega rad/s, phi rad)`` per axis (N, E, D),
    e.g. the paper's run No.2 along north:
    ``[[(0.15, pi/100, 0), (0.1, 0.2, 0), (0.03, 1, 0)], [], []]``.
    """

    def __init__(self, terms: Sequence[Sequence[SineTerm]]) -> None:
        if len(terms) != 3:
            raise ValueError(f"terms must have one list per axis (3), got {len(terms)}")
        self.terms: tuple[tuple[SineTerm, ...], ...] = tuple(
            tuple((float(a), float(w), float(p)) for a, w, p in axis) for axis in terms
        )
        self._x, self._y, self._z = self.terms

    def accel_ned(self, t_s: float) -> Accel:
        sin = math.sin
        return (
            sum((a * sin(w * t_s + p) for a, w, p in self._x), 0.0),
            sum((a * sin(w * t_s + p) for a, w, p in self._y), 0.0),
            sum((a * sin(w * t_s + p) for a, w, p in self._z), 0.0),
        )

    def __repr__(self) -> str:
        return f"SumOfSinesWind({self.terms!r})"


class GustWind:
    """Seeded stochastic gusts (Dryden-like), a deterministic pure function of time.

    Per NED axis, unit white noise drives a shaping filter with correlation time
    ``correlation_time_s`` (order 1: Ornstein-Uhlenbeck, exponential autocorrelation;
    order 2: two such stages in cascade, smoother, like Dryden's spectra), scaled to the
    stationary standard deviation ``sigma_ned_m_s2`` (m/s^2). The filter is sampled
    exactly (discrete-time equivalent) on a fixed grid of ``grid_rate_hz``, started in
    its stationary distribution at t = 0, generated lazily in fixed chunks from
    ``numpy.random.default_rng(seed)`` and linearly interpolated: the value at ``t``
    does not depend on which times were queried before. Times before 0 give the t = 0
    value.
    """

    _CHUNK = 1024  # grid samples per generation; fixed so the draws never depend on queries

    def __init__(
        self,
        sigma_ned_m_s2: Sequence[float],
        correlation_time_s: float | Sequence[float],
        seed: int,
        order: int = 1,
        grid_rate_hz: float = 100.0,
    ) -> None:
        if len(sigma_ned_m_s2) != 3 or any(s < 0.0 for s in sigma_ned_m_s2):
            raise ValueError(f"sigma_ned_m_s2 must be 3 values >= 0, got {sigma_ned_m_s2!r}")
        tau: tuple[float, ...]
        if isinstance(correlation_time_s, int | float):
            tau = (float(correlation_time_s),) * 3
        else:
            tau = tuple(float(c) for c in correlation_time_s)
        if len(tau) != 3 or any(not c > 0.0 for c in tau):
            raise ValueError(f"correlation_time_s must be > 0, got {correlation_time_s!r}")
        if order not in (1, 2):
            raise ValueError(f"order must be 1 or 2, got {order!r}")
        if not grid_rate_hz > 0.0:
            raise ValueError(f"grid_rate_hz must be > 0, got {grid_rate_hz!r}")
        self.sigma_ned_m_s2 = tuple(float(s) for s in sigma_ned_m_s2)
        self.correlation_time_s = tau  # per NED axis (s)
        self.seed = int(seed)
        self.order = order
        self.grid_rate_hz = float(grid_rate_hz)
        self._rng = np.random.default_rng(self.seed)
        dt = 1.0 / self.grid_rate_hz
        self._a = tuple(math.exp(-dt / c) for c in tau)
        first = self._rng.standard_normal((2, 3))
        self._s1 = [float(v) for v in first[0]]
        if order == 2:
            # Stage 2 low-passes the unit-variance stage 1; rescale by its stationary std
            # (discrete Lyapunov equation) and start both stages in their joint stationary law.
            self._s2 = [0.0, 0.0, 0.0]
            scale = [1.0, 1.0, 1.0]
            for i, a in enumerate(self._a):
                chol = np.linalg.cholesky(self._stage2_covariance(a))
                scale[i] = math.sqrt(chol[1, 0] ** 2 + chol[1, 1] ** 2)
                self._s2[i] = float(chol[1, 0] * first[0, i] + chol[1, 1] * first[1, i])
        else:
            self._s2 = [0.0, 0.0, 0.0]
            scale = [1.0, 1.0, 1.0]
        self._out_scale = tuple(s / c for s, c in zip(self.sigma_ned_m_s2, scale, strict=True))
        self._samples: list[list[float]] = [[], [], []]
        self._grid: np.ndarray | None = None  # the samples as an (n, 3) array, when asked
        self._append_current()

    @staticmethod
    def _stage2_covariance(a: float) -> np.ndarray:
        # x1' = a x1 + sqrt(1-a^2) n ; x2' = a x2 + (1-a) x1  ->  P = A P A^T + Q
        A = np.array([[a, 0.0], [1.0 - a, a]])
        Q = np.array([[1.0 - a * a, 0.0], [0.0, 0.0]])
        P = np.linalg.solve(np.eye(4) - np.kron(A, A), Q.reshape(4)).reshape(2, 2)
        return P

    def _append_current(self) -> None:
        state = self._s2 if self.order == 2 else self._s1
        for axis in range(3):
            self._samples[axis].append(state[axis] * self._out_scale[axis])

    def _extend(self) -> None:
        noise = self._rng.standard_normal((self._CHUNK, 3))
        for axis in range(3):
            a = self._a[axis]
            drive = math.sqrt(1.0 - a * a)
            gain2 = 1.0 - a
            scale = self._out_scale[axis]
            s1, s2 = self._s1[axis], self._s2[axis]
            out = self._samples[axis]
            for n in noise[:, axis].tolist():
                if self.order == 2:
                    s2 = a * s2 + gain2 * s1
                    s1 = a * s1 + drive * n
                    out.append(s2 * scale)
                else:
                    s1 = a * s1 + drive * n
                    out.append(s1 * scale)
            self._s1[axis], self._s2[axis] = s1, s2

    def accel_ned(self, t_s: float) -> Accel:
        pos = max(t_s, 0.0) * self.grid_rate_hz
        i = int(pos)
        while i + 1 >= len(self._samples[0]):
            self._extend()
        f = pos - i
        x, y, z = self._samples
        return (
            x[i] + f * (x[i + 1] - x[i]),
            y[i] + f * (y[i + 1] - y[i]),
            z[i] + f * (z[i + 1] - z[i]),
        )

    def accel_ned_many(self, t_s: np.ndarray) -> np.ndarray:
        """:meth:`accel_ned` at each of the times ``t_s`` (n,), as an (n, 3) array: the
        same arithmetic per entry, so the same values to the bit (the physics takes its
        20 samples per 10 ms this way, not by 20 calls)."""
        pos = np.maximum(t_s, 0.0) * self.grid_rate_hz
        i = pos.astype(np.int64)  # pos >= 0: int() truncates alike
        while int(i.max(initial=0)) + 1 >= len(self._samples[0]):
            self._extend()
        if self._grid is None or self._grid.shape[0] != len(self._samples[0]):
            self._grid = np.array(self._samples).T
        f = (pos - i)[:, None]
        low, high = self._grid[i], self._grid[i + 1]
        return low + f * (high - low)

    def __repr__(self) -> str:
        return (
            f"GustWind(sigma_ned_m_s2={self.sigma_ned_m_s2!r}, "
            f"correlation_time_s={self.correlation_time_s!r}, seed={self.seed}, "
            f"order={self.order}, grid_rate_hz={self.grid_rate_hz})"
        )


class SumWind:
    """The sum of several wind models."""

    def __init__(self, models: Sequence[WindModel]) -> None:
        self.models = tuple(models)

    def accel_ned(self, t_s: float) -> Accel:
        x = y = z = 0.0
        for model in self.models:
            dx, dy, dz = model.accel_ned(t_s)
            x += dx
            y += dy
            z += dz
        return (x, y, z)

    def accel_ned_many(self, t_s: np.ndarray) -> np.ndarray:
        """:meth:`accel_ned` at each of the times ``t_s`` (n,), as an (n, 3) array."""
        total = np.zeros((t_s.shape[0], 3))
        for model in self.models:
            total += accel_ned_many(model, t_s)
        return total

    def __repr__(self) -> str:
        return f"SumWind({list(self.models)!r})"


def accel_ned_many(model: WindModel, t_s: np.ndarray) -> np.ndarray:
    """``model``'s wind at each of the times ``t_s`` (n,), (n, 3): its own
    ``accel_ned_many`` where it has one, else a call of ``accel_ned`` per time."""
    many = getattr(model, "accel_ned_many", None)
    if many is not None:
        return np.asarray(many(t_s))
    return np.array([model.accel_ned(t) for t in t_s.tolist()]).reshape(-1, 3)
