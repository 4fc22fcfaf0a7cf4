"""Estimate minus truth over a flight, per axis, as the PX4 SIH helix capture is measured
(``tests/data/px4-sih/px4-sih-helix-estimate-vs-truth.csv``): the figures the SITL's
estimator is held to (``sitl_plant.sensors``, "The accelerometer bias")."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

HELIX_CAPTURE = (
    Path(__file__).resolve().parents[1] / "data" / "px4-sih" / "px4-sih-helix-estimate-vs-truth.csv"
)
PX4_OFFBOARD_NAV_STATE = 14
V3 = tuple[float, float, float]
MISMATCH_AVERAGE_S = 1.0


@dataclass(frozen=True)
class EstimateErrors:
    """Estimate minus truth over a flight, per axis N / E / D."""

    position_std_m: V3
    velocity_rms_m_s: V3
    position_tau_s: V3  # where the position error's autocorrelation falls to 1/e
    # the velocity error less the position error's rate (1 s means, RMS): how far the
    # estimated velocity is not the rate of change of the estimated position
    velocity_not_position_rate_m_s: V3


def _v3(values: np.ndarray) -> V3:
    a, b, c = (float(x) for x in values)
    return a, b, c


def estimate_errors(
    period_s: float, position_m: np.ndarray, velocity_m_s: np.ndarray
) -> EstimateErrors:
    """The figures of ``(n, 3)`` series of estimate minus truth sampled every ``period_s``."""
    centred = position_m - position_m.mean(axis=0)
    taus = []
    for axis in range(3):
        x = centred[:, axis]
        correlation = np.correlate(x, x, "full")[len(x) - 1 :]
        taus.append(period_s * float(np.argmax(correlation < correlation[0] / np.e)))
    kernel = np.full(
        round(MISMATCH_AVERAGE_S / period_s), 1.0 / round(MISMATCH_AVERAGE_S / period_s)
    )
    raw = velocity_m_s - np.gradient(position_m, period_s, axis=0)
    edge = len(kernel)
    mean = np.column_stack([np.convolve(raw[:, i], kernel, "same") for i in range(3)])[edge:-edge]
    return EstimateErrors(
        position_std_m=_v3(position_m.std(axis=0)),
        velocity_rms_m_s=_v3(np.sqrt(np.mean(velocity_m_s**2, axis=0))),
        position_tau_s=_v3(np.array(taus)),
        velocity_not_position_rate_m_s=_v3(np.sqrt(np.mean(mean**2, axis=0))),
    )


def capture_errors() -> EstimateErrors:
    """The helix capture's, over its OFFBOARD part (25 Hz)."""
    capture = np.genfromtxt(HELIX_CAPTURE, delimiter=",", names=True)
    offboard = capture["nav_state"] == PX4_OFFBOARD_NAV_STATE
    pos = np.column_stack([capture[f"est_{a}"] - capture[f"truth_{a}"] for a in "xyz"])[offboard]
    vel = np.column_stack([capture[f"est_v{a}"] - capture[f"truth_v{a}"] for a in "xyz"])[offboard]
    period = float(np.median(np.diff(capture["t_s"][offboard])))
    return estimate_errors(period, pos, vel)
