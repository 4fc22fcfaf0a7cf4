"""The encoders of the telemetry the vehicle sends (``Telemetry``): one ``msg_*`` per
MAVLink message, contents as the reference PX4 v1.18 SIH capture has them
(``docs/sitl-wire.md``). Pure but for the vehicle it reads: no sockets."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as ml
from pymavlink.dialects.v20.common import MAVLink_message as Message

from sitl_plant.mavlink.protocol import (
    MAV_FRAME_LOCAL_NED,
    POS_IGNORE_AXYZ,
    POS_IGNORE_VXYZ,
    POS_IGNORE_XYZ,
    POS_IGNORE_YAW,
    POS_IGNORE_YAW_RATE,
    ProtocolVersion,
)
from sitl_plant.quat import qeuler_zyx, qrotate_inverse

if TYPE_CHECKING:
    from sitl_plant.vehicle import Vehicle

MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT_PX4 = 12
# AUTOPILOT_VERSION of the reference PX4 v1.18 SIH capture
PX4_CAPABILITIES = 0xE8FF
PX4_FLIGHT_SW_VERSION = 0xFF
PX4_OS_SW_VERSION = 0x06122CFF
PX4_CUSTOM_VERSION = (0, 0, 0, 111, 59, 62, 231, 2)
# SYS_STATUS sensor bits PX4 SIH reports once its estimator has converged (reference
# 'sys_status_ready'); PREARM_CHECK is added once the vehicle could arm.
SENSORS_PRESENT = 0x0300402F
SENSORS_ENABLED = 0x0301402F
SENSORS_HEALTH = 0x0320C83F
SENSOR_PREARM_CHECK = 0x10000000
# HIGHRES_IMU.fields_updated: accel, gyro, mag, abs pressure, pressure alt, temperature
HIGHRES_IMU_FIELDS = 0x1BFF
# Earth magnetic field at the default home (Zurich), NED, gauss (reference HIGHRES_IMU)
MAG_NED_GAUSS = (0.216, 0.008, 0.424)
PWM_DISARMED = 900  # PWM_MAIN_DISn: what PX4 SITL shows for idle / unused outputs
PWM_MIN, PWM_MAX = 1000, 2000
SERVO_CHANNELS = 16
# ODOMETRY covariances: a converged EKF's diagonals (reference capture), upper triangle
# (indices 0, 6, 11, 15, 18, 20 are the diagonal of x, y, z, roll, pitch, yaw)
POSE_COV = [0.0] * 21
POSE_COV[0], POSE_COV[6], POSE_COV[11] = 0.0434, 0.0434, 0.0048  # x, y, z (m^2)
POSE_COV[15], POSE_COV[18], POSE_COV[20] = 4.0e-4, 4.0e-4, 0.0353  # roll, pitch, yaw (rad^2)
VEL_COV = [0.0] * 21
VEL_COV[0], VEL_COV[6], VEL_COV[11] = 0.0127, 0.0125, 0.0011  # vx, vy, vz (m^2/s^2)
MAV_ESTIMATOR_TYPE_AUTOPILOT = 8


class Telemetry:
    """What the vehicle tells its peers, at simulated time ``t_us``.

    ``at(t_us)`` moves it to a new step (the vehicle's state is read once per step, on
    the first message that needs it); ``invalidate()`` makes it read again (after a
    command, which may change the status the replies carry). ``encoders`` maps message
    ids to the ``msg_*`` methods, in the order a tick's telemetry leaves: HEARTBEAT
    first, so a peer that meets the vehicle in a datagram knows it before the ODOMETRY
    it must answer; then ODOMETRY, then the rest. An encoder returns None when it has
    nothing to report (no home yet, no position setpoint). ``request_only``: the ids
    sent only on request, never periodically.
    """

    def __init__(self, vehicle: Vehicle, system_id: int, t_us: int, unix0_us: int) -> None:
        self.vehicle = vehicle
        self.system_id = system_id
        self.t_us = t_us
        self._unix0_us = unix0_us  # the wall clock at start (SYSTEM_TIME's unix time)
        self._ping_seq = -1
        self._statustext_id = 0
        self._snap_valid = False
        self.encoders: dict[int, Callable[[], Message | None]] = {
            ml.MAVLINK_MSG_ID_HEARTBEAT: self.msg_heartbeat,
            ml.MAVLINK_MSG_ID_ODOMETRY: self.msg_odometry,
            ml.MAVLINK_MSG_ID_SYS_STATUS: self.msg_sys_status,
            ml.MAVLINK_MSG_ID_SYSTEM_TIME: self.msg_system_time,
            ml.MAVLINK_MSG_ID_TIMESYNC: self.msg_timesync,
            ml.MAVLINK_MSG_ID_ATTITUDE: self.msg_attitude,
            ml.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self.msg_attitude_quaternion,
            ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.msg_local_position_ned,
            ml.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.msg_global_position_int,
            ml.MAVLINK_MSG_ID_HIGHRES_IMU: self.msg_highres_imu,
            ml.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self.msg_extended_sys_state,
            ml.MAVLINK_MSG_ID_BATTERY_STATUS: self.msg_battery_status,
            ml.MAVLINK_MSG_ID_HOME_POSITION: self.msg_home_position,
            ml.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: self.msg_servo_output_raw,
            ml.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: self.msg_actuator_output_status,
            ml.MAVLINK_MSG_ID_ATTITUDE_TARGET: self.msg_attitude_target,
            ml.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: self.msg_position_target_local_ned,
            ml.MAVLINK_MSG_ID_VFR_HUD: self.msg_vfr_hud,
            ml.MAVLINK_MSG_ID_ALTITUDE: self.msg_altitude,
            ml.MAVLINK_MSG_ID_GPS_RAW_INT: self.msg_gps_raw_int,
            ml.MAVLINK_MSG_ID_SCALED_PRESSURE: self.msg_scaled_pressure,
            ml.MAVLINK_MSG_ID_VIBRATION: self.msg_vibration,
            ml.MAVLINK_MSG_ID_PING: self.msg_ping,
            ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.msg_autopilot_version,
            ProtocolVersion.id: ProtocolVersion,
        }
        self.request_only = {ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION, ProtocolVersion.id}

    def at(self, t_us: int) -> None:
        self.t_us = t_us
        self._snap_valid = False

    def invalidate(self) -> None:
        self._snap_valid = False

    @property
    def time_boot_ms(self) -> int:
        return self.t_us // 1000

    def statustexts(self, texts: Iterable[tuple[int, str]]) -> list[Message]:
        """STATUSTEXT messages of ``(severity, text)`` pairs; texts over 50 characters in
        chunks, as PX4."""
        out = []
        for severity, text in texts:
            raw = text.encode("utf-8", errors="replace")
            chunks = [raw[i : i + 50] for i in range(0, len(raw), 50)] or [b""]
            # id 0 is a text of one chunk; a chunked text needs an id of its own (MAVLink)
            msg_id = 0
            if len(chunks) > 1:
                self._statustext_id = self._statustext_id % 0xFFFF + 1
                msg_id = self._statustext_id
            for seq, chunk in enumerate(chunks):
                out.append(ml.MAVLink_statustext_message(int(severity), chunk, msg_id, seq))
        return out

    # -- telemetry contents ---------------------------------------------------------------

    def _snap(self) -> None:
        """Read the vehicle's state once per step (floats, NED / FRD): what the autopilot
        knows (the true state, or its estimate with sensor noise), as PX4 sends EKF2's."""
        if self._snap_valid:
            return
        st = self.vehicle.navigation_state
        self._pos = list(st.pos_ned_m)
        self._vel = list(st.vel_ned_m_s)
        self._q = list(st.q_wxyz)
        self._rates = list(st.rates_frd_rad_s)
        qw, qx, qy, qz = self._q
        self._euler = qeuler_zyx((qw, qx, qy, qz))
        self._global: tuple[float, float, float] | None = None
        self._status_now: Any = None
        self._snap_valid = True

    def _lat_lon_alt(self) -> tuple[float, float, float]:
        self._snap()
        if self._global is None:
            lat, lon, alt = self.vehicle.lat_lon_alt(self._pos)
            self._global = (float(lat), float(lon), float(alt))
        return self._global

    def _status(self) -> Any:
        """``vehicle.status`` once per step (commands invalidate it)."""
        self._snap()
        if self._status_now is None:
            self._status_now = self.vehicle.status
        return self._status_now

    def home(self) -> Any:
        # checked every tick: straight from the commander, not a whole status snapshot
        return self.vehicle.commander.home

    def msg_heartbeat(self) -> Message:
        s = self._status()
        return ml.MAVLink_heartbeat_message(
            MAV_TYPE_QUADROTOR,
            MAV_AUTOPILOT_PX4,
            s.base_mode,
            s.custom_mode,
            int(s.system_status),
            3,
        )

    def msg_sys_status(self) -> Message:
        s = self._status()
        health = SENSORS_HEALTH | (SENSOR_PREARM_CHECK if s.prearm_ok else 0)
        bat = s.battery
        return ml.MAVLink_sys_status_message(
            SENSORS_PRESENT, SENSORS_ENABLED, health, 0,
            min(65535, round(bat.voltage_v * 1000.0)),
            max(-32768, min(32767, round(bat.current_a * 100.0))),
            bat.remaining_pct, 0, 0, 0, 0, 0, 0, 0, 0, 1,
        )  # fmt: skip

    def msg_battery_status(self) -> Message:
        bat = self._status().battery
        voltages = [65535] * 10
        voltages[0] = min(65534, round(bat.voltage_v * 1000.0))
        return ml.MAVLink_battery_status_message(
            0, 1, 1, 32767, voltages,  # id, MAV_BATTERY_FUNCTION_ALL, LIPO, no temperature
            max(-32768, min(32767, round(bat.current_a * 100.0))),
            round(bat.consumed_mah), -1, bat.remaining_pct, 0, int(bat.charge_state),
            [0, 0, 0, 0], 0, 0,
        )  # fmt: skip

    def msg_system_time(self) -> Message:
        return ml.MAVLink_system_time_message(
            self._unix0_us + self.t_us, self.time_boot_ms & 0xFFFFFFFF
        )

    def msg_timesync(self) -> Message:
        return ml.MAVLink_timesync_message(0, self.t_us * 1000)  # a request, as PX4 sends

    def msg_ping(self) -> Message:
        self._ping_seq = (self._ping_seq + 1) & 0xFFFFFFFF
        return ml.MAVLink_ping_message(self.t_us, self._ping_seq, 0, 0)

    def msg_attitude(self) -> Message:
        self._snap()
        r, p, y = self._euler
        wx, wy, wz = self._rates
        return ml.MAVLink_attitude_message(self.time_boot_ms & 0xFFFFFFFF, r, p, y, wx, wy, wz)

    def msg_attitude_quaternion(self) -> Message:
        self._snap()
        qw, qx, qy, qz = self._q
        wx, wy, wz = self._rates
        return ml.MAVLink_attitude_quaternion_message(
            self.time_boot_ms & 0xFFFFFFFF, qw, qx, qy, qz, wx, wy, wz, [0.0, 0.0, 0.0, 0.0]
        )

    def msg_odometry(self) -> Message:
        """PX4 >= 1.14 ODOMETRY as the reference capture has it: frame_id and
        child_frame_id both MAV_FRAME_LOCAL_NED (velocity in NED, not body), q FRD -> NED,
        rates body FRD, estimator_type AUTOPILOT. Without a local position (GPS failed
        for EKF2_NOAID_TOUT) position and velocity are NaN, MAVLink's "unknown"."""
        self._snap()
        x, y, z = self._pos
        vx, vy, vz = self._vel
        if not self.vehicle.position_valid:
            x = y = z = vx = vy = vz = math.nan
        wx, wy, wz = self._rates
        return ml.MAVLink_odometry_message(
            self.t_us, MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_NED, x, y, z, self._q,
            vx, vy, vz, wx, wy, wz, POSE_COV, VEL_COV, 0, MAV_ESTIMATOR_TYPE_AUTOPILOT, 0,
        )  # fmt: skip

    def msg_local_position_ned(self) -> Message | None:
        if not self.vehicle.position_valid:
            return None  # PX4 publishes no valid local position either
        self._snap()
        x, y, z = self._pos
        vx, vy, vz = self._vel
        return ml.MAVLink_local_position_ned_message(
            self.time_boot_ms & 0xFFFFFFFF, x, y, z, vx, vy, vz
        )

    def msg_global_position_int(self) -> Message | None:
        if not self.vehicle.position_valid:
            return None
        lat, lon, alt = self._lat_lon_alt()
        vx, vy, vz = self._vel
        home = self.home()
        rel = alt - home.alt_m if home.valid else -self._pos[2]
        hdg = round(math.degrees(self._euler[2]) * 100.0) % 36000
        return ml.MAVLink_global_position_int_message(
            self.time_boot_ms & 0xFFFFFFFF, round(lat * 1e7), round(lon * 1e7), round(alt * 1000.0),
            round(rel * 1000.0), _clip16(vx * 100.0), _clip16(vy * 100.0), _clip16(vz * 100.0), hdg,
        )  # fmt: skip

    def msg_highres_imu(self) -> Message:
        self._snap()
        sensors = self.vehicle.sensors
        if sensors is not None and sensors.latest_imu is not None:
            # the simulated sensors' last samples
            ax, ay, az = sensors.latest_imu.accel_frd_m_s2
            wx, wy, wz = sensors.latest_imu.gyro_frd_rad_s
            mag = sensors.latest_mag
            if mag is not None:
                mx, my, mz = mag.field_frd_gauss
            else:
                qw, qx, qy, qz = self._q
                mx, my, mz = qrotate_inverse((qw, qx, qy, qz), MAG_NED_GAUSS)
            pressure_hpa, alt = self._baro()
        else:
            ax, ay, az = (float(a) for a in self.vehicle.specific_force_frd())
            wx, wy, wz = self._rates
            qw, qx, qy, qz = self._q
            mx, my, mz = qrotate_inverse((qw, qx, qy, qz), MAG_NED_GAUSS)
            alt = self._lat_lon_alt()[2]
            pressure_hpa = _pressure_hpa(alt)
        return ml.MAVLink_highres_imu_message(
            self.t_us, ax, ay, az, wx, wy, wz, mx, my, mz, pressure_hpa, 0.0, alt, 15.0,
            HIGHRES_IMU_FIELDS, 0,
        )  # fmt: skip

    def _baro(self) -> tuple[float, float]:
        """(pressure hPa, pressure altitude m AMSL): the barometer's last sample with
        sensor noise, else the ISA at the vehicle's altitude."""
        sensors = self.vehicle.sensors
        if sensors is not None and sensors.latest_baro is not None:
            baro = sensors.latest_baro
            return baro.pressure_pa / 100.0, baro.altitude_m
        alt = self._lat_lon_alt()[2]
        return _pressure_hpa(alt), alt

    def msg_scaled_pressure(self) -> Message:
        pressure_hpa, _ = self._baro()
        return ml.MAVLink_scaled_pressure_message(
            self.time_boot_ms & 0xFFFFFFFF, pressure_hpa, 0.0, 1500, 0
        )

    def msg_extended_sys_state(self) -> Message:
        # vtol_state UNDEFINED (0) for a multicopter, as the reference capture
        return ml.MAVLink_extended_sys_state_message(0, int(self._status().landed_state))

    def msg_home_position(self) -> Message | None:
        home = self.home()
        if not home.valid:
            return None  # PX4 sends HOME_POSITION only once it has a home
        hx, hy, hz = home.pos_ned_m
        return ml.MAVLink_home_position_message(
            round(home.lat_deg * 1e7), round(home.lon_deg * 1e7), round(home.alt_m * 1000.0),
            hx, hy, hz, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self.t_us,
        )  # fmt: skip

    def _motor_pwm(self) -> list[int]:
        armed = self._status().armed
        outputs = [float(u) for u in self.vehicle.motor_outputs]
        pwm = [PWM_DISARMED] * SERVO_CHANNELS
        if armed:
            for i, u in enumerate(outputs[:SERVO_CHANNELS]):
                pwm[i] = round(PWM_MIN + (PWM_MAX - PWM_MIN) * min(1.0, max(0.0, u)))
        return pwm

    def msg_servo_output_raw(self) -> Message:
        return ml.MAVLink_servo_output_raw_message(self.t_us & 0xFFFFFFFF, 0, *self._motor_pwm())

    def msg_actuator_output_status(self) -> Message:
        pwm = self._motor_pwm()
        n = len(self.vehicle.motor_outputs)
        values = [float(v) for v in pwm[:n]] + [0.0] * (32 - n)
        return ml.MAVLink_actuator_output_status_message(self.t_us, n, values)

    def msg_attitude_target(self) -> Message:
        sp = self.vehicle.attitude_target
        wx, wy, wz = sp.body_rates_frd_rad_s.tolist()
        return ml.MAVLink_attitude_target_message(
            self.time_boot_ms & 0xFFFFFFFF, 0, sp.q_wxyz.tolist(), wx, wy, wz, sp.thrust_norm
        )

    def msg_position_target_local_ned(self) -> Message | None:
        """The trajectory setpoint the position controller tracks; none is sent while no
        position control runs (disarmed, OFFBOARD attitude / rates / actuators)."""
        sp = self.vehicle.position_target
        if sp is None:
            return None
        pos, vel, acc = sp.pos_ned_m.tolist(), sp.vel_ned_m_s.tolist(), sp.acc_ned_m_s2.tolist()
        mask = 0
        for bits, values in ((POS_IGNORE_XYZ, pos), (POS_IGNORE_VXYZ, vel), (POS_IGNORE_AXYZ, acc)):
            for bit, value in zip(bits, values, strict=True):
                if not math.isfinite(value):
                    mask |= bit
        if not math.isfinite(sp.yaw_rad):
            mask |= POS_IGNORE_YAW
        if not math.isfinite(sp.yaw_rate_rad_s):
            mask |= POS_IGNORE_YAW_RATE
        return ml.MAVLink_position_target_local_ned_message(
            self.time_boot_ms & 0xFFFFFFFF, MAV_FRAME_LOCAL_NED, mask, *pos, *vel, *acc,
            sp.yaw_rad, sp.yaw_rate_rad_s,
        )  # fmt: skip

    def msg_vfr_hud(self) -> Message:
        self._snap()
        vx, vy, vz = self._vel
        alt = self._lat_lon_alt()[2]
        heading = round(math.degrees(self._euler[2])) % 360
        throttle = round(100.0 * min(1.0, max(0.0, self.vehicle.attitude_target.thrust_norm)))
        if not self._status().armed:
            throttle = 0
        return ml.MAVLink_vfr_hud_message(math.nan, math.hypot(vx, vy), heading, throttle, alt, -vz)

    def msg_altitude(self) -> Message:
        alt = self._lat_lon_alt()[2]
        home = self.home()
        rel = alt - home.alt_m if home.valid else -self._pos[2]
        return ml.MAVLink_altitude_message(
            self.t_us, alt, alt, -self._pos[2], rel, math.nan, math.nan
        )

    def msg_gps_raw_int(self) -> Message:
        sensors = self.vehicle.sensors
        fix = None if sensors is None else sensors.latest_gps
        if fix is not None:  # the receiver's last fix
            lat, lon, alt = fix.lat_deg, fix.lon_deg, fix.alt_m
            vx, vy, _ = fix.vel_ned_m_s
        else:
            lat, lon, alt = self._lat_lon_alt()
            vx, vy, _ = self._vel
        cog = round(math.degrees(math.atan2(vy, vx)) * 100.0) % 36000
        alt_mm = round(alt * 1000.0)
        return ml.MAVLink_gps_raw_int_message(
            self.t_us, 3, round(lat * 1e7), round(lon * 1e7), alt_mm, 70, 110,
            min(65534, round(math.hypot(vx, vy) * 100.0)), cog, 10, alt_mm, 900, 1780, 400, 0, 0,
        )  # fmt: skip

    def msg_vibration(self) -> Message:
        return ml.MAVLink_vibration_message(self.t_us, 0.0, 0.0, 0.0, 0, 0, 0)

    def msg_autopilot_version(self) -> Message:
        uid = 0x4954_0000_0000_0000 | self.system_id  # stable, distinct per instance
        return ml.MAVLink_autopilot_version_message(
            PX4_CAPABILITIES, PX4_FLIGHT_SW_VERSION, PX4_FLIGHT_SW_VERSION, PX4_OS_SW_VERSION, 1,
            list(PX4_CUSTOM_VERSION), list(PX4_CUSTOM_VERSION), [0] * 8, 0, 0, uid, [0] * 18,
        )  # fmt: skip


def _clip16(value: float) -> int:
    return max(-32768, min(32767, round(value)))


def _pressure_hpa(alt_amsl_m: float) -> float:
    """ISA static pressure (hPa) at ``alt_amsl_m`` (troposphere)."""
    return 1013.25 * (1.0 - 2.25577e-5 * alt_amsl_m) ** 5.25588
