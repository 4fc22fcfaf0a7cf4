"""The offboard flight log: rows round-trip through its file, and the latency figures
come from a fixed-size histogram whose quantiles are within a bin of the exact ones."""

import math

import numpy as np
import pytest

from offboard.flight_log import FlightLog, LatencyHistogram
from offboard.pilots import PilotStep
from offboard.setpoints import PositionSetpoint
from offboard.state import VehicleState

BIN_WIDTH = 10 ** (1 / LatencyHistogram.PER_DECADE) - 1.0  # relative width of a bin


@pytest.mark.parametrize("q", [0.01, 0.5, 0.9, 0.99, 0.999])
def test_that_quantiles_are_within_one_bin_of_numpys(q: float) -> None:
    rng = np.random.default_rng(4)
    samples = np.exp(rng.normal(math.log(4e-4), 0.6, 20_000))  # ~0.4 ms, heavy tail
    hist = LatencyHistogram()
    for x in samples:
        hist.add(float(x))
    exact = float(np.quantile(samples, q))
    got = hist.quantile(q)
    assert got is not None
    assert abs(got / exact - 1.0) <= 1.5 * BIN_WIDTH
    assert hist.max_s == pytest.approx(float(samples.max()))


def test_that_an_empty_histogram_has_no_quantile_and_odd_values_land_in_the_end_bins() -> None:
    hist = LatencyHistogram()
    assert hist.quantile(0.5) is None
    for value in (math.nan, -1.0, 0.0, 1e-9, 1e6):
        hist.add(value)
    assert hist.count == 5 and hist.counts[0] == 4 and hist.counts[-1] == 1
    assert len(hist.counts) == LatencyHistogram.BINS  # fixed memory, whatever arrives


def test_that_rows_read_back_as_written_and_only_counts_stay_in_memory() -> None:
    log = FlightLog()
    for k in range(250):
        state = VehicleState(
            0.01 * k, np.full(3, k), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3)
        )
        step = PilotStep(
            PositionSetpoint(np.zeros(3), np.zeros(3), np.zeros(3), 0.0, 0.0), None, np.arange(3.0)
        )
        log.add(state, step, latency_s=1e-4 * (k + 1))
    series = log.series()
    assert log.steps == 250 and log.last_t_s == pytest.approx(2.49)
    np.testing.assert_allclose(series["t_s"], 0.01 * np.arange(250))
    np.testing.assert_allclose(series["pos_m"][:, 1], np.arange(250))
    np.testing.assert_allclose(series["latency_s"], 1e-4 * np.arange(1, 251))
    assert np.isnan(series["thrust_n"]).all()  # no law output
    assert np.isnan(series["thrust_norm"]).all() and np.isnan(series["hover_thrust"]).all()
    median = log.latency.quantile(0.5)
    assert median is not None and abs(median / 0.01255 - 1.0) <= 1.5 * BIN_WIDTH
