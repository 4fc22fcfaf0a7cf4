"""The estimate in a hover against the hover signature of PX4 SIH's EKF2 in the reference
capture: its velocity is not the rate of change of its position.

In the capture's AUTO.LOITER hover (10.5-22.5 s after the first LOCAL_POSITION_NED, a
fixed position target at 2.3 m) PX4 holds its own estimate to 0.19 / 0.33 / 0.05 m RMS
(north / east / down) and EKF2's published velocity differs from the rate of change of
its published position by 0.15 / 0.31 / 0.055 m/s RMS (1 s averages), a slow error
(0.03 m/s of it faster than the 1 s average). The figures here are the SITL's, measured
the same way in the same kind of hover, over 60 s instead of 12 s. The error comes from
the accelerometer bias of ``sitl_plant.sensors`` through the estimator's fusion, fitted to
the helix flight (``test_estimate_in_flight.py``), not to this hover.

Run as a script for the capture's figures (from the tlog) and the SITL's over seeds::

    python tests/sitl_plant/test_estimate_in_hover.py [--seeds 0 1 2] [--capture TLOG]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:  # run as a script
    sys.path.insert(0, str(REPO))

from mission.airframes import load_airframe  # noqa: E402
from sitl_plant.modes import NavState  # noqa: E402
from sitl_plant.vehicle import Vehicle  # noqa: E402

CAPTURE_TLOG = REPO / "tests" / "data" / "px4-sih" / "px4-reference.tlog"
CAPTURE_HOVER_S = (10.5, 22.5)  # AUTO.LOITER, s after the first LOCAL_POSITION_NED
SAMPLE_PERIOD_S = 0.05  # the capture's telemetry (~30 Hz) resampled at 20 Hz
MISMATCH_AVERAGE_S = 1.0
TAKEOFF_ALTITUDE_M = 2.5  # the capture's MIS_TAKEOFF_ALT
SETTLE_IN_LOITER_S = 0.75  # the capture's window starts 0.75 s into AUTO.LOITER
HOVER_S = 60.0


@dataclass(frozen=True)
class HoverSignature:
    """RMS per axis (N, E, D) over a fixed-setpoint hover, all against the estimate."""

    hold_m: tuple[float, float, float]  # position target - estimated position
    mismatch_m_s: tuple[float, float, float]  # 1 s mean of (est. velocity - d/dt est. position)
    fast_mismatch_m_s: tuple[float, float, float]  # the mismatch less its 1 s mean


# The capture's, by ``signature`` (``test_that_the_capture_figures_are_the_tlog_s``)
CAPTURE = HoverSignature(
    hold_m=(0.186, 0.327, 0.047),
    mismatch_m_s=(0.148, 0.307, 0.055),
    fast_mismatch_m_s=(0.036, 0.030, 0.008),
)


def _rms3(x: np.ndarray) -> tuple[float, float, float]:
    n, e, d = np.sqrt(np.mean(x**2, axis=0)).tolist()
    return n, e, d


def signature(
    pos: np.ndarray, vel: np.ndarray, target: np.ndarray, window: np.ndarray
) -> HoverSignature:
    """The hover signature of ``(n, 3)`` NED series sampled every ``SAMPLE_PERIOD_S``,
    over the samples selected by ``window`` (the moving mean runs over the whole series)."""
    raw = vel - np.gradient(pos, SAMPLE_PERIOD_S, axis=0)
    kernel = np.full(round(MISMATCH_AVERAGE_S / SAMPLE_PERIOD_S), SAMPLE_PERIOD_S)
    mean = np.column_stack([np.convolve(raw[:, i], kernel, "same") for i in range(3)])
    return HoverSignature(
        hold_m=_rms3((target - pos)[window]),
        mismatch_m_s=_rms3(mean[window]),
        fast_mismatch_m_s=_rms3((raw - mean)[window]),
    )


def capture_signature(tlog: Path) -> HoverSignature:
    """The signature of the capture's hover, from LOCAL_POSITION_NED (estimate) and
    POSITION_TARGET_LOCAL_NED (target) of PX4 (system 1)."""
    from pymavlink import mavutil

    link = mavutil.mavlink_connection(str(tlog), dialect="common")
    kinds = ["LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED"]
    estimate, target = [], []
    while (msg := link.recv_match(type=kinds)) is not None:
        if msg.get_srcSystem() != 1:
            continue
        t = msg.time_boot_ms / 1e3
        if msg.get_type() == "LOCAL_POSITION_NED":
            estimate.append((t, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz))
        elif np.isfinite(msg.x):
            target.append((t, msg.x, msg.y, msg.z))
    est, tgt = np.array(estimate), np.array(target)
    t0 = est[0, 0]
    t = np.arange(0.0, est[-1, 0] - t0, SAMPLE_PERIOD_S)

    def resample(rows: np.ndarray, columns: range) -> np.ndarray:
        return np.column_stack([np.interp(t, rows[:, 0] - t0, rows[:, k]) for k in columns])

    start, end = CAPTURE_HOVER_S
    return signature(
        resample(est, range(1, 4)), resample(est, range(4, 7)), resample(tgt, range(1, 4)),
        (t > start) & (t < end),
    )  # fmt: skip


def hover_signature(seed: int, hover_s: float = HOVER_S) -> HoverSignature:
    """Take off to 2.5 m with sensor noise, then hover ``hover_s`` in AUTO.LOITER as the
    capture does; the signature of that hover."""
    vehicle = Vehicle(load_airframe("sih-quadx"), sensor_noise=True, seed=seed)
    vehicle.run_until(2.1)
    assert vehicle.command_arm(True).accepted
    assert vehicle.command_takeoff(vehicle.origin.alt_m + TAKEOFF_ALTITUDE_M).accepted
    while vehicle.nav_state is not NavState.AUTO_LOITER:
        vehicle.step(0.1)
        assert vehicle.t_s < 30.0, "no loiter after the takeoff"
    vehicle.step(SETTLE_IN_LOITER_S)
    margin = round(MISMATCH_AVERAGE_S / SAMPLE_PERIOD_S)  # the moving mean's edges
    pos, vel, target = [], [], []
    for _ in range(round(hover_s / SAMPLE_PERIOD_S) + 2 * margin):
        vehicle.step(SAMPLE_PERIOD_S)
        nav = vehicle.navigation_state
        sp = vehicle.position_target
        assert sp is not None and vehicle.nav_state is NavState.AUTO_LOITER
        pos.append(nav.pos_ned_m)
        vel.append(nav.vel_ned_m_s)
        target.append(sp.pos_ned_m)
    window = np.zeros(len(pos), dtype=bool)
    window[margin:-margin] = True
    return signature(np.array(pos), np.array(vel), np.array(target), window)


@pytest.fixture(scope="module")
def hover() -> HoverSignature:
    return hover_signature(seed=0)


def test_that_the_capture_figures_are_the_tlog_s():
    measured = capture_signature(CAPTURE_TLOG)
    for name in ("hold_m", "mismatch_m_s", "fast_mismatch_m_s"):
        np.testing.assert_allclose(getattr(measured, name), getattr(CAPTURE, name), atol=6e-4)


@pytest.mark.parametrize("name", ["hold_m", "mismatch_m_s"])
def test_that_the_hover_has_the_capture_s_signature_north_and_east_and_more_of_it_down(hover, name):
    # one 12 s capture window (about four correlation times) against 60 s of one seed;
    # seeds 0-3 measured hold 0.075-0.115 / 0.211-0.321 / 0.104-0.184 m, mismatch
    # 0.074-0.103 / 0.190-0.287 / 0.106-0.179 m/s: 0.40-0.98x of the capture north and
    # east (asked: 0.4-2.5x), 1.9-3.9x down (asked: under 4x; the error is fitted to the
    # helix flight, where EKF2's velocity is 0.117 m/s down from its position's rate, not
    # to this hover's 0.055). Without the accelerometer bias: 0.045 / 0.042-0.047 /
    # 0.036-0.048 m, 0.035-0.050 m/s (0.24x north and east)
    ratio = np.array(getattr(hover, name)) / np.array(getattr(CAPTURE, name))
    assert ((ratio > 0.4) & (ratio < (2.5, 2.5, 4.0))).all(), (name, getattr(hover, name))


def test_that_the_error_is_slow_as_the_capture_s(hover):
    # seeds 0-3: 0.030-0.035 / 0.036-0.039 m/s (the filter's own, the bias is slower)
    ratio = np.array(hover.fast_mismatch_m_s[:2]) / np.array(CAPTURE.fast_mismatch_m_s[:2])
    assert ((ratio > 0.5) & (ratio < 2.0)).all(), hover.fast_mismatch_m_s


def test_that_without_sensor_noise_the_hover_has_no_velocity_error():
    vehicle = Vehicle(load_airframe("sih-quadx"))
    vehicle.run_until(2.1)
    assert vehicle.command_arm(True).accepted
    assert vehicle.command_takeoff(vehicle.origin.alt_m + TAKEOFF_ALTITUDE_M).accepted
    while vehicle.nav_state is not NavState.AUTO_LOITER:
        vehicle.step(0.1)
    assert vehicle.estimator is None
    for _ in range(50):
        vehicle.step(SAMPLE_PERIOD_S)
        nav = vehicle.navigation_state
        assert nav.vel_ned_m_s == tuple(vehicle.plant_state.vel_ned_m_s.tolist())
        assert nav.pos_ned_m == tuple(vehicle.plant_state.pos_ned_m.tolist())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--capture", type=Path, default=CAPTURE_TLOG)
    parser.add_argument("--hover-s", type=float, default=HOVER_S)
    args = parser.parse_args(argv)

    def show(label: str, s: HoverSignature) -> None:
        def fmt(v: tuple[float, float, float]) -> str:
            return " / ".join(f"{x:.3f}" for x in v)

        print(
            f"{label}: hold {fmt(s.hold_m)} m, mismatch {fmt(s.mismatch_m_s)} m/s, "
            f"faster than 1 s {fmt(s.fast_mismatch_m_s)} m/s"
        )

    if args.capture.exists():
        show("capture (12 s)", capture_signature(args.capture))
    for seed in args.seeds:
        show(f"seed {seed} ({args.hover_s:g} s)", hover_signature(seed, args.hover_s))
    return 0


if __name__ == "__main__":
    sys.exit(main())
