"""The EKF2-like estimator (sitl_plant.ekf2) on PX4 SIH's simulated sensors.

The sensors are fed a kinematically exact flight (attitude from the thrust direction, the
gyro the rotation between samples, the accelerometer the specific force), so every error
is the estimator's. They carry SIH's white noise, not the accelerometer bias the vehicle
adds (``SensorSpec.accel_bias_sd_m_s2``, measured in ``test_estimate_in_flight.py``): the
figures here are the filter's own."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from sitl_plant.ekf2.estimator import Estimator
from sitl_plant.ekf2.spec import EstimatedState, EstimatorSpec
from sitl_plant.geodetic import GeodeticOrigin
from sitl_plant.quat import quat_to_euler_zyx
from sitl_plant.sensors import GpsSample, Sensors, SensorSpec

HOME = GeodeticOrigin(lat_deg=47.397743, lon_deg=8.545594, alt_m=489.4)
DT = 0.004
G = 9.81  # the vehicle's gravity (the estimator uses PX4's 9.80665: its accel bias absorbs it)

SIH_SENSORS = SensorSpec(accel_bias_sd_m_s2=(0.0, 0.0, 0.0))  # SIH's: white noise only

# truth(t) -> position, velocity, acceleration (NED)
Motion = Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]]


def hover(t: float):
    return np.array([1.0, -2.0, -5.0]), np.zeros(3), np.zeros(3)


def swinging(t: float):
    """At rest for 5 s, then a 2 m swing north-east and a 1 m bob, from rest."""
    tau = max(0.0, t - 5.0)
    w = 2.0 * math.pi / 12.0
    c, s = math.cos(w * tau), math.sin(w * tau)
    amp = np.array([2.0, 1.5, 1.0])
    pos = np.array([0.0, 0.0, -5.0]) + amp * (1.0 - c)
    return pos, amp * w * s, amp * w * w * c * (tau > 0.0)


def _attitude(acc: np.ndarray, yaw: float) -> np.ndarray:
    f = acc - (0.0, 0.0, G)  # specific force, NED
    bz = -f / np.linalg.norm(f)
    xc = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    by = np.cross(bz, xc)
    by /= np.linalg.norm(by)
    return np.column_stack([np.cross(by, bz), by, bz])  # body -> NED


def _quat(r: np.ndarray) -> tuple[float, float, float, float]:
    w = math.sqrt(max(0.0, 1.0 + r[0, 0] + r[1, 1] + r[2, 2])) / 2.0
    x = math.copysign(
        math.sqrt(max(0.0, 1.0 + r[0, 0] - r[1, 1] - r[2, 2])) / 2.0, r[2, 1] - r[1, 2]
    )
    y = math.copysign(
        math.sqrt(max(0.0, 1.0 - r[0, 0] + r[1, 1] - r[2, 2])) / 2.0, r[0, 2] - r[2, 0]
    )
    z = math.copysign(
        math.sqrt(max(0.0, 1.0 - r[0, 0] - r[1, 1] + r[2, 2])) / 2.0, r[1, 0] - r[0, 1]
    )
    return w, x, y, z


def _rotation_vector(r: np.ndarray) -> np.ndarray:
    angle = math.acos(min(1.0, max(-1.0, (np.trace(r) - 1.0) / 2.0)))
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return axis * (0.5 if angle < 1e-9 else angle / (2.0 * math.sin(angle)))


def fly(
    motion: Motion,
    seconds: float,
    *,
    seed: int = 1,
    yaw: float = 0.4,
    accel_bias=(0.0, 0.0, 0.0),
    spec: EstimatorSpec | None = None,
    sensor_spec: SensorSpec | None = None,
    inject: Callable[[float, list[GpsSample]], list[GpsSample]] | None = None,
):
    """Truth and estimate every 10 ms: (t, pos err, vel err, tilt err, heading err) rows."""
    sensors = Sensors(sensor_spec or SIH_SENSORS, seed, HOME)
    est = Estimator(
        spec or EstimatorSpec(), DT, home_alt_m=HOME.alt_m,
        mag_field_ned_gauss=sensors.spec.mag_field_ned_gauss,
        earth_rate_ned_rad_s=sensors.earth_rate_ned_rad_s,
    )  # fmt: skip
    rows = []
    r_prev = _attitude(motion(0.0)[2], yaw)
    for k in range(1, round(seconds / DT) + 1):
        t = k * DT
        pos, vel, acc = motion(t)
        r = _attitude(acc, yaw)
        q = _quat(r)
        rates = _rotation_vector(r_prev.T @ r) / DT
        r_prev = r
        f_body = r.T @ (acc - (0.0, 0.0, G)) + np.array(accel_bias)
        imu = sensors.imu(t, tuple(f_body.tolist()), tuple(rates.tolist()), q)
        p, v = tuple(pos.tolist()), tuple(vel.tolist())
        gps, baro, mag = sensors.sample_slow(t, p, v, q)
        if inject is not None:
            gps = inject(t, gps)
        est.update(imu, gps, baro, mag)
        if est.aligned and k % 5 == 0:
            s: EstimatedState = est.state
            heading = quat_to_euler_zyx(s.q_wxyz)[2]
            t_heading = quat_to_euler_zyx(q)[2]
            # tilt error: the angle between the estimated and the true body z
            dz = np.array(_body_z(s.q_wxyz)) - r[:, 2]
            tilt = 2.0 * math.asin(min(1.0, float(np.linalg.norm(dz)) / 2.0))
            rows.append(
                (t, *(np.array(s.pos_ned_m) - pos), *(np.array(s.vel_ned_m_s) - vel), tilt,
                 (heading - t_heading + math.pi) % (2 * math.pi) - math.pi)
            )  # fmt: skip
    return np.array(rows), est


def _body_z(q):
    w, x, y, z = q
    return 2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)


def _rms(rows: np.ndarray, after_s: float, cols) -> np.ndarray:
    sel = rows[:, 0] >= after_s
    return np.sqrt(np.mean(rows[sel][:, cols] ** 2, axis=0))


@pytest.fixture(scope="module")
def swing():
    return fly(swinging, 90.0)


def test_that_the_estimate_converges_and_tracks_a_swinging_flight(swing):
    rows, est = swing
    pos = _rms(rows, 20.0, [1, 2, 3])
    vel = _rms(rows, 20.0, [4, 5, 6])
    tilt, heading = _rms(rows, 20.0, [7, 8])
    # GPS 0.2 / 0.5 m and 0.06-0.16 m/s of white noise, filtered
    assert (pos[:2] < 0.12).all() and pos[2] < 0.2, pos
    assert (vel < 0.06).all(), vel
    assert tilt < 0.004, tilt  # rad
    assert heading < 0.02, heading
    # every measurement fused, none rejected at EKF2's gates
    assert est.fusions["gps_pos"] == pytest.approx(2 * 90 * 8, rel=0.02)
    assert est.fusions["baro"] == pytest.approx(90 * 20, rel=0.02)
    assert est.fusions["mag"] == pytest.approx(90 * 15, rel=0.02)
    assert sum(est.rejections.values()) == 0


def test_that_the_estimate_starts_level_at_the_gps_fix_and_improves(swing):
    rows, _ = swing
    first = rows[rows[:, 0] < 1.0]
    # the first second: aligned from the accelerometer and the magnetometer, at the GPS fix
    assert np.sqrt(np.mean(first[:, 7] ** 2)) < 0.01
    assert np.abs(first[:, 1:3]).max() < 1.0
    early = _rms(rows, 0.0, [1, 2, 3])
    assert (_rms(rows, 20.0, [1, 2, 3]) <= early + 1e-9).all()


def test_that_the_output_runs_ahead_of_the_delayed_fusion_horizon(swing):
    _, est = swing
    core_t, _, _, _ = est.core_state
    # EKF2_DELAY_MAX 0.2 s behind the newest IMU sample, in whole EKF2 predictions
    assert 90.0 - core_t == pytest.approx(0.2, abs=0.012 + 1e-9)


def test_that_an_accelerometer_bias_is_learned():
    rows, est = fly(hover, 90.0, accel_bias=(0.0, 0.0, 0.15), seed=4)
    # the 0.15 m/s^2 bias, less the gravity the estimator assumes too low (9.80665 < 9.81)
    assert est.accel_bias_frd_m_s2[2] == pytest.approx(0.15 - (G - 9.80665), abs=0.04)
    assert _rms(rows, 60.0, [6])[0] < 0.05  # vertical velocity
    assert _rms(rows, 60.0, [3])[0] < 0.3


def test_that_a_gps_outlier_is_rejected_by_the_innovation_gate():
    def outlier(t: float, gps: list[GpsSample]) -> list[GpsSample]:
        if gps and 30.0 <= t < 30.13:
            g = gps[0]
            return [g._replace(pos_ned_m=(g.pos_ned_m[0] + 50.0, g.pos_ned_m[1], g.pos_ned_m[2]))]
        return gps

    rows, est = fly(hover, 40.0, inject=outlier)
    assert est.rejections["gps_pos"] >= 1
    after = rows[(rows[:, 0] > 30.0) & (rows[:, 0] < 32.0)]
    assert np.abs(after[:, 1]).max() < 0.3  # north position not dragged towards +50 m


def test_that_the_estimator_is_deterministic_for_a_seed():
    a, _ = fly(swinging, 8.0, seed=9)
    b, _ = fly(swinging, 8.0, seed=9)
    c, _ = fly(swinging, 8.0, seed=10)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_that_a_bad_spec_is_refused():
    with pytest.raises(ValueError, match="tau_vel_s"):
        EstimatorSpec(tau_vel_s=-1.0)
