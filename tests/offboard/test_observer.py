"""The disturbance observer converges to a constant disturbance at its designed rate."""

import math

import numpy as np
import pytest

from offboard.observer import DisturbanceObserver


@pytest.mark.parametrize("dt", [0.01, 0.05])
def test_that_the_estimate_follows_the_first_order_design(dt: float) -> None:
    bandwidth = 2.0
    observer = DisturbanceObserver(bandwidth)
    wind = np.array([0.12, -0.08, 0.05])
    acc_nominal = np.array([0.3, 0.0, -0.2])
    v = np.zeros(3)
    for k in range(201):
        t = k * dt
        # Nominal acceleration changes linearly with time; the velocity integrates it plus d.
        a_now = acc_nominal * (1.0 + t)
        estimate = observer.update(t, v, a_now)
        expected = wind * (1.0 - math.exp(-bandwidth * t))
        np.testing.assert_allclose(estimate, expected, atol=1e-12)
        a_next = acc_nominal * (1.0 + t + dt)
        v = v + dt * (0.5 * (a_now + a_next) + wind)


def test_that_a_nonpositive_bandwidth_is_refused() -> None:
    with pytest.raises(ValueError):
        DisturbanceObserver(0.0)
