"""The reference the controller tracks: flat outputs and their derivatives."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class FlatReference:
    """Reference at ``n`` times, z-up world frame.

    ``pos_derivs_m`` has shape (n, 5, 3): position (m), velocity (m/s), acceleration
    (m/s^2), jerk (m/s^3) and snap (m/s^4). ``yaw_derivs`` has shape (n, 3): yaw (rad,
    counter-clockwise from +x), yaw rate (rad/s), yaw acceleration (rad/s^2).
    """

    t_s: NDArray[np.float64]
    pos_derivs_m: NDArray[np.float64]
    yaw_derivs: NDArray[np.float64]

    def __post_init__(self) -> None:
        n = self.t_s.shape[0]
        if self.pos_derivs_m.shape != (n, 5, 3) or self.yaw_derivs.shape != (n, 3):
            raise ValueError(
                f"FlatReference shapes: t {self.t_s.shape}, pos {self.pos_derivs_m.shape}, "
                f"yaw {self.yaw_derivs.shape}; expected (n,), (n, 5, 3), (n, 3)"
            )


class Trajectory(Protocol):
    """Anything the controller can follow."""

    @property
    def duration_s(self) -> float:
        """Nominal length (s); the formula continues beyond it."""
        ...

    def evaluate(self, t_s: NDArray[np.float64]) -> FlatReference:
        """Reference at the given times (s from the trajectory's start)."""
        ...


class HeldStart:
    """``inner`` begun ``hold_s`` late: until then its start position at rest (its
    derivatives zero). A pilot holds the start while something the plan needs is not
    known yet (the vehicle's hover thrust, ``offboard.pilots.FlmpcPilot``); ``hold_s`` is
    frozen from then on, so the reference is one function of time over the whole flight."""

    def __init__(self, inner: Trajectory) -> None:
        self.inner = inner
        self.hold_s = 0.0

    @property
    def duration_s(self) -> float:
        return self.inner.duration_s

    def evaluate(self, t_s: NDArray[np.float64]) -> FlatReference:
        if self.hold_s <= 0.0:
            return self.inner.evaluate(t_s)
        shifted = np.asarray(t_s, dtype=np.float64) - self.hold_s
        ref = self.inner.evaluate(np.maximum(shifted, 0.0))
        held = shifted < 0.0
        pos, yaw = ref.pos_derivs_m, ref.yaw_derivs
        if held.any():
            pos, yaw = pos.copy(), yaw.copy()
            pos[held, 1:] = 0.0
            yaw[held, 1:] = 0.0
        return FlatReference(
            t_s=np.asarray(t_s, dtype=np.float64), pos_derivs_m=pos, yaw_derivs=yaw
        )


class StepHorizons:
    """``inner`` evaluated ahead for a flight whose step times are known: step k at
    ``k * period_s``, each step asking for its horizon ``t_k + offsets_s`` (an in-process
    flight). The horizons of ``block_steps`` steps come from one evaluation, a step's
    reference is a view of it: a step's own evaluation of 21 times cost more numpy calls
    than the reference is worth. Any other times (not exactly a step's horizon) are
    evaluated by ``inner``. The figures are ``inner``'s up to the rounding of a product
    of another shape."""

    def __init__(
        self,
        inner: Trajectory,
        period_s: float,
        offsets_s: NDArray[np.float64],
        block_steps: int = 100,
    ) -> None:
        self.inner, self.period_s, self.block_steps = inner, period_s, block_steps
        self._offsets = np.asarray(offsets_s, dtype=np.float64)
        self._first = 0  # the first step of the block held (none yet)
        self._times = np.empty((0, self._offsets.shape[0]))
        self._flat = np.empty((0, self._offsets.shape[0], 18))

    @property
    def duration_s(self) -> float:
        return self.inner.duration_s

    def evaluate(self, t_s: NDArray[np.float64]) -> FlatReference:
        t = np.asarray(t_s, dtype=np.float64)
        k = round(float(t[0]) / self.period_s) if t.ndim == 1 and t.shape[0] > 0 else -1
        if k < 0 or t.shape != self._offsets.shape:
            return self.inner.evaluate(t_s)
        if not self._first <= k < self._first + self._times.shape[0]:
            self._evaluate_block(k)
        i = k - self._first
        if t.tobytes() != self._times[i].tobytes():  # not step k's horizon to the bit
            return self.inner.evaluate(t_s)
        flat = self._flat[i]
        return FlatReference(
            t_s=self._times[i], pos_derivs_m=flat[:, :15].reshape(-1, 5, 3), yaw_derivs=flat[:, 15:]
        )

    def _evaluate_block(self, first: int) -> None:
        steps = np.arange(first, first + self.block_steps, dtype=np.float64) * self.period_s
        times = steps[:, None] + self._offsets  # as a step's t_k + offsets, to the bit
        ref = self.inner.evaluate(times.reshape(-1))
        n = times.size
        flat = np.concatenate((ref.pos_derivs_m.reshape(n, 15), ref.yaw_derivs), axis=1)
        self._first, self._times = first, times
        self._flat = flat.reshape(times.shape[0], times.shape[1], 18)
