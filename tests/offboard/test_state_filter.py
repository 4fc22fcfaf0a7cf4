"""The law's velocity: the position's rate of change below the filter's bandwidth, the
velocity estimate above it (offboard.state_filter)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.state import VehicleState
from offboard.state_filter import StateFilterParams, VelocityFromPosition

LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


def _state(t: float, pos: np.ndarray, vel: np.ndarray) -> VehicleState:
    return VehicleState(t, pos, vel, LEVEL, np.zeros(3))


def test_that_a_velocity_consistent_with_the_position_passes_unchanged() -> None:
    f = VelocityFromPosition(4.0)
    worst = 0.0
    for k in range(2000):  # a 0.5 Hz circle of 2 m, sampled at 100 Hz
        t = 0.01 * k
        w = math.pi
        pos = np.array([2.0 * math.cos(w * t), 2.0 * math.sin(w * t), 0.5 * t])
        vel = np.array([-2.0 * w * math.sin(w * t), 2.0 * w * math.cos(w * t), 0.5])
        out = f.filter(_state(t, pos, vel))
        worst = max(worst, float(np.abs(out.vel_m_s - vel).max()))
        assert out.pos_m is pos  # position untouched
    assert worst < 0.01 * 2.0 * math.pi  # under 1 % of the speed (the samples' linear hold)


def test_that_a_slow_velocity_error_the_position_does_not_show_is_taken_out() -> None:
    bandwidth = 4.0
    f = VelocityFromPosition(bandwidth)
    bias = np.array([0.3, -0.2, 0.05])  # EKF2's published velocity error, slowly varying
    for k in range(1000):  # hovering in place for 10 s
        out = f.filter(_state(0.01 * k, np.zeros(3), bias))
    # a first-order high-pass: the bias decays at the bandwidth, gone after 40 time constants
    np.testing.assert_allclose(out.vel_m_s, bias * math.exp(-bandwidth * 9.99), atol=1e-9)


def test_that_off_non_finite_and_repeated_samples_are_passed_through() -> None:
    state = _state(0.0, np.zeros(3), np.array([1.0, 0.0, 0.0]))
    assert VelocityFromPosition(0.0).filter(state) is state
    f = VelocityFromPosition(4.0)
    f.filter(state)
    bad = _state(0.01, np.array([math.nan, 0.0, 0.0]), np.zeros(3))
    assert f.filter(bad) is bad  # the law's own fault handling sees it
    again = f.filter(_state(0.0, np.zeros(3), np.array([5.0, 0.0, 0.0])))
    np.testing.assert_array_equal(again.vel_m_s, [1.0, 0.0, 0.0])  # the same sample's output


def test_that_the_bandwidth_is_validated() -> None:
    from mission.schema import ConfigError, build

    with pytest.raises(ConfigError, match="velocity_bandwidth_rad_s"):
        build(StateFilterParams, {"velocity_bandwidth_rad_s": -1.0})
