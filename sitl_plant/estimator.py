"""A compact stand-in for PX4's EKF2: the state the vehicle's loops and telemetry use.

PX4 controls on EKF2's estimate, made from noisy sensors, not on the true state. This
module estimates attitude, velocity and position from ``sitl_plant.sensors`` (PX4 SIH's
IMU, GPS, barometer and magnetometer) with EKF2's structure and PX4 SIH's EKF2 tuning
(the reference capture's parameters), at a cost of a few float operations per tick.

What it keeps of EKF2:

- a delayed fusion horizon: the filter ("core") runs ``EKF2_DELAY_MAX`` (0.2 s) behind
  the newest IMU sample on buffered IMU data, and a measurement is fused when the core
  reaches its timestamp (GPS samples carry their true time: ``EKF2_GPS_DELAY`` 0, as
  PX4 SIH);
- the output predictor (``output_predictor.cpp``): the published state is the IMU
  integrated up to now, pulled towards the core at the delayed horizon every
  ``EKF2_PREDICT_US`` (10 ms) by EKF2's complementary filter: attitude with the gain
  ``0.5 dt_imu / delay``, velocity and position with ``dt / EKF2_TAU_VEL`` and
  ``dt / EKF2_TAU_POS`` (0.25 s) plus EKF2's small integral terms, the corrections
  applied to the whole output history as EKF2 does;
- strapdown prediction from the bias-corrected IMU (earth rotation removed from the
  gyro, gravity ``CONSTANTS_ONE_G``);
- Kalman fusion with EKF2's noise model: process noise ``(EKF2_ACC_NOISE dt)^2``,
  ``(EKF2_GYR_NOISE dt)^2`` and the bias random walks ``EKF2_ACC_B_NOISE`` /
  ``EKF2_GYR_B_NOISE`` per 10 ms prediction (variance rates ``noise^2 * dt_ekf``);
  GPS position and velocity with EKF2's observation variances, sized on what the
  receiver reports (``max(eph, EKF2_GPS_P_NOISE)``, ``max(sacc, EKF2_GPS_V_NOISE)``, 1.5x
  for down velocity, ``max(epv, 1.5 EKF2_GPS_P_NOISE)`` for GPS height, the reference
  height: ``EKF2_HGT_REF`` GPS); the barometer with ``EKF2_BARO_NOISE`` and its own
  random-walk offset (EKF2's height bias estimator, 0.13 m/s/sqrt(Hz)); the magnetometer
  as a heading with ``EKF2_MAG_NOISE`` over the horizontal field; innovation gates
  ``EKF2_GPS_P_GATE`` / ``EKF2_GPS_V_GATE`` / ``EKF2_BARO_GATE`` 5, ``EKF2_MAG_GATE`` 3;
- EKF2's initial uncertainties (``EKF2_ANGERR_INIT`` 0.1 rad, ``EKF2_GBIAS_INIT`` 0.1
  rad/s, ``EKF2_ABIAS_INIT`` 0.2 m/s^2) after an alignment from the averaged
  accelerometer (tilt) and magnetometer (heading); with GPS aiding, tilt is corrected
  only through GPS velocity and position (EKF2 stops gravity fusion when aided), and a
  horizontal accelerometer bias and a tilt error share the velocity drift as EKF2's
  priors split it.

What it leaves out (documented approximations):

- one 24-state covariance: here the errors are split into four small Kalman filters
  linearised about hover (specific force ``(0, 0, -g)``): north [position, velocity,
  tilt about east, gyro bias about east, accelerometer bias north], east (likewise),
  down [position, velocity, accelerometer bias, baro offset] and heading [yaw, gyro bias
  about down]. Biases are held in the body frame (as EKF2) and corrected through the
  world axes each filter sees; cross-axis couplings (thrust changes, tilted flight,
  yawing while biased) are not in the covariance;
- the covariance is propagated at the fusion events over the elapsed ticks (exactly,
  for this linear model) instead of every 10 ms;
- EKF2's GPS quality checks, fake-position fusion before GPS, zero-velocity updates at
  rest, the inhibition of accelerometer-bias learning (EKF2 learns a bias axis only at
  rest or while that axis carries the specific force), the range finder and terrain estimator (SIH's distance
  sensor is noise-free: the vehicle reads the true height for it), the 3D magnetic
  field states (earth field, magnetometer biases), drag fusion (off in SIH), the yaw
  emergency estimator, resets and covariance limits;
- the local frame keeps the vehicle's true origin (EKF2 takes its first GPS fix as the
  origin, which offsets PX4's local frame from the truth by that fix's error);
- the vertical "alternative" output filter (EKF2 publishes the same vertical velocity).

The output velocity error (an empirical fit to the capture, not EKF2):

In the reference capture's AUTO.LOITER hover (10.5-22.5 s, a fixed position target)
EKF2's published velocity is not the rate of change of its published position: their
difference (1 s means) is 0.148 / 0.307 / 0.055 m/s RMS (north / east / down); its
horizontal velocity barely correlates with the GPS velocity (-0.14 / +0.05) while its
position's derivative does (0.70 / 0.85); and PX4 holds its own estimate to 0.186 /
0.327 / 0.047 m RMS, what a velocity error b does through PX4's cascade (an offset
b / ``MPC_XY_P`` from the estimate). This filter, on the same sensors, shows 0.04 m/s and
0.05 m. No EKF2 parameter sets that error and its cause is not modelled here, so with a
``seed`` the published velocity carries one drawn from a model (``OutputVelocityError``):
per axis, white noise through two equal first-order lags (``output_vel_err_tau_s``
1.5 s, correlation ``(1 + t / tau) exp(-t / tau)``) of steady-state SD
``output_vel_err_sd_m_s`` 0.16 / 0.32 / 0.03 m/s. Two lags, not one (a first-order
Gauss-Markov error), because the capture's error is slow: 0.03 m/s of it is faster than
its 1 s mean, as this filter's own output, where a first-order error of the same SD and
time constant gives 0.06 / 0.11 m/s (north / east). The position output does not
integrate it (in the capture the position's derivative follows the GPS velocity, the
velocity does not); the filter, its fusion and the output predictor never see it; the
rate loop reads the gyro. It grows only in flight (``in_air``) and fades on the ground,
where EKF2's velocity in the capture is within 0.04 m/s RMS of zero.

Calibrated on the hover, not on any helix figure: in a 60 s AUTO.LOITER hover at 2.5 m
after the takeoff, as the capture's, measured the same way
(``tests/sitl_plant/test_output_velocity_error.py``), seeds 0-11 give a hold error of
0.171 / 0.319 / 0.052 m and a mismatch of 0.164 / 0.307 / 0.055 m/s RMS (each seed
0.68-1.34x of the capture per axis). What it does not reproduce: whether the north / east
split (0.16 / 0.32) belongs to EKF2 on SIH or to the capture's one 12 s window, one
capture cannot tell (the model keeps it in the NED frame); the capture's mismatch stays
correlated longer (0.68 / 0.36 at 1 / 2 s within its window, here 0.57 / 0.15); the
vertical output is rougher here (0.045 m/s faster than 1 s, the capture 0.008, with or
without the error); and the error is coupled to nothing (in the capture it came with a
roll error EKF2 did not see, about 30 mrad in the level hold that followed), so the
attitude estimate stays about 2 mrad from the truth (RMS, hover).

Every step is deterministic given the sensor samples and the seed.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from sitl_plant.quat import Quat, qmul, qnormalize, qrotate, qrotate_inverse, qyaw
from sitl_plant.sensors import BaroSample, GpsSample, ImuSample, MagSample, NoiseStream

V3 = tuple[float, float, float]
Mat = NDArray[np.float64]

__all__ = ["EstimatedState", "Estimator", "EstimatorSpec", "OutputVelocityError"]

CONSTANTS_ONE_G = 9.80665  # PX4's gravity, as EKF2 uses it
_ZERO3: V3 = (0.0, 0.0, 0.0)
_MAX_CACHED_TICKS = 256
_OUTPUT_VEL_ERR_STREAM = 5  # the seed's noise stream (the sensors draw streams 1-4)


@dataclass(frozen=True)
class EstimatorSpec:
    """EKF2's parameters as PX4 SIH runs them (reference capture's PARAM_VALUEs)."""

    delay_max_s: float = 0.2  # EKF2_DELAY_MAX (200 ms)
    predict_period_s: float = 0.01  # EKF2_PREDICT_US (10 000 us)
    accel_noise: float = 0.35  # EKF2_ACC_NOISE, m/s^2
    gyro_noise: float = 0.015  # EKF2_GYR_NOISE, rad/s
    accel_bias_noise: float = 0.003  # EKF2_ACC_B_NOISE, m/s^3
    gyro_bias_noise: float = 0.001  # EKF2_GYR_B_NOISE, rad/s^2
    gps_pos_noise: float = 0.5  # EKF2_GPS_P_NOISE, m
    gps_vel_noise: float = 0.3  # EKF2_GPS_V_NOISE, m/s
    gps_pos_gate: float = 5.0  # EKF2_GPS_P_GATE, SD
    gps_vel_gate: float = 5.0  # EKF2_GPS_V_GATE, SD
    baro_noise: float = 3.5  # EKF2_BARO_NOISE, m
    baro_gate: float = 5.0  # EKF2_BARO_GATE, SD
    baro_bias_nsd: float = 0.13  # EKF2 height bias estimator, m/s/sqrt(Hz)
    mag_noise: float = 0.05  # EKF2_MAG_NOISE, gauss
    mag_gate: float = 3.0  # EKF2_MAG_GATE, SD
    tau_vel_s: float = 0.25  # EKF2_TAU_VEL
    tau_pos_s: float = 0.25  # EKF2_TAU_POS
    angle_err_init_rad: float = 0.1  # EKF2_ANGERR_INIT
    gyro_bias_init_rad_s: float = 0.1  # EKF2_GBIAS_INIT
    accel_bias_init_m_s2: float = 0.2  # EKF2_ABIAS_INIT
    align_s: float = 0.2  # accelerometer / magnetometer averaging before the first state
    gravity_m_s2: float = CONSTANTS_ONE_G
    # the published velocity's error in flight: not EKF2 parameters, an empirical fit to
    # the capture's hover (module docstring, "The output velocity error")
    output_vel_err_sd_m_s: V3 = (0.16, 0.32, 0.03)  # steady-state SD, m/s, per axis N, E, D
    output_vel_err_tau_s: float = 1.5  # time constant of each of its two lags, s

    def __post_init__(self) -> None:
        for name in ("delay_max_s", "predict_period_s", "tau_vel_s", "tau_pos_s", "align_s"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        sd = self.output_vel_err_sd_m_s
        if len(sd) != 3 or not all(0.0 <= x < math.inf for x in sd):
            raise ValueError(
                f"output_vel_err_sd_m_s must be three finite values >= 0 (N, E, D), got {sd!r}"
            )
        if not 0.0 < self.output_vel_err_tau_s < math.inf:
            raise ValueError(
                f"output_vel_err_tau_s must be finite and > 0, got {self.output_vel_err_tau_s!r}"
            )


class EstimatedState(NamedTuple):
    """The published estimate (output predictor, at the newest IMU sample): NED / FRD
    floats; ``rates_frd_rad_s`` is the bias-corrected gyro. Level at the origin until the
    estimator has aligned (``Estimator.aligned``)."""

    pos_ned_m: V3
    vel_ned_m_s: V3
    q_wxyz: Quat
    rates_frd_rad_s: V3


# -- quaternion helpers on float tuples (body -> world, Hamilton) --------------------------


def _qexp(rx: float, ry: float, rz: float) -> Quat:
    """Quaternion of the rotation vector (rx, ry, rz) (rad)."""
    angle2 = rx * rx + ry * ry + rz * rz
    if angle2 < 1e-12:
        return 1.0 - angle2 / 8.0, 0.5 * rx, 0.5 * ry, 0.5 * rz
    angle = math.sqrt(angle2)
    s = math.sin(0.5 * angle) / angle
    return math.cos(0.5 * angle), rx * s, ry * s, rz * s


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _tilt_quat(accel_frd: V3) -> Quat:
    """Level attitude (yaw 0) from an accelerometer reading at rest."""
    fx, fy, fz = accel_frd
    roll = math.atan2(-fy, -fz)
    pitch = math.atan2(fx, math.sqrt(fy * fy + fz * fz))
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    return cr * cp, sr * cp, cr * sp, -sr * sp


def _heading_from_mag(q: Quat, mag_frd: V3, declination_rad: float) -> float:
    """Heading (rad) from a magnetometer sample, levelled with the roll and pitch of
    ``q``: the yaw at which the earth field (of declination ``declination_rad``) would
    read ``mag_frd``."""
    yaw = qyaw(q)
    # remove the yaw of q: q_tilt = yaw^-1 * q (body -> level frame)
    q_tilt = qmul((math.cos(0.5 * yaw), 0.0, 0.0, -math.sin(0.5 * yaw)), q)
    lx, ly, _ = qrotate(q_tilt, mag_frd)
    return _wrap_pi(math.atan2(-ly, lx) + declination_rad)


# -- the small Kalman filters ----------------------------------------------------------


class _ErrorFilter:
    """A linear error-state Kalman filter ``dx/dt = A x + w`` with white process noise of
    variance rates ``q`` (per second), propagated over whole ticks on demand."""

    def __init__(self, a: Mat, q_rates: Mat, p0: Mat, dt_s: float) -> None:
        n = a.shape[0]
        self.n = n
        ad = a * dt_s
        phi = np.eye(n)
        term = np.eye(n)
        for k in range(1, 8):  # A is nilpotent here: the series ends
            term = term @ ad / k
            phi = phi + term
        self._phi1 = phi
        self._q1 = np.diag(q_rates * dt_s)
        # ticks -> (Phi, Phi^T, Qd)
        self._cache: dict[int, tuple[Mat, Mat, Mat]] = {0: (np.eye(n), np.eye(n), np.zeros((n, n)))}
        self.p = p0.astype(float).copy()
        self._tick = 0
        self._predictions = 0

    def _transition(self, ticks: int) -> tuple[Mat, Mat, Mat]:
        cached = self._cache.get(ticks)
        if cached is not None:
            return cached
        last = max(k for k in self._cache if k < ticks)
        phi, _, qd = self._cache[last]
        phi1, phi1_t, q1 = self._phi1, self._phi1.T, self._q1
        for k in range(last + 1, ticks + 1):
            phi = phi1 @ phi
            qd = phi1 @ qd @ phi1_t + q1
            if k % 8 == 0 or k == ticks:
                self._cache[k] = (phi, phi.T.copy(), qd)
        return self._cache[ticks]

    def predict_to(self, tick: int) -> None:
        n = tick - self._tick
        if n <= 0:
            return
        p = self.p
        while n > 0:  # long gaps in cached chunks
            step = min(n, _MAX_CACHED_TICKS)
            phi, phi_t, qd = self._transition(step)
            p = phi @ p @ phi_t + qd
            n -= step
        self._predictions += 1
        if self._predictions % 16 == 0:
            p = 0.5 * (p + p.T)
        self.p = p
        self._tick = tick

    def update(self, h: Mat, innovation: float, r: float, gate: float) -> list[float] | None:
        """Fuse one scalar observation ``h x`` (innovation = measured - predicted); the
        state correction, or None when the innovation fails the gate (``gate`` SD)."""
        ph = self.p @ h
        return self._fuse(ph, float(h @ ph), innovation, r, gate)

    def update_state(self, i: int, innovation: float, r: float, gate: float) -> list[float] | None:
        """``update`` for an observation of state ``i`` alone."""
        ph = self.p[:, i]
        return self._fuse(ph, float(ph[i]), innovation, r, gate)

    def _fuse(
        self, ph: Mat, hph: float, innovation: float, r: float, gate: float
    ) -> list[float] | None:
        s = hph + r
        if not s > 0.0 or innovation * innovation > gate * gate * s:
            return None
        k = ph / s
        self.p = self.p - np.outer(k, ph)
        result: list[float] = (k * innovation).tolist()
        return result


class OutputVelocityError:
    """The published velocity's error (module docstring, "The output velocity error"),
    NED floats: per axis, white noise through two equal first-order lags of
    ``spec.output_vel_err_tau_s``, scaled to the steady-state SD
    ``spec.output_vel_err_sd_m_s``; ``step`` once per IMU tick of ``dt_s``. Drawn from the
    seed's noise stream 5 (the sensors draw 1-4). On the ground it fades without drive:
    EKF2 at rest shows no such error (0.04 m/s RMS before the capture's takeoff)."""

    __slots__ = ("_decay", "_drive", "_noise", "_stage", "value")

    def __init__(self, spec: EstimatorSpec, dt_s: float, seed: int) -> None:
        self._noise = NoiseStream(seed, _OUTPUT_VEL_ERR_STREAM)
        a = self._decay = math.exp(-dt_s / spec.output_vel_err_tau_s)
        # the second lag's steady-state variance is (1 - a)^2 (1 + a^2) / (1 - a^2)^3 times
        # the drive's: scale the drive so that the error's SD is the spec's
        gain = math.sqrt((1.0 - a * a) ** 3 / (1.0 + a * a)) / (1.0 - a)
        sn, se, sd = spec.output_vel_err_sd_m_s
        self._drive: V3 = (sn * gain, se * gain, sd * gain)
        self._stage: V3 = _ZERO3  # the first lag's output
        self.value: V3 = _ZERO3

    def step(self, in_air: bool) -> V3:
        """The error after one more tick."""
        a = self._decay
        sn, se, sd = self._stage
        if in_air:
            wn, we, wd = self._noise.normal3(*self._drive)
            sn, se, sd = a * sn + wn, a * se + we, a * sd + wd
        else:
            sn, se, sd = a * sn, a * se, a * sd
        self._stage = (sn, se, sd)
        b = 1.0 - a
        en, ee, ed = self.value
        value = self.value = (a * en + b * sn, a * ee + b * se, a * ed + b * sd)
        return value


class Estimator:
    """EKF2-like estimator fed by ``sitl_plant.sensors`` (see the module docstring).

    Per control tick (IMU sample, period ``dt_s``): ``update(imu, gps, baro, mag)`` with
    the slow samples that arrived on that tick; then ``state`` is the estimate for now.

    ``seed`` draws the ``OutputVelocityError`` that the published velocity carries;
    without a seed the estimator publishes the filter's output alone. ``in_air`` is
    EKF2's in-air status (``set_in_air_status``, from the land detector): the error
    grows only in flight.
    """

    def __init__(
        self,
        spec: EstimatorSpec,
        dt_s: float,
        *,
        home_alt_m: float,
        mag_field_ned_gauss: V3,
        earth_rate_ned_rad_s: V3 = (0.0, 0.0, 0.0),
        seed: int | None = None,
    ) -> None:
        self.spec = spec
        self.dt_s = float(dt_s)
        self.home_alt_m = float(home_alt_m)
        bn, be, _ = mag_field_ned_gauss
        self._declination = math.atan2(be, bn)
        self._heading_var = (spec.mag_noise / max(math.hypot(bn, be), 1e-6)) ** 2
        self._earth_rate = earth_rate_ned_rad_s
        self._earth_body: V3 = earth_rate_ned_rad_s  # in the body, refreshed at 100 Hz
        self._delay_ticks = max(0, round(spec.delay_max_s / self.dt_s))
        self._align_ticks = max(1, round(spec.align_s / self.dt_s))
        g = spec.gravity_m_s2
        self._g = g
        dt_ekf = spec.predict_period_s if spec.predict_period_s > 0.0 else self.dt_s
        # variance rates: EKF2 adds (noise * dt_ekf)^2 per prediction of dt_ekf
        qv = spec.accel_noise**2 * dt_ekf
        qa = spec.gyro_noise**2 * dt_ekf
        qbg = spec.gyro_bias_noise**2 * dt_ekf
        qba = spec.accel_bias_noise**2 * dt_ekf

        def horizontal(sign: float) -> _ErrorFilter:
            # [p, v, tilt, gyro bias (world, about the tilt axis), accel bias (world)]
            a = np.zeros((5, 5))
            a[0, 1] = 1.0
            a[1, 2] = sign * g
            a[1, 4] = -1.0
            a[2, 3] = -1.0
            q = np.array([0.0, qv, qa, qbg, qba])
            p0 = np.diag(
                [
                    spec.gps_pos_noise**2,  # until the alignment resets it to the first fix
                    spec.gps_vel_noise**2,
                    spec.angle_err_init_rad**2,
                    spec.gyro_bias_init_rad_s**2,
                    spec.accel_bias_init_m_s2**2,
                ]
            )
            return _ErrorFilter(a, q, p0, self.dt_s)

        # north velocity error grows with -g * tilt about east; east with +g * tilt about north
        self._kf_n = horizontal(-1.0)
        self._kf_e = horizontal(+1.0)
        a = np.zeros((4, 4))  # [p_d, v_d, accel bias (down), baro offset]
        a[0, 1] = 1.0
        a[1, 2] = -1.0
        self._kf_d = _ErrorFilter(
            a,
            np.array([0.0, qv, qba, spec.baro_bias_nsd**2]),
            np.diag(
                [
                    (1.5 * spec.gps_pos_noise) ** 2,  # until the alignment (first fix)
                    spec.gps_vel_noise**2,
                    spec.accel_bias_init_m_s2**2,
                    spec.baro_noise**2,
                ]
            ),
            self.dt_s,
        )
        a = np.zeros((2, 2))  # [yaw, gyro bias (down)]
        a[0, 1] = -1.0
        self._kf_yaw = _ErrorFilter(
            a,
            np.array([qa, qbg]),
            np.diag([self._heading_var, spec.gyro_bias_init_rad_s**2]),
            self.dt_s,
        )
        self._h_baro = np.array([1.0, 0.0, 0.0, -1.0])

        self._imu: deque[ImuSample] = deque()
        self._pending_gps: list[GpsSample] = []
        self._pending_baro: list[BaroSample] = []
        self._pending_mag: list[MagSample] = []
        self._latest_gps: GpsSample | None = None
        self._latest_baro: BaroSample | None = None
        self._latest_mag: MagSample | None = None
        self._accel_sum = [0.0, 0.0, 0.0]
        self._accel_count = 0
        self.aligned = False
        self._state = EstimatedState(_ZERO3, _ZERO3, (1.0, 0.0, 0.0, 0.0), _ZERO3)
        # core (delayed horizon)
        self._core_tick = 0
        self._core_t = 0.0
        self._qc: Quat = (1.0, 0.0, 0.0, 0.0)
        self._vc: V3 = (0.0, 0.0, 0.0)
        self._pc: V3 = (0.0, 0.0, 0.0)
        self._bg: V3 = (0.0, 0.0, 0.0)  # gyro bias, body
        self._ba: V3 = (0.0, 0.0, 0.0)  # accel bias, body
        self._baro_offset = 0.0
        # EKF2's down-sampler: round(EKF2_PREDICT_US / IMU period) samples per prediction
        self._core_ticks = max(1, math.floor(spec.predict_period_s / self.dt_s + 0.5))
        self._core_period_s = self._core_ticks * self.dt_s
        self._acc_dang: V3 = _ZERO3
        self._acc_dvel: V3 = _ZERO3
        self._acc_dt = 0.0
        self._acc_ticks = 0
        self._acc_t = 0.0
        # output predictor (now)
        self._qo: Quat = (1.0, 0.0, 0.0, 0.0)
        self._vo: V3 = (0.0, 0.0, 0.0)
        self._po: V3 = (0.0, 0.0, 0.0)
        self._dang_corr: V3 = (0.0, 0.0, 0.0)
        self._vel_err_integ: V3 = _ZERO3
        self._pos_err_integ: V3 = _ZERO3
        self._output_history: deque[tuple[Quat, V3, V3]] = deque()
        self._history_offset = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._rates: V3 = (0.0, 0.0, 0.0)
        self.in_air = False
        self._vel_err = None if seed is None else OutputVelocityError(spec, self.dt_s, seed)
        self.fusions = {"gps_pos": 0, "gps_vel": 0, "gps_hgt": 0, "baro": 0, "mag": 0}
        self.rejections = {"gps_pos": 0, "gps_vel": 0, "gps_hgt": 0, "baro": 0, "mag": 0}

    # -- public ----------------------------------------------------------------------

    @property
    def state(self) -> EstimatedState:
        return self._state

    @property
    def core_state(self) -> tuple[float, V3, V3, Quat]:
        """The filter at the delayed horizon: ``(t_s, pos, vel, q)``."""
        return self._core_t, self._pc, self._vc, self._qc

    @property
    def gyro_bias_frd_rad_s(self) -> V3:
        return self._bg

    @property
    def accel_bias_frd_m_s2(self) -> V3:
        return self._ba

    @property
    def baro_offset_m(self) -> float:
        return self._baro_offset

    def update(
        self,
        imu: ImuSample,
        gps: list[GpsSample] | None = None,
        baro: list[BaroSample] | None = None,
        mag: list[MagSample] | None = None,
    ) -> None:
        """One IMU sample (and the slow samples that arrived with it)."""
        if gps:
            self._pending_gps.extend(gps)
            self._latest_gps = gps[-1]
        if baro:
            self._pending_baro.extend(baro)
            self._latest_baro = baro[-1]
        if mag:
            self._pending_mag.extend(mag)
            self._latest_mag = mag[-1]
        self._imu.append(imu)
        if not self.aligned:
            ax, ay, az = imu.accel_frd_m_s2
            s = self._accel_sum
            s[0] += ax
            s[1] += ay
            s[2] += az
            self._accel_count += 1
            self._rates = imu.gyro_frd_rad_s
            if self._accel_count >= self._align_ticks and self._latest_mag is not None:
                self._align()
            if len(self._imu) > self._delay_ticks + 1:
                self._imu.popleft()
            self._state = EstimatedState(self._po, self._vo, self._qo, self._rates)
            return
        self._predict_output(imu)
        c = self._history_offset
        v, p = self._vo, self._po
        self._output_history.append(
            (
                self._qo,
                (v[0] - c[0], v[1] - c[1], v[2] - c[2]),
                (p[0] - c[3], p[1] - c[4], p[2] - c[5]),
            )
        )
        delay = self._delay_ticks
        imu_buffer = self._imu
        while len(imu_buffer) > delay:
            self._accumulate(imu_buffer.popleft())
            if len(self._output_history) > delay + 1:
                self._output_history.popleft()
            if self._acc_ticks >= self._core_ticks:
                self._predict_core()
                self._fuse_due()
                self._correct_output()
        v = self._vo
        if self._vel_err is not None:
            en, ee, ed = self._vel_err.step(self.in_air)
            v = (v[0] + en, v[1] + ee, v[2] + ed)
        self._state = EstimatedState(self._po, v, self._qo, self._rates)

    @property
    def output_vel_err_ned_m_s(self) -> V3:
        """The error the published velocity carries now (zero without a seed)."""
        return _ZERO3 if self._vel_err is None else self._vel_err.value

    # -- alignment -------------------------------------------------------------------

    def _align(self) -> None:
        n = self._accel_count
        s = self._accel_sum
        q = _tilt_quat((s[0] / n, s[1] / n, s[2] / n))
        assert self._latest_mag is not None
        yaw = _heading_from_mag(q, self._latest_mag.field_frd_gauss, self._declination)
        q = qnormalize(qmul((math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)), q))
        pos: V3 = (0.0, 0.0, 0.0)
        gps = self._latest_gps
        if gps is not None:  # EKF2 resets the position to the fix, with its variance
            north, east, _ = gps.pos_ned_m
            pos = (north, east, self.home_alt_m - gps.alt_m)
            spec = self.spec
            pos_var = max(gps.eph_m, spec.gps_pos_noise) ** 2
            self._kf_n.p[0, 0] = self._kf_e.p[0, 0] = pos_var
            self._kf_d.p[0, 0] = max(gps.epv_m, 1.5 * spec.gps_pos_noise) ** 2
        if self._latest_baro is not None:
            self._baro_offset = self._latest_baro.altitude_m - (self.home_alt_m - pos[2])
        self._qc = self._qo = q
        self._earth_body = qrotate_inverse(q, self._earth_rate)
        self._vc = self._vo = (0.0, 0.0, 0.0)
        self._pc = self._po = pos
        self._core_t = self._imu[-1].t_s
        self._imu.clear()
        self._pending_gps.clear()
        self._pending_baro.clear()
        self._pending_mag.clear()
        self._output_history.clear()
        self.aligned = True

    # -- prediction ------------------------------------------------------------------

    def _strapdown(
        self, q: Quat, v: V3, p: V3, imu: ImuSample, extra_angle: V3
    ) -> tuple[Quat, V3, V3]:
        """One IMU step of ``(q, v, p)``: bias- and earth-rate-corrected delta angle (plus
        ``extra_angle``, rad), then the bias-corrected specific force rotated to NED plus
        gravity, trapezoidal position."""
        dt = self.dt_s
        gx, gy, gz = imu.gyro_frd_rad_s
        bx, by, bz = self._bg
        ex, ey, ez = self._earth_body
        cx, cy, cz = extra_angle
        rx = (gx - bx - ex) * dt + cx
        ry = (gy - by - ey) * dt + cy
        rz = (gz - bz - ez) * dt + cz
        # quaternion of the small rotation (2nd order; |r| < 0.03 rad per tick)
        a2 = rx * rx + ry * ry + rz * rz
        dw = 1.0 - a2 * 0.125
        hs = 0.5 - a2 * (1.0 / 48.0)
        dx, dy, dz = rx * hs, ry * hs, rz * hs
        w, x, y, z = q
        nw = w * dw - x * dx - y * dy - z * dz
        nx = w * dx + x * dw + y * dz - z * dy
        ny = w * dy - x * dz + y * dw + z * dx
        nz = w * dz + x * dy - y * dx + z * dw
        inv = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
        w, x, y, z = nw * inv, nx * inv, ny * inv, nz * inv
        ax, ay, az = imu.accel_frd_m_s2
        ba = self._ba
        ax -= ba[0]
        ay -= ba[1]
        az -= ba[2]
        xx, yy, zz = x * x, y * y, z * z
        xy, xz, yz = x * y, x * z, y * z
        wx, wy, wz = w * x, w * y, w * z
        an = (1 - 2 * (yy + zz)) * ax + 2 * (xy - wz) * ay + 2 * (xz + wy) * az
        ae = 2 * (xy + wz) * ax + (1 - 2 * (xx + zz)) * ay + 2 * (yz - wx) * az
        ad = 2 * (xz - wy) * ax + 2 * (yz + wx) * ay + (1 - 2 * (xx + yy)) * az + self._g
        vn, ve, vd = v
        nn, ne, nd = vn + an * dt, ve + ae * dt, vd + ad * dt
        h = 0.5 * dt
        return (
            (w, x, y, z),
            (nn, ne, nd),
            (p[0] + (vn + nn) * h, p[1] + (ve + ne) * h, p[2] + (vd + nd) * h),
        )

    def _predict_output(self, imu: ImuSample) -> None:
        gx, gy, gz = imu.gyro_frd_rad_s
        bx, by, bz = self._bg
        self._rates = (gx - bx, gy - by, gz - bz)
        self._qo, self._vo, self._po = self._strapdown(
            self._qo, self._vo, self._po, imu, self._dang_corr
        )

    def _accumulate(self, imu: ImuSample) -> None:
        """EKF2's IMU down-sampler: bias-corrected delta angle and delta velocity summed
        over ``EKF2_PREDICT_US``, each sample's delta velocity rotated into the frame at
        the start of the sum (first order)."""
        dt = self.dt_s
        gx, gy, gz = imu.gyro_frd_rad_s
        bx, by, bz = self._bg
        ex, ey, ez = self._earth_body
        rx, ry, rz = (gx - bx - ex) * dt, (gy - by - ey) * dt, (gz - bz - ez) * dt
        ax, ay, az = imu.accel_frd_m_s2
        ba = self._ba
        vx, vy, vz = (ax - ba[0]) * dt, (ay - ba[1]) * dt, (az - ba[2]) * dt
        tx, ty, tz = self._acc_dang
        tx, ty, tz = tx + 0.5 * rx, ty + 0.5 * ry, tz + 0.5 * rz  # mid-sample rotation
        dv = self._acc_dvel
        self._acc_dvel = (
            dv[0] + vx + ty * vz - tz * vy,
            dv[1] + vy + tz * vx - tx * vz,
            dv[2] + vz + tx * vy - ty * vx,
        )
        self._acc_dang = (tx + 0.5 * rx, ty + 0.5 * ry, tz + 0.5 * rz)
        self._acc_dt += dt
        self._acc_ticks += 1
        self._acc_t = imu.t_s

    def _predict_core(self) -> None:
        """One EKF2 prediction (``EKF2_PREDICT_US``) from the accumulated IMU data."""
        dt = self._acc_dt
        rx, ry, rz = self._acc_dang
        # velocity change in the start frame, to NED, plus gravity
        an, ae, ad = qrotate(self._qc, self._acc_dvel)
        ad += self._g * dt
        vn, ve, vd = self._vc
        nn, ne, nd = vn + an, ve + ae, vd + ad
        h = 0.5 * dt
        p = self._pc
        self._pc = (p[0] + (vn + nn) * h, p[1] + (ve + ne) * h, p[2] + (vd + nd) * h)
        self._vc = (nn, ne, nd)
        self._qc = qnormalize(qmul(self._qc, _qexp(rx, ry, rz)))
        self._core_t = self._acc_t
        self._core_tick += self._acc_ticks
        self._acc_dang = _ZERO3
        self._acc_dvel = _ZERO3
        self._acc_dt = 0.0
        self._acc_ticks = 0

    # -- fusion ----------------------------------------------------------------------

    def _fuse_due(self) -> None:
        t = self._core_t + 1e-9
        if self._pending_gps and self._pending_gps[0].t_s <= t:
            while self._pending_gps and self._pending_gps[0].t_s <= t:
                self._fuse_gps(self._pending_gps.pop(0))
        if self._pending_baro and self._pending_baro[0].t_s <= t:
            while self._pending_baro and self._pending_baro[0].t_s <= t:
                self._fuse_baro(self._pending_baro.pop(0))
        if self._pending_mag and self._pending_mag[0].t_s <= t:
            while self._pending_mag and self._pending_mag[0].t_s <= t:
                self._fuse_mag(self._pending_mag.pop(0))

    def _fuse_gps(self, gps: GpsSample) -> None:
        spec = self.spec
        tick = self._core_tick
        pos_var = max(gps.eph_m, spec.gps_pos_noise, 0.01) ** 2
        vel_sd = max(gps.sacc_m_s, spec.gps_vel_noise, 0.01)
        hgt_var = max(gps.epv_m, 1.5 * spec.gps_pos_noise) ** 2
        for axis, kf in ((0, self._kf_n), (1, self._kf_e)):
            kf.predict_to(tick)
            dx = kf.update_state(
                0, gps.pos_ned_m[axis] - self._pc[axis], pos_var, spec.gps_pos_gate
            )
            self._count("gps_pos", dx)
            if dx is not None:
                self._apply_horizontal(axis, dx)
            dx = kf.update_state(
                1, gps.vel_ned_m_s[axis] - self._vc[axis], vel_sd**2, spec.gps_vel_gate
            )
            self._count("gps_vel", dx)
            if dx is not None:
                self._apply_horizontal(axis, dx)
        kf = self._kf_d
        kf.predict_to(tick)
        z = self.home_alt_m - gps.alt_m
        dx = kf.update_state(0, z - self._pc[2], hgt_var, spec.gps_pos_gate)
        self._count("gps_hgt", dx)
        if dx is not None:
            self._apply_vertical(dx)
        vz_var = (1.5 * vel_sd) ** 2
        dx = kf.update_state(1, gps.vel_ned_m_s[2] - self._vc[2], vz_var, spec.gps_vel_gate)
        self._count("gps_vel", dx)
        if dx is not None:
            self._apply_vertical(dx)

    def _fuse_baro(self, baro: BaroSample) -> None:
        kf = self._kf_d
        kf.predict_to(self._core_tick)
        # baro altitude = true altitude + offset -> z = home - baro = p_d - offset
        z = self.home_alt_m - baro.altitude_m
        predicted = self._pc[2] - self._baro_offset
        spec = self.spec
        dx = kf.update(self._h_baro, z - predicted, spec.baro_noise**2, spec.baro_gate)
        self._count("baro", dx)
        if dx is not None:
            self._apply_vertical(dx)

    def _fuse_mag(self, mag: MagSample) -> None:
        kf = self._kf_yaw
        kf.predict_to(self._core_tick)
        measured = _heading_from_mag(self._qc, mag.field_frd_gauss, self._declination)
        innovation = _wrap_pi(measured - qyaw(self._qc))
        dx = kf.update_state(0, innovation, self._heading_var, self.spec.mag_gate)
        self._count("mag", dx)
        if dx is not None:
            self._rotate_core(0.0, 0.0, dx[0])
            self._add_gyro_bias_world(0.0, 0.0, dx[1])

    def _count(self, name: str, dx: list[float] | None) -> None:
        if dx is None:
            self.rejections[name] += 1
        else:
            self.fusions[name] += 1

    def _apply_horizontal(self, axis: int, dx: list[float]) -> None:
        dp, dv, dtilt, dbg, dba = dx
        p, v = list(self._pc), list(self._vc)
        p[axis] += dp
        v[axis] += dv
        self._pc = (p[0], p[1], p[2])
        self._vc = (v[0], v[1], v[2])
        if axis == 0:  # north: tilt and gyro bias about east
            self._rotate_core(0.0, dtilt, 0.0)
            self._add_gyro_bias_world(0.0, dbg, 0.0)
            self._add_accel_bias_world(dba, 0.0, 0.0)
        else:  # east: tilt and gyro bias about north
            self._rotate_core(dtilt, 0.0, 0.0)
            self._add_gyro_bias_world(dbg, 0.0, 0.0)
            self._add_accel_bias_world(0.0, dba, 0.0)

    def _apply_vertical(self, dx: list[float]) -> None:
        dp, dv, dba, doff = dx
        pn, pe, pd = self._pc
        vn, ve, vd = self._vc
        self._pc = (pn, pe, pd + dp)
        self._vc = (vn, ve, vd + dv)
        self._add_accel_bias_world(0.0, 0.0, dba)
        self._baro_offset += doff

    def _rotate_core(self, rn: float, re: float, rd: float) -> None:
        """Rotate the core attitude by a small world-frame rotation vector."""
        self._qc = qnormalize(qmul(_qexp(rn, re, rd), self._qc))

    def _add_gyro_bias_world(self, bn: float, be: float, bd: float) -> None:
        # the error model's bias error is world-frame with d(tilt)/dt = -bias error, so a
        # correction dx of the bias adds R^T dx to the body-frame bias
        x, y, z = qrotate_inverse(self._qc, (bn, be, bd))
        b = self._bg
        self._bg = (b[0] + x, b[1] + y, b[2] + z)

    def _add_accel_bias_world(self, bn: float, be: float, bd: float) -> None:
        x, y, z = qrotate_inverse(self._qc, (bn, be, bd))
        b = self._ba
        self._ba = (b[0] + x, b[1] + y, b[2] + z)

    # -- output predictor ------------------------------------------------------------

    def _correct_output(self) -> None:
        """EKF2's ``correctOutputStates``: pull the output towards the core, measured at
        the delayed horizon (the oldest output-history entry)."""
        self._earth_body = qrotate_inverse(self._qc, self._earth_rate)
        if not self._output_history:
            return
        q_old, v_raw, p_raw = self._output_history[0]
        c = self._history_offset
        v_old = (v_raw[0] + c[0], v_raw[1] + c[1], v_raw[2] + c[2])
        p_old = (p_raw[0] + c[3], p_raw[1] + c[4], p_raw[2] + c[5])
        # attitude: delta angle that rotates the output onto the core, applied per IMU tick
        qw, qx, qy, qz = self._qc
        err = qmul((qw, -qx, -qy, -qz), q_old)
        scalar = -2.0 if err[0] >= 0.0 else 2.0
        delay = max(self._delay_ticks * self.dt_s, self.dt_s)
        att_gain = 0.5 * self.dt_s / delay
        self._dang_corr = (
            scalar * err[1] * att_gain,
            scalar * err[2] * att_gain,
            scalar * err[3] * att_gain,
        )
        dt = self._core_period_s
        vel_gain = dt / min(max(self.spec.tau_vel_s, dt), 10.0)
        pos_gain = dt / min(max(self.spec.tau_pos_s, dt), 10.0)
        vel_i = 0.1 * vel_gain * vel_gain
        pos_i = 0.1 * pos_gain * pos_gain
        vc, pc = self._vc, self._pc
        ve = (vc[0] - v_old[0], vc[1] - v_old[1], vc[2] - v_old[2])
        pe = (pc[0] - p_old[0], pc[1] - p_old[1], pc[2] - p_old[2])
        vi, pi = self._vel_err_integ, self._pos_err_integ
        vi = (vi[0] + ve[0], vi[1] + ve[1], vi[2] + ve[2])
        pi = (pi[0] + pe[0], pi[1] + pe[1], pi[2] + pe[2])
        self._vel_err_integ, self._pos_err_integ = vi, pi
        dv = (
            ve[0] * vel_gain + vi[0] * vel_i,
            ve[1] * vel_gain + vi[1] * vel_i,
            ve[2] * vel_gain + vi[2] * vel_i,
        )
        dp = (
            pe[0] * pos_gain + pi[0] * pos_i,
            pe[1] * pos_gain + pi[1] * pos_i,
            pe[2] * pos_gain + pi[2] * pos_i,
        )
        # a constant correction to the whole output history (EKF2's
        # applyCorrectionToOutputBuffer): the history holds its entries minus the running
        # sum of the corrections, so adding one to every entry is adding it to the sum
        c = self._history_offset
        self._history_offset = (
            c[0] + dv[0],
            c[1] + dv[1],
            c[2] + dv[2],
            c[3] + dp[0],
            c[4] + dp[1],
            c[5] + dp[2],
        )
        v, p = self._vo, self._po
        self._vo = (v[0] + dv[0], v[1] + dv[1], v[2] + dv[2])
        self._po = (p[0] + dp[0], p[1] + dp[1], p[2] + dp[2])
