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
