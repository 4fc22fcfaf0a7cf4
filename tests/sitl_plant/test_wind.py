"""Wind models: values, determinism and statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from sitl_plant.wind import ConstantWind, GustWind, NoWind, SumOfSinesWind, SumWind, WindModel

PAPER_RUN2 = [[(0.15, math.pi / 100, 0.0), (0.1, 0.2, 0.0), (0.03, 1.0, 0.0)], [], []]


def test_that_every_model_satisfies_the_protocol() -> None:
    models = [
        NoWind(),
        ConstantWind((1, 2, 3)),
        SumOfSinesWind(PAPER_RUN2),
        GustWind((0.1, 0.1, 0.1), 1.0, 0),
    ]
    for model in [*models, SumWind(models)]:
        assert isinstance(model, WindModel)
        value = model.accel_ned(1.0)
        assert isinstance(value, tuple) and len(value) == 3
        assert all(isinstance(v, float) for v in value)


def test_no_wind_and_constant_wind() -> None:
    assert NoWind().accel_ned(5.0) == (0.0, 0.0, 0.0)
    wind = ConstantWind((0.12, -0.08, 0.05))
    assert wind.accel_ned(0.0) == wind.accel_ned(1e4) == (0.12, -0.08, 0.05)
    with pytest.raises(ValueError):
        ConstantWind((1.0, 2.0))


def test_that_sum_of_sines_matches_the_papers_formula() -> None:
    wind = SumOfSinesWind(PAPER_RUN2)
    for t in (0.0, 1.0, 50.0, 73.3):
        dx = 0.15 * math.sin(math.pi * t / 100) + 0.1 * math.sin(0.2 * t) + 0.03 * math.sin(t)
        assert_allclose(wind.accel_ned(t), (dx, 0.0, 0.0), atol=1e-15)
    assert wind.accel_ned(50.0)[0] == pytest.approx(
        0.15 + 0.1 * math.sin(10.0) + 0.03 * math.sin(50.0)
    )


def test_that_sine_phases_apply() -> None:
    wind = SumOfSinesWind([[], [(2.0, 1.0, math.pi / 2)], [(1.0, 0.0, -math.pi / 2)]])
    assert_allclose(wind.accel_ned(0.0), (0.0, 2.0, -1.0), atol=1e-15)
    assert_allclose(wind.accel_ned(math.pi), (0.0, -2.0, -1.0), atol=1e-15)


def test_that_sum_wind_adds_its_models() -> None:
    wind = SumWind([SumOfSinesWind(PAPER_RUN2), ConstantWind((0.0, -0.08, 0.0))])
    t = 12.0
    assert_allclose(
        wind.accel_ned(t), np.add(SumOfSinesWind(PAPER_RUN2).accel_ned(t), (0, -0.08, 0))
    )
    assert SumWind([]).accel_ned(1.0) == (0.0, 0.0, 0.0)


def test_that_gusts_are_deterministic_for_a_seed() -> None:
    times = np.linspace(0.0, 30.0, 777)
    a = GustWind((0.3, 0.2, 0.1), 2.0, seed=42)
    b = GustWind((0.3, 0.2, 0.1), 2.0, seed=42)
    c = GustWind((0.3, 0.2, 0.1), 2.0, seed=43)
    values_a = [a.accel_ned(float(t)) for t in times]
    assert values_a == [b.accel_ned(float(t)) for t in times]
    assert values_a != [c.accel_ned(float(t)) for t in times]


@pytest.mark.parametrize("order", [1, 2])
def test_that_gusts_do_not_depend_on_the_query_order(order: int) -> None:
    times = np.random.default_rng(0).uniform(0.0, 60.0, 500)
    forward = GustWind((0.3, 0.2, 0.1), 1.5, seed=7, order=order)
    shuffled = GustWind((0.3, 0.2, 0.1), 1.5, seed=7, order=order)
    shuffled.accel_ned(59.0)  # jump far ahead first
    values = {float(t): forward.accel_ned(float(t)) for t in np.sort(times)}
    for t in times[::-1]:
        assert shuffled.accel_ned(float(t)) == values[float(t)]


def test_that_gusts_interpolate_linearly_between_grid_samples() -> None:
    wind = GustWind((0.3, 0.2, 0.1), 1.0, seed=1, grid_rate_hz=100.0)
    lo, hi = np.array(wind.accel_ned(2.0)), np.array(wind.accel_ned(2.01))
    assert_allclose(wind.accel_ned(2.0025), lo + 0.25 * (hi - lo), atol=1e-15)
    assert wind.accel_ned(-3.0) == wind.accel_ned(0.0)


@pytest.mark.parametrize("order", [1, 2])
def test_that_gust_statistics_match_sigma_and_correlation_time(order: int) -> None:
    sigma = np.array([0.2, 0.1, 0.05])
    tau = 1.0
    wind = GustWind(tuple(sigma), tau, seed=2024, order=order)
    times = np.arange(0.0, 4000.0, 0.1)
    values = np.array([wind.accel_ned(float(t)) for t in times])
    assert_allclose(values.std(axis=0), sigma, rtol=0.1)
    assert np.all(np.abs(values.mean(axis=0)) < 0.15 * sigma)
    if order == 1:
        # exponential autocorrelation: exp(-1) at a lag of one correlation time
        lag = round(tau / 0.1)
        x = values[:, 0] - values[:, 0].mean()
        rho = float(x[:-lag] @ x[lag:] / (x @ x))
        assert rho == pytest.approx(math.exp(-1.0), abs=0.06)


def test_that_gust_parameters_are_checked() -> None:
    with pytest.raises(ValueError):
        GustWind((0.1, 0.1), 1.0, seed=0)
    with pytest.raises(ValueError):
        GustWind((0.1, 0.1, 0.1), 0.0, seed=0)
    with pytest.raises(ValueError):
        GustWind((0.1, 0.1, 0.1), 1.0, seed=0, order=3)
