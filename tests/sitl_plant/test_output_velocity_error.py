"""The estimator's output velocity error (``sitl_plant.ekf2``, "The output velocity
error"): the hover signature of PX4 SIH's EKF2 in the reference capture, reproduced.

In the capture's AUTO.LOITER hover (10.5-22.5 s after the first LOCAL_POSITION_NED, a
fixed position target at 2.3 m) PX4 holds its own estimate to 0.19 / 0.33 / 0.05 m RMS
(north / east / down) and EKF2's published velocity differs from the rate of change of
its published position by 0.15 / 0.31 / 0.055 m/s RMS (1 s averages), a slow error
(0.03 m/s of it faster than the 1 s average). The figures here are the SITL's, measured
the same way in the same kind of hover, over 60 s instead of 12 s.

Run as a script for the capture's figures (from the tlog) and the SITL's over seeds::

    python tests/sitl_plant/test_output_velocity_error.py [--seeds 0 1 2] [--capture TLOG]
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
from sitl_plant.ekf2.estimator import Estimator  # noqa: E402
from sitl_plant.ekf2.output_error import (  # noqa: E402
    OutputPositionError,
    OutputVelocityError,
    TwoLagError,
)
from sitl_plant.ekf2.spec import EstimatorSpec  # noqa: E402
from sitl_plant.modes import NavState  # noqa: E402
from sitl_plant.sensors import Sensors, SensorSpec  # noqa: E402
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
    assert vehicle.command_takeoff(vehicle.home_alt_m + TAKEOFF_ALTITUDE_M).accepted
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
def test_that_the_hover_reproduces_the_capture_s_signature_within_a_factor_of_two(hover, name):
    # one 12 s capture window against 60 s of one seed: seeds 0-11 measured 0.68-1.34x of
    # the capture per axis (RMS over them: hold 0.171 / 0.319 / 0.052 m, mismatch 0.164 /
    # 0.307 / 0.055 m/s)
    ratio = np.array(getattr(hover, name)) / np.array(getattr(CAPTURE, name))
    assert ((ratio > 0.5) & (ratio < 2.0)).all(), (name, getattr(hover, name))


def test_that_the_error_is_slow_as_the_capture_s(hover):
    # a first-order Gauss-Markov error of the same SD and tau: 0.06 / 0.10-0.11 m/s
    ratio = np.array(hover.fast_mismatch_m_s[:2]) / np.array(CAPTURE.fast_mismatch_m_s[:2])
    assert ((ratio > 0.5) & (ratio < 2.0)).all(), hover.fast_mismatch_m_s


def test_that_without_sensor_noise_the_hover_has_no_velocity_error():
    vehicle = Vehicle(load_airframe("sih-quadx"))
    vehicle.run_until(2.1)
    assert vehicle.command_arm(True).accepted
    assert vehicle.command_takeoff(vehicle.home_alt_m + TAKEOFF_ALTITUDE_M).accepted
    while vehicle.nav_state is not NavState.AUTO_LOITER:
        vehicle.step(0.1)
    assert vehicle.estimator is None
    for _ in range(50):
        vehicle.step(SAMPLE_PERIOD_S)
        nav = vehicle.navigation_state
        assert nav.vel_ned_m_s == tuple(vehicle.plant_state.vel_ned_m_s.tolist())
        assert nav.pos_ned_m == tuple(vehicle.plant_state.pos_ned_m.tolist())


# -- the estimator alone, at rest on PX4 SIH's sensors ------------------------------------

HOME = {"home_lat_deg": 47.397743, "home_lon_deg": 8.545594, "home_alt_m": 489.4}
DT = 0.004
AT_REST = ((0.0, 0.0, -9.81), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))  # f_frd, rates, q
REST_NED = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))  # pos, vel


def _estimators(seeds: list[int | None], seconds: float, in_air_after_s: float = 0.0):
    """Estimators, one per output-error seed, fed the same samples of a vehicle at rest
    (sensor seed 1); per tick the published states of each."""
    sensors = Sensors(SensorSpec(), 1, **HOME)

    def estimator(seed: int | None) -> Estimator:
        return Estimator(
            EstimatorSpec(), DT, home_alt_m=HOME["home_alt_m"],
            mag_field_ned_gauss=sensors.spec.mag_field_ned_gauss,
            earth_rate_ned_rad_s=sensors.earth_rate_ned_rad_s, seed=seed,
        )  # fmt: skip

    estimators = [estimator(seed) for seed in seeds]
    f, rates, q = AT_REST
    states: list[list] = [[] for _ in seeds]
    for k in range(1, round(seconds / DT) + 1):
        t = k * DT
        imu = sensors.imu(t, f, rates, q)
        gps, baro, mag = sensors.sample_slow(t, *REST_NED, q)
        for est, out in zip(estimators, states, strict=True):
            est.in_air = t >= in_air_after_s
            est.update(imu, gps, baro, mag)
            out.append((est.state, est.output_vel_err_ned_m_s, est.output_pos_err_ned_m))
    return estimators, states


def test_that_only_the_published_velocity_and_position_carry_the_errors():
    _, (plain, noisy) = _estimators([None, 3], 20.0)
    for (a, zero, (zero_pos, zero_rate)), (b, err, (pos_err, pos_rate)) in zip(
        plain, noisy, strict=True
    ):
        assert zero == zero_pos == zero_rate == (0.0, 0.0, 0.0)
        assert b.q_wxyz == a.q_wxyz and b.rates_frd_rad_s == a.rates_frd_rad_s
        # the position does not integrate the velocity error; the velocity follows the
        # position's own wander
        np.testing.assert_allclose(np.subtract(b.pos_ned_m, a.pos_ned_m), pos_err, atol=1e-12)
        np.testing.assert_allclose(
            np.subtract(b.vel_ned_m_s, a.vel_ned_m_s), np.add(err, pos_rate), atol=1e-12
        )
    errors = np.array([err for _, err, _ in noisy[round(5.0 / DT) :]])
    assert (np.abs(errors).max(axis=0) > 0.01).all()
    position = np.array([pos for _, _, (pos, _) in noisy[round(5.0 / DT) :]])
    assert (np.abs(position).max(axis=0) > 0.02).all()


def test_that_the_error_is_the_same_for_a_seed_and_another_for_another_seed():
    _, (a, b, c) = _estimators([3, 3, 4], 5.0)
    assert [err for _, err, _ in a] == [err for _, err, _ in b]
    assert [err for _, err, _ in a] != [err for _, err, _ in c]


@pytest.mark.parametrize("kind", ["velocity", "position"])
def test_that_the_error_has_the_spec_s_size_and_correlation(kind):
    spec = EstimatorSpec()
    if kind == "velocity":
        error: TwoLagError = OutputVelocityError(spec, DT, seed=5)
        sd, tau = spec.output_vel_err_sd_m_s, spec.output_vel_err_tau_s
    else:
        error = OutputPositionError(spec, DT, seed=5)
        sd, tau = spec.output_pos_err_sd_m, spec.output_pos_err_tau_s[1]
    samples = np.array([error.step(in_air=True) for _ in range(round(600.0 / DT))])
    np.testing.assert_allclose(samples.std(axis=0), sd, rtol=0.15)
    # two equal first-order lags: correlation (1 + t / tau) exp(-t / tau)
    lag = round(1.0 / DT)
    rho = np.corrcoef(samples[:-lag, 1], samples[lag:, 1])[0, 1]
    assert rho == pytest.approx((1.0 + 1.0 / tau) * np.exp(-1.0 / tau), abs=0.06)


def test_that_the_error_grows_only_in_the_air_and_fades_on_the_ground():
    _, (states,) = _estimators([3], 12.0, in_air_after_s=4.0)
    errors = np.array([err for _, err, _ in states])
    t = np.arange(1, len(errors) + 1) * DT
    assert (errors[t < 4.0] == 0.0).all()  # at rest on the ground: EKF2's 0.04 m/s RMS
    assert np.abs(errors[t > 6.0]).max() > 0.05
    error = OutputVelocityError(EstimatorSpec(), DT, seed=3)
    for _ in range(round(10.0 / DT)):
        error.step(in_air=True)
    in_flight = np.abs(error.value).max()
    for _ in range(round(15.0 / DT)):  # landed: 10 time constants of the two lags
        error.step(in_air=False)
    assert np.abs(error.value).max() < 0.01 * in_flight


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("output_vel_err_sd_m_s", (0.1, -0.1, 0.0)),
        ("output_vel_err_sd_m_s", (0.1, 0.1)),
        ("output_vel_err_sd_m_s", (0.1, float("nan"), 0.0)),
        ("output_vel_err_tau_s", 0.0),
        ("output_vel_err_tau_s", float("inf")),
        ("output_pos_err_sd_m", (0.1, 0.1)),
        ("output_pos_err_sd_m", (0.1, -0.1, 0.0)),
        ("output_pos_err_tau_s", (1.0, 0.0, 1.0)),
        ("output_pos_err_tau_s", (1.0, 1.0, float("nan"))),
    ],
)
def test_that_a_bad_output_error_spec_is_refused(field, value):
    with pytest.raises(ValueError, match=field):
        EstimatorSpec(**{field: value})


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
