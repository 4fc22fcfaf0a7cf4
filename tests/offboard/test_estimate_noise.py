"""Whether the state is a noisy estimate, measured from the residual of its position
against its velocity (offboard.estimate_noise), and what the law does with it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mission.trajectories import Waypoint
from offboard.controller import FLMPCController, ObservedLaw
from offboard.controller_params import ControllerParams, MpcParams
from offboard.estimate_noise import EstimateNoise, EstimateNoiseParams
from offboard.model import VehicleModel
from offboard.pilots import FlmpcPilot
from offboard.setpoints import SetpointMode
from offboard.state import VehicleState

LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
RATE_HZ = 100.0
MODEL = VehicleModel(2.0, (1.25, 1.25, 2.5), 0.0, 64.0, (3.4, 3.4, 0.39))  # the paper's
# The SITL's estimate (PX4 SIH's noisy sensors through the EKF2-like estimator) gave a
# residual of 3.5-5e-3 m RMS (3D) on the paper campaign's No.3; white position noise of
# 1.5e-3 m per axis gives sqrt(2 * 3) * 1.5e-3 = 3.7e-3 m.
SITL_POSITION_NOISE_M = 1.5e-3


def _state(t: float, pos: np.ndarray, vel: np.ndarray) -> VehicleState:
    return VehicleState(t, pos, vel, LEVEL, np.zeros(3))


def _helix(t: float, w: float = math.pi / 10.0) -> tuple[np.ndarray, np.ndarray]:
    """The paper's helix (No.3), true position and velocity at ``t``; ``w`` its rate."""
    s, c = math.sin(w * t), math.cos(w * t)
    return np.array([s, -1.0 + c, t + s]), np.array([w * c, -w * s, 1.0 + w * c])


def test_that_a_clean_helix_never_counts_as_noisy() -> None:
    params = EstimateNoiseParams()
    for w in (math.pi / 10.0, 2.0 * math.pi):  # the paper's helix, and one 20 times as fast
        noise = EstimateNoise(params)
        worst = 0.0
        for k in range(int(60 * RATE_HZ)):
            assert not noise.update(_state(k / RATE_HZ, *_helix(k / RATE_HZ, w)))
            worst = max(worst, noise.rms_m)
        # the trapezoid's error, dt^3 / 12 times a jerk of w^3 (at 2 pi rad/s: 2e-5 m)
        assert worst < (1.0 / RATE_HZ) ** 3 / 12.0 * w**3 * math.sqrt(3.0) + 1e-12
        assert worst < 0.2 * params.threshold_m


def test_that_white_noise_of_the_sitl_level_counts_as_noisy_within_two_samples() -> None:
    rng = np.random.default_rng(7)
    noise = EstimateNoise(EstimateNoiseParams())
    verdicts = []
    for k in range(int(20 * RATE_HZ)):
        pos, vel = _helix(k / RATE_HZ)
        noisy_pos = pos + rng.normal(0.0, SITL_POSITION_NOISE_M, 3)
        verdicts.append(noise.update(_state(k / RATE_HZ, noisy_pos, vel)))
    assert verdicts.index(True) <= 2  # the first residual is the second sample's
    assert all(verdicts[2:])  # and it stays noisy
    rms_3d = math.sqrt(6.0) * SITL_POSITION_NOISE_M
    assert noise.rms_m == pytest.approx(rms_3d, rel=0.25)  # 0.5 s of samples: +-~20 %


def test_that_the_verdict_holds_for_a_while_after_the_noise_stops_then_clears() -> None:
    params = EstimateNoiseParams()
    rng = np.random.default_rng(11)
    noise = EstimateNoise(params)
    cleared_at = None
    for k in range(int(20 * RATE_HZ)):
        t = k / RATE_HZ
        pos, vel = _helix(t)
        if t < 10.0:
            pos = pos + rng.normal(0.0, SITL_POSITION_NOISE_M, 3)
        if not noise.update(_state(t, pos, vel)) and t > 1.0 and cleared_at is None:
            cleared_at = t
    assert cleared_at is not None
    # The mean square decays from (3.7e-3)^2 to (clear_fraction * threshold)^2 = (1e-4)^2
    # with the 0.5 s time constant: 0.5 ln(1369) = 3.6 s after the last noisy sample.
    expected = 10.0 + params.time_constant_s * math.log(
        (math.sqrt(6.0) * SITL_POSITION_NOISE_M / (params.clear_fraction * params.threshold_m)) ** 2
    )
    assert cleared_at == pytest.approx(expected, abs=0.6)


def test_that_a_gap_repeated_and_non_finite_samples_are_not_differenced() -> None:
    noise = EstimateNoise(EstimateNoiseParams())
    assert not noise.update(_state(0.0, np.zeros(3), np.zeros(3)))
    # a second later, 1 m away at rest: a lost link, not an inconsistency
    assert not noise.update(_state(1.0, np.array([1.0, 0.0, 0.0]), np.zeros(3)))
    assert not noise.update(_state(1.0, np.array([5.0, 0.0, 0.0]), np.zeros(3)))  # same t
    assert not noise.update(_state(1.01, np.array([math.nan, 0.0, 0.0]), np.zeros(3)))
    assert not noise.update(_state(1.02, np.array([1.0, 0.0, 0.0]), np.zeros(3)))
    assert noise.mean_square_m2 == 0.0


@pytest.mark.parametrize(
    ("key", "value"),
    [("threshold_m", 0.0), ("clear_fraction", 1.0), ("time_constant_s", -1.0)],
)
def test_that_the_detector_settings_are_validated(key: str, value: float) -> None:
    from mission.schema import ConfigError, build

    with pytest.raises(ConfigError, match=key):
        build(EstimateNoiseParams, {key: value})


def _law(inner_loop: bool, noisy_weight: float | None) -> FLMPCController:
    params = ControllerParams(mpc=MpcParams(weight_snap_noisy_estimate=noisy_weight))
    return FLMPCController(MODEL, params, Waypoint((0.0, 0.0, 5.0)), inner_loop=inner_loop)


def _first_snap(law: FLMPCController) -> np.ndarray:
    # hovering 5 mm off a waypoint: the clean plan asks for 2 m/s^4, inside its bound
    return law.update(_state(0.0, np.array([0.005, -0.005, 5.0]), np.zeros(3))).V[:2]


def test_that_a_noisy_estimate_lowers_the_plans_snap_through_an_inner_loop_only() -> None:
    clean = _first_snap(_law(True, 0.03))
    assert np.all(np.abs(clean) < 0.5 * _law(True, 0.03).bounds.snap_horizontal_max_m_s4)
    noisy_law = _law(True, 0.03)
    noisy_law.set_estimate_noisy(True)
    noisy = _first_snap(noisy_law)
    assert np.all(np.abs(noisy) < 0.5 * np.abs(clean))  # 30 times the weight on snap
    # back to clean: the clean plan again
    noisy_law.set_estimate_noisy(False)
    np.testing.assert_array_equal(_first_snap(noisy_law), clean)
    # unset, or without an inner loop (torque setpoints), the verdict changes nothing
    for inner_loop, weight in ((True, None), (False, 0.03)):
        law = _law(inner_loop, weight)
        law.set_estimate_noisy(True)
        np.testing.assert_array_equal(_first_snap(law), _first_snap(_law(inner_loop, weight)))


def test_that_the_pilot_measures_the_estimate_it_is_given_only_where_the_law_acts() -> None:
    rng = np.random.default_rng(3)
    pilot = FlmpcPilot(_law(True, 0.03), MODEL, SetpointMode.ATTITUDE, 0.0)
    assert pilot.noise is not None
    for k in range(5):
        pos, vel = _helix(k / RATE_HZ)
        pilot.step(_state(k / RATE_HZ, pos + rng.normal(0.0, SITL_POSITION_NOISE_M, 3), vel))
    assert pilot.noise.noisy
    assert pilot.controller.mpc is _law_planner(pilot.controller, noisy=True)
    assert FlmpcPilot(_law(True, None), MODEL, SetpointMode.ATTITUDE, 0.0).noise is None


def _law_planner(law: ObservedLaw, noisy: bool) -> object:
    assert isinstance(law, FLMPCController)
    return law.planners.by_state[False, noisy]
