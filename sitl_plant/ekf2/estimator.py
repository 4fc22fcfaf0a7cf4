"""``Estimator``: the EKF2-like filter itself (``sitl_plant.ekf2``): a core on the delayed
horizon, the fusion of GPS, barometer and magnetometer at their timestamps, and the
output predictor that publishes the state for now."""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from sitl_plant.ekf2.error_filters import error_filters
from sitl_plant.ekf2.spec import EstimatedState, EstimatorSpec
from sitl_plant.quat import (
    Quat,
    qexp,
    qfrom_euler_zyx,
    qfrom_yaw,
    qmul,
    qnormalize,
    qrotate,
    qrotate_inverse,
    qyaw,
)
from sitl_plant.sensors import BaroSample, GpsSample, ImuSample, MagSample

V3 = tuple[float, float, float]

_ZERO3: V3 = (0.0, 0.0, 0.0)


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _tilt_quat(accel_frd: V3) -> Quat:
    """Level attitude (yaw 0) from an accelerometer reading at rest."""
    fx, fy, fz = accel_frd
    roll = math.atan2(-fy, -fz)
    pitch = math.atan2(fx, math.sqrt(fy * fy + fz * fz))
    return qfrom_euler_zyx(roll, pitch, 0.0)


def _heading_from_mag(q: Quat, mag_frd: V3, declination_rad: float) -> float:
    """Heading (rad) from a magnetometer sample, levelled with the roll and pitch of
    ``q``: the yaw at which the earth field (of declination ``declination_rad``) would
    read ``mag_frd``."""
    yaw = qyaw(q)
    # remove the yaw of q: q_tilt = yaw^-1 * q (body -> level frame)
    q_tilt = qmul(qfrom_yaw(-yaw), q)
    lx, ly, _ = qrotate(q_tilt, mag_frd)
    return _wrap_pi(math.atan2(-ly, lx) + declination_rad)


class Estimator:
    """EKF2-like estimator fed by ``sitl_plant.sensors`` (``sitl_plant.ekf2``).

    Per control tick (IMU sample, period ``dt_s``): ``update(imu, gps, baro, mag)`` with
    the slow samples that arrived on that tick; then ``state`` is the estimate for now.
    """

    def __init__(
        self,
        spec: EstimatorSpec,
        dt_s: float,
        *,
        home_alt_m: float,
        mag_field_ned_gauss: V3,
        earth_rate_ned_rad_s: V3 = (0.0, 0.0, 0.0),
    ) -> None:
        self.spec = spec
        self.dt_s = float(dt_s)
        self.home_alt_m = float(home_alt_m)
        self._set_models(mag_field_ned_gauss, earth_rate_ned_rad_s)
        self._set_buffers()
        self._set_core()
        self._set_output()
        self.fusions = {"gps_pos": 0, "gps_vel": 0, "gps_hgt": 0, "baro": 0, "mag": 0}
        self.rejections = {"gps_pos": 0, "gps_vel": 0, "gps_hgt": 0, "baro": 0, "mag": 0}

    def _set_models(self, mag_field_ned_gauss: V3, earth_rate_ned_rad_s: V3) -> None:
        """The earth's field and rotation, the delays in ticks, the error filters."""
        spec = self.spec
        bn, be, _ = mag_field_ned_gauss
        self._declination = math.atan2(be, bn)
        self._heading_var = (spec.mag_noise / max(math.hypot(bn, be), 1e-6)) ** 2
        self._earth_rate = earth_rate_ned_rad_s
        self._earth_body: V3 = earth_rate_ned_rad_s  # in the body, refreshed at 100 Hz
        self._delay_ticks = max(0, round(spec.delay_max_s / self.dt_s))
        self._align_ticks = max(1, round(spec.align_s / self.dt_s))
        self._g = spec.gravity_m_s2
        self._kf_n, self._kf_e, self._kf_d, self._kf_yaw = error_filters(
            spec, self.dt_s, self._heading_var
        )
        self._h_baro = np.array([1.0, 0.0, 0.0, -1.0])

    def _set_buffers(self) -> None:
        """The IMU samples waiting for the delayed horizon, the slow samples waiting to
        be fused, and the alignment's accelerometer sum."""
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

    def _set_core(self) -> None:
        """The filter on the delayed horizon and EKF2's IMU down-sampler."""
        self._core_tick = 0
        self._core_t = 0.0
        self._qc: Quat = (1.0, 0.0, 0.0, 0.0)
        self._vc: V3 = (0.0, 0.0, 0.0)
        self._pc: V3 = (0.0, 0.0, 0.0)
        self._bg: V3 = (0.0, 0.0, 0.0)  # gyro bias, body
        self._ba: V3 = (0.0, 0.0, 0.0)  # accel bias, body
        self._baro_offset = 0.0
        # EKF2's down-sampler: round(EKF2_PREDICT_US / IMU period) samples per prediction
        self._core_ticks = max(1, math.floor(self.spec.predict_period_s / self.dt_s + 0.5))
        self._core_period_s = self._core_ticks * self.dt_s
        self._acc_dang: V3 = _ZERO3
        self._acc_dvel: V3 = _ZERO3
        self._acc_dt = 0.0
        self._acc_ticks = 0
        self._acc_t = 0.0

    def _set_output(self) -> None:
        """The output predictor (the state for now) and its history."""
        self._state = EstimatedState(_ZERO3, _ZERO3, (1.0, 0.0, 0.0, 0.0), _ZERO3)
        self._qo: Quat = (1.0, 0.0, 0.0, 0.0)
        self._vo: V3 = (0.0, 0.0, 0.0)
        self._po: V3 = (0.0, 0.0, 0.0)
        self._dang_corr: V3 = (0.0, 0.0, 0.0)
        self._vel_err_integ: V3 = _ZERO3
        self._pos_err_integ: V3 = _ZERO3
        self._output_history: deque[tuple[Quat, V3, V3]] = deque()
        self._history_offset = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._rates: V3 = (0.0, 0.0, 0.0)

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
        self._state = EstimatedState(self._po, self._vo, self._qo, self._rates)

    # -- alignment -------------------------------------------------------------------

    def _align(self) -> None:
        n = self._accel_count
        s = self._accel_sum
        q = _tilt_quat((s[0] / n, s[1] / n, s[2] / n))
        assert self._latest_mag is not None
        yaw = _heading_from_mag(q, self._latest_mag.field_frd_gauss, self._declination)
        q = qnormalize(qmul(qfrom_yaw(yaw), q))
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
        nw, nx, ny, nz = qmul(q, (dw, rx * hs, ry * hs, rz * hs))
        inv = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
        w, x, y, z = nw * inv, nx * inv, ny * inv, nz * inv
        ax, ay, az = imu.accel_frd_m_s2
        ba = self._ba
        an, ae, ad = qrotate((w, x, y, z), (ax - ba[0], ay - ba[1], az - ba[2]))
        ad += self._g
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
        self._qc = qnormalize(qmul(self._qc, qexp(rx, ry, rz)))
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
        self._qc = qnormalize(qmul(qexp(rn, re, rd), self._qc))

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
