"""Simulated sensors with PX4 SIH's noise: IMU, GPS, barometer, magnetometer.

What PX4 v1.18 SITL with the SIH quadrotor (airframe 10040) feeds its estimator, as in
the PX4 build of the reference capture (``tests/data/px4-sih``, March 2026):

- IMU (``simulator_sih/sih.cpp``, ``reconstruct_sensors_signals``): every simulation step
  (250 Hz: ``min(IMU_GYRO_RATEMAX 800, IMU_INTEG_RATE 250)``), accelerometer = specific
  force + white noise of 0.1 m/s^2 per axis and sample, gyroscope = body rate + the
  earth's rotation + white noise of 0.01 rad/s per axis and sample. Measured on the
  capture's HIGHRES_IMU at rest (after PX4's 30 Hz / 40 Hz low-pass filters): 0.065 m/s^2
  and 0.0072 rad/s, as these densities give.
- Accelerometer bias (not SIH's: the model of the error that makes EKF2's estimate wander
  in flight, fitted to the helix capture, see "The accelerometer bias" below): a
  first-order Gauss-Markov process per body axis added to the specific force.
- GPS (``sensor_gps_sim``, before PX4 PR #26697 made it a Gauss-Markov process): every
  125 ms (8 Hz), the true position + white noise of 0.2 m north and east and 0.5 m down,
  the true velocity + white noise of (0.06, 0.077, 0.158) m/s; it reports eph 0.9 m,
  epv 1.78 m, speed accuracy 0.4 m/s (the estimator sizes its observation noise on
  these). The sample is timestamped with the true time (no delay: PX4 SIH sets
  ``EKF2_GPS_DELAY`` 0, as the capture's parameters show); ``gps_delay_s`` adds a
  transport delay for experiments. Measured at rest on the capture: 0.23 / 0.15 / 0.42 m.
- Barometer (``sensor_baro_sim``): every 50 ms (20 Hz), ISA pressure at the true
  altitude + about 1 Pa of Gaussian noise (0.09 m at 500 m AMSL).
- Magnetometer (``sensor_mag_sim``): every 20 ms (50 Hz), the earth field rotated into
  the body + white noise of (0.02, 0.02, 0.03) gauss; PX4's sensors module publishes it
  at ``SENS_MAG_RATE`` (15 Hz) as the mean of the samples since the last publication.
- Distance sensor: SIH's is noise-free (the true height over the ground), so the
  vehicle keeps reading the true height for it.

The accelerometer bias. SIH's accelerometer is unbiased, yet in the helix capture
(``px4-sih-helix-estimate-vs-truth.csv``, 100 s in OFFBOARD) EKF2's estimate wanders from
SIH's truth by 0.070 / 0.199 / 0.282 m (std, N / E / D) with velocity errors of 0.089 /
0.288 / 0.159 m/s RMS, the velocity error mostly not the position error's rate (0.085 /
0.262 / 0.117 m/s of it, 1 s means) and slow (autocorrelation 1/e at 2.8 / 2.6 / 4.2 s
for the velocity, 2.9 / 3.2 / 5.9 s for the position); this estimator on white sensor
noise alone errs 0.053 / 0.054 / 0.071 m and 0.03 m/s. Where the real error enters PX4 the
captures cannot tell. What reproduces its signature through EKF2's own fusion is an
acceleration error the filter's tuning cannot follow: a bias of ``accel_bias_sd_m_s2``
(0.05 / 0.18 / 0.05 m/s^2 per body axis, forward / right / down) correlated over
``accel_bias_tau_s`` (3 s), where ``EKF2_ACC_B_NOISE`` (0.003 m/s^3) lets EKF2 learn a
bias over minutes. EKF2 takes most of a horizontal change for a tilt (the capture's
hover had a roll error of about 30 mrad that EKF2 did not see) and the rest for a velocity
change, which the GPS velocity (observation noise 0.4 m/s) corrects slowly while the GPS
position holds the position: the velocity drifts from the truth more than the position
does. Only the three SDs are fitted (to the flight's spread); the correlation times and
the velocity-vs-position signature follow from the filter. It acts whenever the sensors
do (the alignment on the ground absorbs the bias of the moment into its tilt).

Noise comes from seeded, independent streams (one per sensor, numpy PCG64 from
``(seed, stream)``), drawn in batches and handed out as floats: a run is reproducible for
a seed, and the per-tick cost stays at a few list reads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from sitl_plant.geodetic import GeodeticOrigin, lat_lon_alt_from_ned
from sitl_plant.quat import Quat, qrotate_inverse

V3 = tuple[float, float, float]

__all__ = [
    "EARTH_RATE_RAD_S",
    "MAG_NED_GAUSS",
    "BaroSample",
    "GpsSample",
    "ImuSample",
    "MagSample",
    "NoiseStream",
    "SensorSpec",
    "Sensors",
    "altitude_from_pressure_pa",
    "pressure_pa_at_altitude",
]

EARTH_RATE_RAD_S = 7.2921150e-5  # PX4 CONSTANTS_EARTH_SPIN_RATE
# Earth magnetic field at the default home (Zurich), NED, gauss (reference HIGHRES_IMU)
MAG_NED_GAUSS: V3 = (0.216, 0.008, 0.424)
_BATCH = 2048
_EARTH_RATE_REFRESH = 5  # ticks between updates of the earth rate in the body
_NOTHING: tuple[list, list, list] = ([], [], [])  # type: ignore[type-arg]


class NoiseStream:
    """Standard normal samples from one seeded stream, handed out one float at a time.

    ``NoiseStream(seed, stream)``: numpy PCG64 seeded with ``(seed, stream)``, so the
    streams of one seed are independent and each is the same sequence on every run."""

    __slots__ = ("_buffer", "_index", "_rng")

    def __init__(self, seed: int, stream: int) -> None:
        self._rng = np.random.Generator(np.random.PCG64([int(seed) & 0xFFFFFFFF, int(stream)]))
        self._buffer: list[float] = []
        self._index = 0

    def normal(self) -> float:
        """The next N(0, 1) sample."""
        i = self._index
        buffer = self._buffer
        if i >= len(buffer):
            buffer = self._buffer = self._rng.standard_normal(_BATCH).tolist()
            i = 0
        self._index = i + 1
        return buffer[i]

    def normal3(self, sx: float, sy: float, sz: float) -> V3:
        """Three samples scaled by the standard deviations ``sx, sy, sz``."""
        i = self._index
        buffer = self._buffer
        if i + 3 > len(buffer):
            buffer = self._buffer = buffer[i:] + self._rng.standard_normal(_BATCH).tolist()
            i = 0
        self._index = i + 3
        return buffer[i] * sx, buffer[i + 1] * sy, buffer[i + 2] * sz


@dataclass(frozen=True)
class SensorSpec:
    """Noise (standard deviations per sample), rates and reported accuracies; the
    defaults are PX4 SIH's (see the module docstring)."""

    accel_noise_m_s2: float = 0.1
    gyro_noise_rad_s: float = 0.01
    accel_bias_sd_m_s2: V3 = (0.05, 0.18, 0.05)  # steady-state SD per body axis F, R, D
    accel_bias_tau_s: float = 3.0  # its correlation time
    earth_rate: bool = True  # the gyroscope senses the earth's rotation (SIH adds it)
    gps_rate_hz: float = 8.0
    gps_pos_noise_ne_m: float = 0.2
    gps_pos_noise_d_m: float = 0.5
    gps_vel_noise_m_s: V3 = (0.06, 0.077, 0.158)
    gps_delay_s: float = 0.0  # transport delay; the sample keeps its true timestamp
    gps_eph_m: float = 0.9  # what the receiver reports (sensor_gps eph, epv, s_variance)
    gps_epv_m: float = 1.78
    gps_sacc_m_s: float = 0.4
    baro_rate_hz: float = 20.0
    baro_noise_pa: float = 1.0
    mag_rate_hz: float = 50.0
    mag_publish_rate_hz: float = 15.0  # SENS_MAG_RATE: the mean of the samples since the last
    mag_noise_gauss: V3 = (0.02, 0.02, 0.03)
    mag_field_ned_gauss: V3 = MAG_NED_GAUSS

    def __post_init__(self) -> None:
        for name in ("gps_rate_hz", "baro_rate_hz", "mag_rate_hz", "mag_publish_rate_hz"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not self.gps_delay_s >= 0.0:
            raise ValueError(f"gps_delay_s must be >= 0, got {self.gps_delay_s!r}")
        sd = self.accel_bias_sd_m_s2
        if len(sd) != 3 or not all(0.0 <= x < math.inf for x in sd):
            raise ValueError(
                f"accel_bias_sd_m_s2 must be three finite values >= 0 (F, R, D), got {sd!r}"
            )
        if not 0.0 < self.accel_bias_tau_s < math.inf:
            raise ValueError(
                f"accel_bias_tau_s must be finite and > 0, got {self.accel_bias_tau_s!r}"
            )


class ImuSample(NamedTuple):
    t_s: float
    accel_frd_m_s2: V3
    gyro_frd_rad_s: V3


class GpsSample(NamedTuple):
    """A GPS fix: ``t_s`` when it was measured (its timestamp), ``arrival_t_s`` when the
    autopilot gets it; position as NED (m, from the vehicle's origin) and as WGS-84."""

    t_s: float
    arrival_t_s: float
    pos_ned_m: V3
    vel_ned_m_s: V3
    lat_deg: float
    lon_deg: float
    alt_m: float
    eph_m: float
    epv_m: float
    sacc_m_s: float


class BaroSample(NamedTuple):
    t_s: float
    pressure_pa: float
    altitude_m: float  # AMSL, from the pressure by the ISA (as PX4's vehicle_air_data)


class MagSample(NamedTuple):
    t_s: float
    field_frd_gauss: V3


def pressure_pa_at_altitude(alt_amsl_m: float) -> float:
    """ISA troposphere pressure (Pa), as ``sensor_baro_sim``: 288 K at MSL, 6.5 K/km."""
    t_local = 288.0 - 0.0065 * alt_amsl_m
    return 101325.0 / (288.0 / t_local) ** 5.256


def altitude_from_pressure_pa(pressure_pa: float) -> float:
    """Inverse of ``pressure_pa_at_altitude`` (m AMSL)."""
    return (288.0 - 288.0 / (101325.0 / pressure_pa) ** (1.0 / 5.256)) / 0.0065


class Sensors:
    """The vehicle's sensors (``SensorSpec``), sampled on the control tick.

    Call ``imu`` once per control tick (the IMU rate) and ``sample_slow`` on the same
    tick; the latter takes the GPS / baro / mag samples that fall due and returns them
    (each list empty most ticks). ``latest_*`` hold the newest sample of each for
    telemetry. GPS fixes are in WGS-84 around ``origin`` (``sitl_plant.geodetic``).
    """

    def __init__(
        self,
        spec: SensorSpec,
        seed: int,
        origin: GeodeticOrigin,
    ) -> None:
        self.spec = spec
        self._imu_noise = NoiseStream(seed, 1)
        self._gps_noise = NoiseStream(seed, 2)
        self._baro_noise = NoiseStream(seed, 3)
        self._mag_noise = NoiseStream(seed, 4)
        self._bias_noise = NoiseStream(seed, 5)
        # the bias starts from its steady-state distribution (it is there at power-on)
        self.accel_bias_frd_m_s2: V3 = self._bias_noise.normal3(*spec.accel_bias_sd_m_s2)
        self._bias_dt_s = math.nan  # the IMU period the decay below is for
        self._bias_decay = 1.0
        self._bias_drive: V3 = (0.0, 0.0, 0.0)
        self._last_imu_t_s = 0.0
        self.origin = origin
        lat = math.radians(origin.lat_deg)
        # earth rotation in NED at the home latitude
        self._earth_rate_ned: V3 = (
            (EARTH_RATE_RAD_S * math.cos(lat), 0.0, -EARTH_RATE_RAD_S * math.sin(lat))
            if spec.earth_rate
            else (0.0, 0.0, 0.0)
        )
        self._earth_body: V3 = (0.0, 0.0, 0.0)
        self._earth_countdown = 0
        self._gps_period = 1.0 / spec.gps_rate_hz
        self._baro_period = 1.0 / spec.baro_rate_hz
        self._mag_period = 1.0 / spec.mag_rate_hz
        self._mag_publish_period = 1.0 / spec.mag_publish_rate_hz
        self._next_gps_s = self._gps_period
        self._next_baro_s = self._baro_period
        self._next_mag_s = self._mag_period
        self._next_mag_publish_s = self._mag_publish_period
        self._next_any_s = min(self._next_gps_s, self._next_baro_s, self._next_mag_s)
        self._mag_sum = [0.0, 0.0, 0.0]
        self._mag_count = 0
        self._gps_in_flight: list[GpsSample] = []
        self.latest_imu: ImuSample | None = None
        self.latest_gps: GpsSample | None = None
        self.latest_baro: BaroSample | None = None
        self.latest_mag: MagSample | None = None

    @property
    def earth_rate_ned_rad_s(self) -> V3:
        return self._earth_rate_ned

    def _step_accel_bias(self, t_s: float) -> V3:
        """The accelerometer bias after the time since the last IMU sample (a first-order
        Gauss-Markov step, exact for that interval)."""
        dt = t_s - self._last_imu_t_s
        self._last_imu_t_s = t_s
        if dt <= 0.0:
            return self.accel_bias_frd_m_s2
        if dt != self._bias_dt_s:
            a = math.exp(-dt / self.spec.accel_bias_tau_s)
            k = math.sqrt(1.0 - a * a)
            sx, sy, sz = self.spec.accel_bias_sd_m_s2
            self._bias_dt_s, self._bias_decay, self._bias_drive = dt, a, (k * sx, k * sy, k * sz)
        a = self._bias_decay
        wx, wy, wz = self._bias_noise.normal3(*self._bias_drive)
        bx, by, bz = self.accel_bias_frd_m_s2
        bias = self.accel_bias_frd_m_s2 = (a * bx + wx, a * by + wy, a * bz + wz)
        return bias

    def imu(self, t_s: float, specific_force_frd: V3, rates_frd: V3, q_wxyz: Quat) -> ImuSample:
        """Accelerometer and gyroscope now (true specific force + the accelerometer bias,
        rates plus the earth's rotation, each + white noise)."""
        spec = self.spec
        bx, by, bz = self._step_accel_bias(t_s)
        sa, sg = spec.accel_noise_m_s2, spec.gyro_noise_rad_s
        nx, ny, nz = self._imu_noise.normal3(sa, sa, sa)
        gx, gy, gz = self._imu_noise.normal3(sg, sg, sg)
        fx, fy, fz = specific_force_frd
        wx, wy, wz = rates_frd
        if spec.earth_rate:
            # the earth's rotation in the body, refreshed every few ticks (7e-5 rad/s)
            self._earth_countdown -= 1
            if self._earth_countdown <= 0:
                self._earth_countdown = _EARTH_RATE_REFRESH
                self._earth_body = qrotate_inverse(q_wxyz, self._earth_rate_ned)
            ex, ey, ez = self._earth_body
            wx, wy, wz = wx + ex, wy + ey, wz + ez
        accel = (fx + bx + nx, fy + by + ny, fz + bz + nz)
        sample = ImuSample(t_s, accel, (wx + gx, wy + gy, wz + gz))
        self.latest_imu = sample
        return sample

    def sample_slow(
        self, t_s: float, pos_ned_m: V3, vel_ned_m_s: V3, q_wxyz: Quat
    ) -> tuple[list[GpsSample], list[BaroSample], list[MagSample]]:
        """GPS fixes that arrive now, baro and (published) mag samples taken now (the
        lists are the caller's to read, not to keep: most ticks they are shared empties)."""
        eps = 1e-9
        if t_s + eps < self._next_any_s and not self._gps_in_flight:
            return _NOTHING
        gps_out: list[GpsSample] = []
        baro_out: list[BaroSample] = []
        mag_out: list[MagSample] = []
        spec = self.spec
        while t_s + eps >= self._next_gps_s:
            self._next_gps_s += self._gps_period
            self._gps_in_flight.append(self._gps(t_s, pos_ned_m, vel_ned_m_s))
        if self._gps_in_flight:
            while self._gps_in_flight and self._gps_in_flight[0].arrival_t_s <= t_s + eps:
                sample = self._gps_in_flight.pop(0)
                self.latest_gps = sample
                gps_out.append(sample)
        if t_s + eps >= self._next_baro_s:
            while t_s + eps >= self._next_baro_s:
                self._next_baro_s += self._baro_period
            alt = self.origin.alt_m - pos_ned_m[2]
            pressure = pressure_pa_at_altitude(alt) + spec.baro_noise_pa * self._baro_noise.normal()
            sample_b = BaroSample(t_s, pressure, altitude_from_pressure_pa(pressure))
            self.latest_baro = sample_b
            baro_out.append(sample_b)
        if t_s + eps >= self._next_mag_s:
            while t_s + eps >= self._next_mag_s:
                self._next_mag_s += self._mag_period
            mx, my, mz = qrotate_inverse(q_wxyz, spec.mag_field_ned_gauss)
            nx, ny, nz = self._mag_noise.normal3(*spec.mag_noise_gauss)
            s = self._mag_sum
            s[0] += mx + nx
            s[1] += my + ny
            s[2] += mz + nz
            self._mag_count += 1
        if t_s + eps >= self._next_mag_publish_s and self._mag_count:
            while t_s + eps >= self._next_mag_publish_s:
                self._next_mag_publish_s += self._mag_publish_period
            n = self._mag_count
            s = self._mag_sum
            sample_m = MagSample(t_s, (s[0] / n, s[1] / n, s[2] / n))
            self._mag_sum = [0.0, 0.0, 0.0]
            self._mag_count = 0
            self.latest_mag = sample_m
            mag_out.append(sample_m)
        self._next_any_s = min(self._next_gps_s, self._next_baro_s, self._next_mag_s)
        return gps_out, baro_out, mag_out

    def _gps(self, t_s: float, pos: V3, vel: V3) -> GpsSample:
        spec = self.spec
        sn, sd = spec.gps_pos_noise_ne_m, spec.gps_pos_noise_d_m
        dn, de, dd = self._gps_noise.normal3(sn, sn, sd)
        vn, ve, vd = self._gps_noise.normal3(*spec.gps_vel_noise_m_s)
        north, east, down = pos[0] + dn, pos[1] + de, pos[2] + dd
        lat, lon, alt = lat_lon_alt_from_ned(self.origin, north, east, down)
        return GpsSample(
            t_s=t_s,
            arrival_t_s=t_s + spec.gps_delay_s,
            pos_ned_m=(north, east, down),
            vel_ned_m_s=(vel[0] + vn, vel[1] + ve, vel[2] + vd),
            lat_deg=lat,
            lon_deg=lon,
            alt_m=alt,
            eph_m=spec.gps_eph_m,
            epv_m=spec.gps_epv_m,
            sacc_m_s=spec.gps_sacc_m_s,
        )
