"""The baseline flight of ``flmpc run helix-sih --controller px4-position``, flown in
process: the vehicle's own PX4-style position controller tracks the paper's helix (No.3,
10 s ramp from a hover at 5 m) from SET_POSITION_TARGET_LOCAL_NED at 50 Hz.

With sensor noise the controller flies on its estimate, as PX4 flies on EKF2's; real
PX4 SIH measured 0.47 m whole-run 3D RMSE against its own estimate with position,
velocity and acceleration targets (1.21 m with position only). The figures here are
the SITL's, measured the same way (against the estimate the vehicle reports) and
against the truth; the requirement is PX4's within a factor of two. Most of the
difference from the true state is the estimate's error, which comes from the sensors'
accelerometer bias through the estimator (``sitl_plant.sensors``, "The accelerometer
bias"); its size is fitted to the helix capture's estimate-vs-truth spread, checked here.

Run as a script for the figures of several seeds (10-60 s a flight)::

    python tests/sitl_plant/test_baseline_on_estimate.py [--seeds 0 1 2] [--position-only]
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:  # run as a script
    sys.path.insert(0, str(REPO))

from mission.airframes import load_airframe  # noqa: E402
from mission.config import load_mission  # noqa: E402
from mission.trajectories import Relative  # noqa: E402
from mission.trajectory_specs import build_trajectory  # noqa: E402
from offboard import frames  # noqa: E402
from sitl_plant.modes import MainMode, ModeFlag, NavState  # noqa: E402
from sitl_plant.quat import quat_to_euler_zyx  # noqa: E402
from sitl_plant.vehicle import Vehicle  # noqa: E402
from tests.helpers.estimate_errors import (  # noqa: E402
    V3,
    EstimateErrors,
    capture_errors,
    estimate_errors,
)

CUSTOM = int(ModeFlag.CUSTOM_MODE_ENABLED)
SETPOINT_PERIOD_S = 0.02  # 50 Hz, as the PX4 measurement
HOVER_BEFORE_OFFBOARD_S = 3.0


@dataclass(frozen=True)
class BaselineFigures:
    estimate_rmse_m: float  # whole-run 3D RMSE, position the vehicle reports vs reference
    truth_rmse_m: float  # the same against the true position
    estimate_error_rms_m: float  # |estimate - truth| RMS over the flight
    errors: EstimateErrors


def fly_baseline(
    *,
    sensor_noise: bool,
    seed: int = 0,
    position_only: bool = False,
    duration_s: float | None = None,
) -> BaselineFigures:
    """Take off to 5 m, hover, then stream the helix-sih reference as position targets
    (plus velocity and acceleration unless ``position_only``) at 50 Hz in OFFBOARD."""
    mission = load_mission("helix-sih")
    duration = mission.duration_s if duration_s is None else duration_s
    inner = build_trajectory(mission.trajectory, duration)
    vehicle = Vehicle(load_airframe(mission.airframe), sensor_noise=sensor_noise, seed=seed)
    vehicle.run_until(2.1)
    assert vehicle.command_arm(True).accepted
    assert vehicle.command_takeoff(vehicle.origin.alt_m + mission.start.takeoff_altitude_m).accepted
    while vehicle.nav_state is not NavState.AUTO_LOITER:
        vehicle.step(0.1)
        assert vehicle.t_s < 30.0, "no loiter after the takeoff"
    vehicle.step(HOVER_BEFORE_OFFBOARD_S)

    nav = vehicle.navigation_state
    start_enu = frames.ned_to_enu(np.array(nav.pos_ned_m))
    yaw_enu = frames.yaw_ned_to_enu(quat_to_euler_zyx(nav.q_wxyz)[2])
    trajectory = Relative(inner, tuple(float(x) for x in start_enu), yaw_enu)  # type: ignore[arg-type]
    nan3 = (math.nan, math.nan, math.nan)

    def send(t_local: float) -> None:
        ref = trajectory.evaluate(np.array([t_local]))
        pos, vel, acc = (frames.enu_to_ned(ref.pos_derivs_m[0, k]) for k in range(3))
        yaw = frames.yaw_enu_to_ned(float(ref.yaw_derivs[0, 0]))
        if position_only:
            ok = vehicle.set_position_target_local_ned(pos, nan3, nan3, yaw, math.nan)
        else:
            ok = vehicle.set_position_target_local_ned(
                pos, vel, acc, yaw, -float(ref.yaw_derivs[0, 1])
            )
        assert ok

    t0 = vehicle.t_s
    send(0.0)
    assert vehicle.command_set_mode(CUSTOM, MainMode.OFFBOARD, 0).accepted
    est, truth, ref_pos, vel_err = [], [], [], []
    steps = round(duration / SETPOINT_PERIOD_S)
    for k in range(steps):
        send(vehicle.t_s - t0)
        vehicle.step(SETPOINT_PERIOD_S)
        t_local = vehicle.t_s - t0
        est.append(vehicle.navigation_state.pos_ned_m)
        truth.append(vehicle.plant_state.pos_ned_m.tolist())
        vel_err.append(
            np.subtract(vehicle.navigation_state.vel_ned_m_s, vehicle.plant_state.vel_ned_m_s)
        )
        ref = trajectory.evaluate(np.array([t_local])).pos_derivs_m[0, 0]
        ref_pos.append(frames.enu_to_ned(ref))
        if k % 50 == 0:
            assert vehicle.nav_state is NavState.OFFBOARD, "left OFFBOARD"
    e, r, tr = np.array(est), np.array(ref_pos), np.array(truth)

    def rmse(pos: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.sum((pos - r) ** 2, axis=1))))

    return BaselineFigures(
        estimate_rmse_m=rmse(e),
        truth_rmse_m=rmse(tr),
        estimate_error_rms_m=float(np.sqrt(np.mean(np.sum((e - tr) ** 2, axis=1)))),
        errors=estimate_errors(SETPOINT_PERIOD_S, e - tr, np.array(vel_err)),
    )


# Real PX4 SIH (v1.18 development), measured against its own estimate (docs/sitl-vehicle.md,
# "Sensor noise and the estimator")
PX4_PVA_RMSE_M = 0.47
PX4_POSITION_ONLY_RMSE_M = 1.21


@pytest.fixture(scope="module")
def perfect() -> BaselineFigures:
    return fly_baseline(sensor_noise=False)


def test_the_baseline_on_the_true_state_tracks_the_helix_to_a_seventh_of_a_metre(perfect):
    assert perfect.estimate_rmse_m == pytest.approx(perfect.truth_rmse_m, abs=1e-9)
    assert 0.12 < perfect.truth_rmse_m < 0.16  # flmpc run: 0.137 m


@pytest.fixture(scope="module")
def noisy() -> BaselineFigures:
    return fly_baseline(sensor_noise=True, seed=0)


def test_the_baseline_flying_on_its_estimate_tracks_within_a_factor_of_two_of_px4(perfect, noisy):
    # measured: 0.371-0.425 m against the estimate over seeds 0-3 (PX4: 0.47 m)
    assert PX4_PVA_RMSE_M / 2.0 < noisy.estimate_rmse_m < PX4_PVA_RMSE_M * 2.0
    # the estimate's errors reach the tracking, against the estimate and more so the truth
    # (0.495-0.569 m over seeds 0-3)
    assert noisy.estimate_rmse_m > perfect.estimate_rmse_m + 0.1
    assert noisy.truth_rmse_m > noisy.estimate_rmse_m


# The capture's (``test_that_the_capture_s_figures_are_the_csv_s``): estimate - truth over
# 100 s of OFFBOARD, N / E / D
CAPTURE = EstimateErrors(
    position_std_m=(0.070, 0.199, 0.282),
    velocity_rms_m_s=(0.089, 0.288, 0.159),
    position_tau_s=(2.88, 3.16, 5.88),
    velocity_not_position_rate_m_s=(0.085, 0.262, 0.117),
)


def test_that_the_capture_s_figures_are_the_csv_s():
    measured = capture_errors()
    for name in ("position_std_m", "velocity_rms_m_s", "velocity_not_position_rate_m_s"):
        np.testing.assert_allclose(getattr(measured, name), getattr(CAPTURE, name), atol=6e-4)
    np.testing.assert_allclose(measured.position_tau_s, CAPTURE.position_tau_s, atol=0.041)


@pytest.fixture(scope="module")
def noisy_again() -> BaselineFigures:
    return fly_baseline(sensor_noise=True, seed=1)


def test_that_the_estimate_errs_in_flight_as_ekf2_on_sih(noisy, noisy_again):
    # One 100 s flight against another: the spread of the spread is large (seeds 0-5
    # measured 0.63-1.45x of the capture per figure, their RMS 0.94-1.03x). Asked: each
    # seed's position std and velocity RMS within 0.6-1.6x of the capture's per axis,
    # and the RMS of seeds 0 and 1 within 25 % (measured 0.88-1.06x)
    flights = [noisy.errors, noisy_again.errors]
    for name in ("position_std_m", "velocity_rms_m_s"):
        capture = np.array(getattr(CAPTURE, name))
        each = np.array([getattr(f, name) for f in flights]) / capture
        assert ((each > 0.6) & (each < 1.6)).all(), (name, each)
        both = np.sqrt(np.mean(np.array([getattr(f, name) for f in flights]) ** 2, axis=0))
        np.testing.assert_allclose(both, capture, rtol=0.25, err_msg=name)


def test_that_the_estimate_s_error_is_as_slow_as_ekf2_s_and_its_velocity_not_its_position_s_rate(
    noisy, noisy_again
):
    # not fitted: the accelerometer bias's 3 s and the filter's gains set them
    for f in (noisy.errors, noisy_again.errors):
        tau = np.array(f.position_tau_s) / np.array(CAPTURE.position_tau_s)
        assert ((tau > 0.5) & (tau < 2.0)).all(), f.position_tau_s
        mismatch = np.array(f.velocity_not_position_rate_m_s)
        assert (mismatch / np.array(CAPTURE.velocity_not_position_rate_m_s) > 0.5).all()
        # most of the velocity error is not the position error's rate, as in the capture
        assert (mismatch > 0.7 * np.array(f.velocity_rms_m_s)).all(), (mismatch, f.velocity_rms_m_s)


def test_the_baseline_with_position_targets_only_lags_by_about_a_metre_as_px4():
    noisy = fly_baseline(sensor_noise=True, seed=0, position_only=True)
    # measured: 1.108-1.170 m over seeds 0-3; MPC_XY_P / MPC_Z_P 0.95 / 1 m/s per m:
    # 1 m/s of climb alone lags 1 m
    assert PX4_POSITION_ONLY_RMSE_M / 2.0 < noisy.estimate_rmse_m < PX4_POSITION_ONLY_RMSE_M * 2.0
    assert PX4_POSITION_ONLY_RMSE_M * 0.8 < noisy.estimate_rmse_m < PX4_POSITION_ONLY_RMSE_M * 1.1


def _describe(e: EstimateErrors) -> str:
    def fmt(v: V3) -> str:
        return "/".join(f"{x:.3f}" for x in v)

    return (
        f"position std {fmt(e.position_std_m)} m, velocity RMS {fmt(e.velocity_rms_m_s)} m/s, "
        f"position 1/e {fmt(e.position_tau_s)} s, velocity not the position's rate "
        f"{fmt(e.velocity_not_position_rate_m_s)} m/s"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--position-only", action="store_true")
    args = parser.parse_args(argv)
    kind = "position only" if args.position_only else "position + velocity + acceleration"
    print(f"capture: {_describe(capture_errors())}")
    perfect = fly_baseline(sensor_noise=False, position_only=args.position_only)
    print(f"{kind}; true state: RMSE {perfect.truth_rmse_m:.3f} m")
    rows = []
    for seed in args.seeds:
        f = fly_baseline(sensor_noise=True, seed=seed, position_only=args.position_only)
        rows.append((f.estimate_rmse_m, f.truth_rmse_m, f.estimate_error_rms_m))
        print(
            f"seed {seed}: RMSE vs estimate {f.estimate_rmse_m:.3f} m, vs truth "
            f"{f.truth_rmse_m:.3f} m, |estimate - truth| RMS {f.estimate_error_rms_m:.3f} m, "
            f"per axis N / E / D: {_describe(f.errors)}"
        )
    mean = np.mean(rows, axis=0)
    print(
        f"mean: vs estimate {mean[0]:.3f} m, vs truth {mean[1]:.3f} m, estimate error {mean[2]:.3f} m"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
