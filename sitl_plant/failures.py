"""Failure injection (MAV_CMD_INJECT_FAILURE) and PX4's attitude failure detector.

What PX4 v1.18 does, and what this vehicle copies:

- ``SYS_FAILURE_EN`` 0 (default): the MAVLink receiver answers DENIED;
- motors (FAILURE_UNIT_SYSTEM_MOTOR, commander's ``FailureInjector``; instance 1..n, 0 all):
  OFF stops the motor (the allocator does not know: ``CA_FAILURE_MODE`` 0, the vehicle
  loses control), OK restores it; STUCK and WRONG only touch ESC telemetry on PX4, which
  this vehicle has none of: accepted, no effect. Other types: UNSUPPORTED;
- sensors (``SimulatorMavlink::check_failure_injections``): GPS OFF / STUCK / WRONG (WRONG
  offsets the fix by 1 deg and 100 m, its velocity by (+5, -8, +2) m/s), accelerometer,
  gyroscope, magnetometer and barometer OFF / STUCK; OK clears the unit. They act on the
  samples the estimator takes (``SIM_SENS_NOISE`` 1): OFF drops them, STUCK repeats the
  last one. The perfect-state vehicle (``SIM_SENS_NOISE`` 0) has no samples to corrupt;
  there only GPS OFF / OK are supported, as a loss of position;
- GPS OFF for ``EKF2_NOAID_TOUT`` (PX4: the estimator's dead-reckoning limit) makes the
  local position invalid (``position_valid``), which the commander answers by descending;
- PX4's failure detector (``FailureDetector``): roll beyond ``FD_FAIL_R`` or pitch
  beyond ``FD_FAIL_P`` for ``FD_FAIL_R_TTRI`` / ``FD_FAIL_P_TTRI`` is a critical failure
  (``critical``), which the commander answers by ``sitl_plant.commander``'s rules.
"""

from __future__ import annotations

import math
from enum import IntEnum

from sitl_plant.land_detector import Hysteresis
from sitl_plant.modes import MavResult
from sitl_plant.params import ParamTable
from sitl_plant.sensors import BaroSample, GpsSample, ImuSample, MagSample


class FailureUnit(IntEnum):
    """MAVLink FAILURE_UNIT (the ones a multicopter SITL has)."""

    SENSOR_GYRO = 0
    SENSOR_ACCEL = 1
    SENSOR_MAG = 2
    SENSOR_BARO = 3
    SENSOR_GPS = 4
    SYSTEM_MOTOR = 101


class FailureType(IntEnum):
    """MAVLink FAILURE_TYPE."""

    OK = 0
    OFF = 1
    STUCK = 2
    GARBAGE = 3
    WRONG = 4
    SLOW = 5
    DELAYED = 6
    INTERMITTENT = 7


_SENSOR_TYPES = {
    FailureUnit.SENSOR_GPS: {FailureType.OK, FailureType.OFF, FailureType.STUCK, FailureType.WRONG},
    FailureUnit.SENSOR_ACCEL: {FailureType.OK, FailureType.OFF, FailureType.STUCK},
    FailureUnit.SENSOR_GYRO: {FailureType.OK, FailureType.OFF, FailureType.STUCK},
    FailureUnit.SENSOR_MAG: {FailureType.OK, FailureType.OFF, FailureType.STUCK},
    FailureUnit.SENSOR_BARO: {FailureType.OK, FailureType.OFF, FailureType.STUCK},
}
_MOTOR_TYPES = {FailureType.OK, FailureType.OFF, FailureType.STUCK, FailureType.WRONG}
_GPS_WRONG_DEG, _GPS_WRONG_ALT_M = 1.0, 100.0
_GPS_WRONG_VEL = (5.0, -8.0, 2.0)  # m/s, NED (SimulatorMavlink's offsets)


def _wrong_gps(g: GpsSample) -> GpsSample:
    dn, de, dd = _GPS_WRONG_VEL
    vn, ve, vd = g.vel_ned_m_s
    return g._replace(
        lat_deg=g.lat_deg + _GPS_WRONG_DEG, lon_deg=g.lon_deg + _GPS_WRONG_DEG,
        alt_m=g.alt_m + _GPS_WRONG_ALT_M, vel_ned_m_s=(vn + dn, ve + de, vd + dd),
    )  # fmt: skip


class Failures:
    """The injected failures of one vehicle (``n_motors`` rotors; ``has_sensors``: it
    flies on simulated sensors and an estimate, ``SIM_SENS_NOISE`` 1)."""

    def __init__(self, params: ParamTable, n_motors: int, has_sensors: bool) -> None:
        self._params = params
        self._n_motors = n_motors
        self._has_sensors = has_sensors
        self.motor_stop_mask = 0
        self.sensors: dict[FailureUnit, FailureType] = {}  # unit -> OFF / STUCK / WRONG
        self.gps_off_t_s: float | None = None
        self._last_imu: ImuSample | None = None
        self._last: dict[FailureUnit, object] = {}

    # -- the command ------------------------------------------------------------------

    def inject(self, t_s: float, unit: int, ftype: int, instance: int) -> tuple[MavResult, str]:
        """MAV_CMD_INJECT_FAILURE param1-3: the ACK's result and the line PX4 logs."""
        if self._params.get_int("SYS_FAILURE_EN") != 1:
            return MavResult.DENIED, "Failure injection disabled (SYS_FAILURE_EN 0)"
        if unit == FailureUnit.SYSTEM_MOTOR:
            return self._inject_motor(ftype, instance)
        if unit not in _SENSOR_TYPES or ftype not in _SENSOR_TYPES[FailureUnit(unit)]:
            return MavResult.UNSUPPORTED, f"Failure unit {unit} type {ftype} not supported"
        u, f = FailureUnit(unit), FailureType(ftype)
        if not self._has_sensors and not (u is FailureUnit.SENSOR_GPS and f <= FailureType.OFF):
            return MavResult.UNSUPPORTED, "No sensors to fail: the vehicle flies the true state"
        name = u.name.removeprefix("SENSOR_").lower()
        if f is FailureType.OK:
            self.sensors.pop(u, None)
            self._last.pop(u, None)
        else:
            self.sensors[u] = f
        if u is FailureUnit.SENSOR_GPS:
            off = f is FailureType.OFF
            self.gps_off_t_s = (
                (self.gps_off_t_s if self.gps_off_t_s is not None else t_s) if off else None
            )
        return MavResult.ACCEPTED, f"CMD_INJECT_FAILURE, {name} {f.name.lower()}"

    def _inject_motor(self, ftype: int, instance: int) -> tuple[MavResult, str]:
        if ftype not in _MOTOR_TYPES or not 0 <= instance <= self._n_motors:
            return (
                MavResult.UNSUPPORTED,
                f"Motor failure type {ftype} instance {instance} not supported",
            )
        f = FailureType(ftype)
        motors = range(self._n_motors) if instance == 0 else (instance - 1,)
        for i in motors:
            if f is FailureType.OFF:
                self.motor_stop_mask |= 1 << i
            elif f is FailureType.OK:
                self.motor_stop_mask &= ~(1 << i)
        which = "all" if instance == 0 else str(instance)
        return MavResult.ACCEPTED, f"CMD_INJECT_FAILURE, motor {which} {f.name.lower()}"

    # -- effects ----------------------------------------------------------------------

    def stopped(self, motor: int) -> bool:
        return bool(self.motor_stop_mask >> motor & 1)

    def position_valid(self, t_s: float) -> bool:
        """False once GPS has been off for EKF2_NOAID_TOUT (us, as PX4's)."""
        t0 = self.gps_off_t_s
        return t0 is None or t_s - t0 < self._params.get_float("EKF2_NOAID_TOUT") * 1e-6

    def imu(self, sample: ImuSample) -> ImuSample | None:
        """The IMU sample the estimator gets: None (accelerometer or gyroscope off: the
        estimate stops), the last good one's readings (stuck), or ``sample``."""
        accel, gyro = (
            self.sensors.get(FailureUnit.SENSOR_ACCEL),
            self.sensors.get(FailureUnit.SENSOR_GYRO),
        )
        if FailureType.OFF in (accel, gyro):
            return None
        last = self._last_imu
        if last is not None and FailureType.STUCK in (accel, gyro):
            sample = sample._replace(
                accel_frd_m_s2=last.accel_frd_m_s2 if accel else sample.accel_frd_m_s2,
                gyro_frd_rad_s=last.gyro_frd_rad_s if gyro else sample.gyro_frd_rad_s,
            )
        self._last_imu = sample
        return sample

    def slow(
        self,
        gps: list[GpsSample] | None,
        baro: list[BaroSample] | None,
        mag: list[MagSample] | None,
    ) -> tuple[list[GpsSample] | None, list[BaroSample] | None, list[MagSample] | None]:
        """The GPS, baro and mag samples the estimator gets (off: none; stuck: the last
        good one again, restamped; GPS wrong: offset)."""
        if self.sensors.get(FailureUnit.SENSOR_GPS) is FailureType.WRONG and gps:
            gps = [_wrong_gps(g) for g in gps]
        return (
            self._filtered(FailureUnit.SENSOR_GPS, gps, ("t_s", "arrival_t_s")),
            self._filtered(FailureUnit.SENSOR_BARO, baro, ("t_s",)),
            self._filtered(FailureUnit.SENSOR_MAG, mag, ("t_s",)),
        )

    def _filtered(
        self, unit: FailureUnit, samples: list | None, stamps: tuple[str, ...]
    ) -> list | None:
        f = self.sensors.get(unit)
        if f is FailureType.OFF:
            return None
        if not samples:
            return samples
        if f is FailureType.STUCK and unit in self._last:
            last = self._last[unit]
            return [last._replace(**{k: getattr(s, k) for k in stamps}) for s in samples]  # type: ignore[attr-defined]
        self._last[unit] = samples[-1]
        return samples


class AttitudeFailureDetector:
    """PX4 ``FailureDetector::updateAttitudeStatus``: roll / pitch beyond FD_FAIL_R /
    FD_FAIL_P (deg; 0 disables the axis) for FD_FAIL_R_TTRI / FD_FAIL_P_TTRI (s)."""

    def __init__(self, params: ParamTable) -> None:
        self._params = params
        self._roll = Hysteresis(False)
        self._pitch = Hysteresis(False)

    def update(self, t_s: float, roll_rad: float, pitch_rad: float) -> bool:
        """True while the attitude counts as a critical failure."""
        p = self._params
        critical = False
        for h, angle, limit, ttri in (
            (self._roll, roll_rad, "FD_FAIL_R", "FD_FAIL_R_TTRI"),
            (self._pitch, pitch_rad, "FD_FAIL_P", "FD_FAIL_P_TTRI"),
        ):
            max_deg = p.get_float(limit)
            h.delay_to_true_s = p.get_float(ttri)
            over = max_deg > 0.0 and abs(angle) > math.radians(max_deg)
            critical = h.update(over, t_s) or critical
        return critical
