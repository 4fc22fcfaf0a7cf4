"""StepHorizons: a flight's step horizons evaluated a block at a time."""

from __future__ import annotations

import numpy as np

from mission.trajectories import Helix
from offboard.reference import FlatReference, StepHorizons

PERIOD_S = 0.01
OFFSETS_S = 0.05 * np.arange(21, dtype=np.float64)


class CountingTrajectory:
    """A helix that counts the times it is asked for."""

    def __init__(self) -> None:
        self.helix = Helix(radius_m=2.0, angular_rate_rad_s=0.5, climb_rate_m_s=0.1)
        self.calls: list[int] = []

    @property
    def duration_s(self) -> float:
        return self.helix.duration_s

    def evaluate(self, t_s: np.ndarray) -> FlatReference:
        self.calls.append(len(t_s))
        return self.helix.evaluate(t_s)


def assert_close(a: FlatReference, b: FlatReference) -> None:
    assert np.array_equal(a.t_s, b.t_s)
    np.testing.assert_allclose(a.pos_derivs_m, b.pos_derivs_m, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(a.yaw_derivs, b.yaw_derivs, rtol=1e-12, atol=1e-12)


def test_that_a_steps_horizon_is_the_trajectorys_from_one_evaluation_per_block() -> None:
    inner = CountingTrajectory()
    table = StepHorizons(inner, PERIOD_S, OFFSETS_S, block_steps=50)
    for k in range(120):  # three blocks: 0-49, 50-99, 100-149
        times = np.float64(k * PERIOD_S) + OFFSETS_S  # as the law asks at step k
        assert_close(table.evaluate(times), inner.helix.evaluate(times))
    assert inner.calls == [50 * 21] * 3


def test_that_times_other_than_a_steps_horizon_are_the_trajectorys_own() -> None:
    inner = CountingTrajectory()
    table = StepHorizons(inner, PERIOD_S, OFFSETS_S, block_steps=50)
    off_grid = np.float64(3 * PERIOD_S + 1e-6) + OFFSETS_S
    one_time = np.array([0.3])
    for times in (off_grid, one_time):
        ref = table.evaluate(times)
        expected = inner.helix.evaluate(times)
        assert np.array_equal(ref.pos_derivs_m, expected.pos_derivs_m)
        assert np.array_equal(ref.yaw_derivs, expected.yaw_derivs)
    assert inner.calls[-1] == 1 and 21 in inner.calls
    assert table.duration_s == inner.duration_s
