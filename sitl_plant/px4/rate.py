"""Rate control: PX4's ``lib/rate_control`` RateControl and ``mc_rate_control``'s yaw
torque low-pass (body-rate setpoint -> normalised torque)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from sitl_plant.floats import V3, Vec, clamp, finite_or_zero, vec3
from sitl_plant.px4.control_params import Px4Params
from sitl_plant.px4.filters import AlphaFilter, LowPass2p

_I_FACTOR_RATE = math.radians(400.0)  # PX4: the I gain vanishes at a 400 deg/s error


class RateController:
    """Body-rate PID -> normalised torque (3,), PX4's RateControl.

    ``torque = P e + I_state - D d(rate)/dt + FF rate_sp`` per axis, with ``P, I, D``
    multiplied by ``MC_*RATE_K`` (the ideal-form gain) and FF not. The integrator is
    clamped to ``MC_*_INT_LIM``, attenuated for large errors (PX4's ``i_factor``), frozen
    when landed and stopped from growing in the direction the allocator reports
    saturated (``set_saturation``). The yaw torque goes through ``MC_YAW_TQ_CUTOFF``.
    """

    def __init__(self, params: Px4Params) -> None:
        k = (params.mc_rollrate_k, params.mc_pitchrate_k, params.mc_yawrate_k)

        def scaled(roll: float, pitch: float, yaw: float) -> V3:
            return float(k[0] * roll), float(k[1] * pitch), float(k[2] * yaw)

        self._p = scaled(params.mc_rollrate_p, params.mc_pitchrate_p, params.mc_yawrate_p)
        self._i = scaled(params.mc_rollrate_i, params.mc_pitchrate_i, params.mc_yawrate_i)
        self._d = scaled(params.mc_rollrate_d, params.mc_pitchrate_d, params.mc_yawrate_d)
        self._ff = vec3((params.mc_rollrate_ff, params.mc_pitchrate_ff, params.mc_yawrate_ff))
        self._int_lim = vec3((params.mc_rr_int_lim, params.mc_pr_int_lim, params.mc_yr_int_lim))
        self._yaw_tq_cutoff_hz = params.mc_yaw_tq_cutoff
        self._dgyro_cutoff_hz = params.imu_dgyro_cutoff
        self.reset()

    def reset(self) -> None:
        """Zero the integrator and the filters (PX4 does this on disarm)."""
        self._int: V3 = (0.0, 0.0, 0.0)
        self._sat_pos = (False, False, False)
        self._sat_neg = (False, False, False)
        self._yaw_lpf = AlphaFilter(self._yaw_tq_cutoff_hz)
        self._accel_lpf = LowPass2p(self._dgyro_cutoff_hz)
        self._rates_prev: V3 | None = None

    @property
    def integral(self) -> Vec:
        """Integrator state (3,), normalised torque."""
        return np.array(self._int)

    def set_integral(self, values: ArrayLike) -> None:
        """Overwrite the integrator (3,), e.g. to carry it over to new gains."""
        self._int = vec3(values)

    def set_saturation(self, positive: ArrayLike, negative: ArrayLike) -> None:
        """Allocator feedback per axis (3,) bool: torque could not be increased
        (``positive``) or decreased (``negative``)."""
        px, py, pz = np.asarray(positive, dtype=bool).reshape(3).tolist()
        nx, ny, nz = np.asarray(negative, dtype=bool).reshape(3).tolist()
        self._sat_pos, self._sat_neg = (px, py, pz), (nx, ny, nz)

    def set_saturation_flags(
        self, positive: tuple[bool, bool, bool], negative: tuple[bool, bool, bool]
    ) -> None:
        """``set_saturation`` with bool tuples."""
        self._sat_pos, self._sat_neg = positive, negative

    def update(
        self,
        rates_sp_frd_rad_s: ArrayLike,
        rates_frd_rad_s: ArrayLike,
        angular_accel_frd_rad_s2: ArrayLike | None,
        dt_s: float,
        landed: bool,
    ) -> Vec:
        """Normalised torque (3,), FRD.

        ``angular_accel_frd_rad_s2``: the D-term input (PX4: derivative of the gyro,
        ``IMU_DGYRO_CUTOFF`` Butterworth); None differentiates ``rates_frd_rad_s`` here
        with that filter. ``dt_s`` is clamped to [0.125 ms, 20 ms] as PX4 does.
        """
        accel = None if angular_accel_frd_rad_s2 is None else vec3(angular_accel_frd_rad_s2)
        return np.array(
            self.torque(vec3(rates_sp_frd_rad_s), vec3(rates_frd_rad_s), accel, dt_s, landed)
        )

    def torque(self, rates_sp: V3, rates: V3, accel: V3 | None, dt_s: float, landed: bool) -> V3:
        """``update`` on float tuples: the normalised torque as a float tuple."""
        dt = clamp(float(dt_s), 0.000125, 0.02)
        rx, ry, rz = rates
        # NaN setpoint axes: hold the current rate (PX4's vehicle_rates_setpoint handling)
        sx, sy, sz = rates_sp
        isfinite = math.isfinite
        sx, sy, sz = (
            sx if isfinite(sx) else rx,
            sy if isfinite(sy) else ry,
            sz if isfinite(sz) else rz,
        )

        if accel is None:
            prev = self._rates_prev
            raw: V3 = (0.0, 0.0, 0.0)
            if prev is not None:
                raw = ((rx - prev[0]) / dt, (ry - prev[1]) / dt, (rz - prev[2]) / dt)
            self._rates_prev = rates
            accel = self._accel_lpf.apply(raw, dt)

        error = (sx - rx, sy - ry, sz - rz)
        p, d, ff, integral = self._p, self._d, self._ff, self._int
        tx = p[0] * error[0] + integral[0] - d[0] * accel[0] + ff[0] * sx
        ty = p[1] * error[1] + integral[1] - d[1] * accel[1] + ff[1] * sy
        tz = p[2] * error[2] + integral[2] - d[2] * accel[2] + ff[2] * sz
        if not landed:
            self._update_integral(error, dt)

        # mc_rate_control: yaw torque low-pass, against rotor-acceleration torque spikes
        tz = self._yaw_lpf.update(tz, dt)
        return finite_or_zero(tx), finite_or_zero(ty), finite_or_zero(tz)

    def _update_integral(self, error: V3, dt: float) -> None:
        new = []
        for k in range(3):
            e = error[k]
            if self._sat_pos[k] and e > 0.0:
                e = 0.0
            if self._sat_neg[k] and e < 0.0:
                e = 0.0
            # reduce the I gain for large errors (no bounce-back after flips)
            r = e / _I_FACTOR_RATE
            i_factor = 1.0 - r * r
            if not i_factor > 0.0:
                i_factor = 0.0
            candidate = self._int[k] + i_factor * self._i[k] * e * dt
            lim = self._int_lim[k]
            new.append(clamp(candidate, -lim, lim) if math.isfinite(candidate) else self._int[k])
        self._int = (new[0], new[1], new[2])
