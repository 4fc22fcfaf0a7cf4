"""The simulated sensors (sitl_plant.sensors) against PX4 SIH's noise and rates."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_plant.geodetic import GeodeticOrigin
from sitl_plant.sensors import (
    EARTH_RATE_RAD_S,
    MAG_NED_GAUSS,
    NoiseStream,
    Sensors,
    SensorSpec,
    altitude_from_pressure_pa,
    pressure_pa_at_altitude,
)

HOME = GeodeticOrigin(lat_deg=47.397743, lon_deg=8.545594, alt_m=489.4)
DT = 0.004  # the vehicle's 250 Hz control tick, SIH's IMU rate
LEVEL = (1.0, 0.0, 0.0, 0.0)
G = 9.81


def _quiet(**changes: object) -> SensorSpec:
    """A spec without noise (for the deterministic parts)."""
    base = dict(
        accel_noise_m_s2=0.0, gyro_noise_rad_s=0.0, gps_pos_noise_ne_m=0.0, gps_pos_noise_d_m=0.0,
        gps_vel_noise_m_s=(0.0, 0.0, 0.0), baro_noise_pa=0.0, mag_noise_gauss=(0.0, 0.0, 0.0),
        accel_bias_sd_m_s2=(0.0, 0.0, 0.0),
    )  # fmt: skip
    base.update(changes)
    return SensorSpec(**base)  # type: ignore[arg-type]


def _fly_still(sensors: Sensors, seconds: float, pos=(1.0, -2.0, -5.0), vel=(0.5, 0.0, -0.2)):
    imu, gps, baro, mag = [], [], [], []
    for k in range(1, round(seconds / DT) + 1):
        t = k * DT
        imu.append(sensors.imu(t, (0.0, 0.0, -G), (0.0, 0.0, 0.0), LEVEL))
        g, b, m = sensors.sample_slow(t, pos, vel, LEVEL)
        gps += g
        baro += b
        mag += m
    return imu, gps, baro, mag


SIH_SENSORS = SensorSpec(accel_bias_sd_m_s2=(0.0, 0.0, 0.0))  # SIH's: white noise only


@pytest.fixture(scope="module")
def still_flight():
    return _fly_still(Sensors(SIH_SENSORS, 11, HOME), 120.0)


def test_that_the_imu_noise_has_sih_s_standard_deviation_per_sample(still_flight):
    imu, _, _, _ = still_flight
    accel = np.array([s.accel_frd_m_s2 for s in imu])
    gyro = np.array([s.gyro_frd_rad_s for s in imu])
    n = len(imu)
    assert n == 30_000
    # std of a std estimate: 1/sqrt(2n) = 0.4 %
    np.testing.assert_allclose(accel.std(axis=0), 0.1, rtol=0.02)
    np.testing.assert_allclose(gyro.std(axis=0), 0.01, rtol=0.02)
    np.testing.assert_allclose(accel.mean(axis=0), (0.0, 0.0, -G), atol=4 * 0.1 / math.sqrt(n))
    # white: consecutive samples uncorrelated
    for axis in range(3):
        x = accel[:, axis] - accel[:, axis].mean()
        assert abs(np.corrcoef(x[:-1], x[1:])[0, 1]) < 0.03


def test_that_the_gps_comes_at_8_hz_with_sih_s_white_noise(still_flight):
    _, gps, _, _ = still_flight
    assert len(gps) == pytest.approx(120 * 8, abs=1)
    times = np.array([s.t_s for s in gps])
    assert np.diff(times).mean() == pytest.approx(0.125, abs=1e-3)
    assert np.diff(times).max() < 0.125 + DT + 1e-9
    pos = np.array([s.pos_ned_m for s in gps]) - (1.0, -2.0, -5.0)
    vel = np.array([s.vel_ned_m_s for s in gps]) - (0.5, 0.0, -0.2)
    # 960 samples: a std within 10 % (4.5 sigma)
    np.testing.assert_allclose(pos.std(axis=0), (0.2, 0.2, 0.5), rtol=0.1)
    np.testing.assert_allclose(vel.std(axis=0), (0.06, 0.077, 0.158), rtol=0.1)
    np.testing.assert_allclose(pos.mean(axis=0), 0.0, atol=4 * 0.5 / math.sqrt(len(gps)))
    for axis in range(3):
        assert abs(np.corrcoef(pos[:-1, axis], pos[1:, axis])[0, 1]) < 0.15
    # the WGS-84 fields agree with the NED ones, and the accuracies are what SIH reports
    first = gps[0]
    assert first.alt_m == pytest.approx(HOME.alt_m - first.pos_ned_m[2])
    north = math.radians(first.lat_deg - HOME.lat_deg) * 6371000.0
    assert north == pytest.approx(first.pos_ned_m[0], abs=1e-6)
    assert (first.eph_m, first.epv_m, first.sacc_m_s) == (0.9, 1.78, 0.4)
    assert first.arrival_t_s == first.t_s  # SIH: no delay


def test_that_the_baro_and_the_magnetometer_have_their_rates_and_noise(still_flight):
    _, _, baro, mag = still_flight
    assert len(baro) == pytest.approx(120 * 20, abs=1)
    pressure = np.array([b.pressure_pa for b in baro])
    assert pressure.std() == pytest.approx(1.0, rel=0.1)
    assert pressure.mean() == pytest.approx(pressure_pa_at_altitude(489.4 + 5.0), abs=0.1)
    alt = np.array([b.altitude_m for b in baro])
    assert alt.mean() == pytest.approx(494.4, abs=0.01)  # about 0.09 m per Pa at 500 m
    assert 0.07 < alt.std() < 0.11
    # published at SENS_MAG_RATE 15 Hz as the mean of the 50 Hz samples since the last
    assert len(mag) == pytest.approx(120 * 15, abs=2)
    field = np.array([m.field_frd_gauss for m in mag])
    np.testing.assert_allclose(field.mean(axis=0), MAG_NED_GAUSS, atol=0.002)
    expected = np.array((0.02, 0.02, 0.03)) / math.sqrt(50.0 / 15.0)
    np.testing.assert_allclose(field.std(axis=0), expected, rtol=0.15)


def test_that_the_gyro_senses_the_earth_rotation_and_the_mag_rotates_with_the_body():
    sensors = Sensors(_quiet(), 0, HOME)
    yaw = math.radians(90.0)
    q = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    sample = sensors.imu(DT, (0.0, 0.0, -G), (0.1, 0.0, 0.0), q)
    lat = math.radians(HOME.lat_deg)
    # facing east: body x east, body y south; earth rate NED (cos, 0, -sin) * omega
    expected = (0.1, -EARTH_RATE_RAD_S * math.cos(lat), -EARTH_RATE_RAD_S * math.sin(lat))
    np.testing.assert_allclose(sample.gyro_frd_rad_s, expected, atol=1e-12)
    assert sample.accel_frd_m_s2 == (0.0, 0.0, -G)
    for k in range(2, 40):
        sensors.imu(k * DT, (0.0, 0.0, -G), (0.0, 0.0, 0.0), q)
        sensors.sample_slow(k * DT, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), q)
    assert sensors.latest_mag is not None
    bn, be, bd = MAG_NED_GAUSS
    np.testing.assert_allclose(sensors.latest_mag.field_frd_gauss, (be, -bn, bd), atol=1e-12)
    assert not SensorSpec(earth_rate=False).earth_rate


def test_that_a_gps_delay_holds_each_fix_back_with_its_true_timestamp():
    sensors = Sensors(_quiet(gps_delay_s=0.1), 0, HOME)
    arrivals = []
    for k in range(1, 300):
        t = k * DT
        gps, _, _ = sensors.sample_slow(t, (t, 0.0, 0.0), (1.0, 0.0, 0.0), LEVEL)
        arrivals += [(t, s) for s in gps]
    assert arrivals
    for t, sample in arrivals:
        assert t - sample.t_s == pytest.approx(0.1, abs=DT)
        assert sample.pos_ned_m[0] == pytest.approx(sample.t_s)  # measured when stamped


def test_that_the_isa_conversion_round_trips():
    for alt in (-100.0, 0.0, 489.4, 3000.0):
        assert altitude_from_pressure_pa(pressure_pa_at_altitude(alt)) == pytest.approx(
            alt, abs=1e-6
        )
    assert pressure_pa_at_altitude(0.0) == pytest.approx(101325.0)


def test_that_noise_is_reproducible_for_a_seed_and_differs_between_seeds():
    a, b, c = (NoiseStream(seed, 1) for seed in (5, 5, 6))
    first = [a.normal() for _ in range(5000)] + list(a.normal3(1.0, 2.0, 3.0))
    assert first == [b.normal() for _ in range(5000)] + list(b.normal3(1.0, 2.0, 3.0))
    assert first != [c.normal() for _ in range(5003)]
    # streams of one seed are independent of each other
    assert NoiseStream(5, 1).normal() != NoiseStream(5, 2).normal()
    one = _fly_still(Sensors(SensorSpec(), 3, HOME), 2.0)
    two = _fly_still(Sensors(SensorSpec(), 3, HOME), 2.0)
    assert one == two


def test_that_the_accelerometer_bias_has_the_spec_s_size_and_correlation_time():
    spec = _quiet(accel_bias_sd_m_s2=SensorSpec().accel_bias_sd_m_s2)
    sensors = Sensors(spec, 2, HOME)
    every = _fly_still(sensors, 1800.0)[0]
    imu = every[0::5]  # every 20 ms: 90 000 samples
    bias = np.array([s.accel_frd_m_s2 for s in imu]) - (0.0, 0.0, -G)
    # 1800 s is 600 correlation times: the SD's estimate is good to about 6 %
    np.testing.assert_allclose(bias.std(axis=0), spec.accel_bias_sd_m_s2, rtol=0.12)
    lag = round(spec.accel_bias_tau_s / (5 * DT))  # first order: exp(-1) after tau
    rho = [np.corrcoef(bias[:-lag, i], bias[lag:, i])[0, 1] for i in range(3)]
    np.testing.assert_allclose(rho, math.exp(-1.0), atol=0.08)
    # the bias is the sensors' state, and a seed draws it again
    last = np.subtract(every[-1].accel_frd_m_s2, (0.0, 0.0, -G))
    np.testing.assert_allclose(last, sensors.accel_bias_frd_m_s2, atol=1e-12)
    again = _fly_still(Sensors(spec, 2, HOME), 10.0)[0][0::5]
    assert again == imu[: len(again)]
    other = _fly_still(Sensors(spec, 3, HOME), 10.0)[0][0::5]
    assert other[-1].accel_frd_m_s2 != again[-1].accel_frd_m_s2


def test_that_a_bad_spec_is_refused():
    for sd in ((0.1, 0.1), (0.1, -0.1, 0.0), (0.1, math.nan, 0.0)):
        with pytest.raises(ValueError, match="accel_bias_sd_m_s2"):
            SensorSpec(accel_bias_sd_m_s2=sd)  # type: ignore[arg-type]
    for tau in (0.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="accel_bias_tau_s"):
            SensorSpec(accel_bias_tau_s=tau)
    with pytest.raises(ValueError, match="gps_rate_hz"):
        SensorSpec(gps_rate_hz=0.0)
    with pytest.raises(ValueError, match="gps_delay_s"):
        SensorSpec(gps_delay_s=-0.1)
