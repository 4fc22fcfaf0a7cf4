"""A scripted ArduCopter-like vehicle for the tests of flmpc's ArduPilot profile: a
pymavlink UDP peer in a thread, in real time (vehicle time = its ``clock`` since start,
the wall clock unless a test gives another).

What it does the way ArduCopter does (``docs/ardupilot.md``; source and a measured
ArduCopter 4.8 SITL): HEARTBEAT with autopilot ARDUPILOTMEGA (3), type QUADROTOR and
custom_mode the mode number; no stream until SET_MESSAGE_INTERVAL asks (ATTITUDE in
Euler angles and LOCAL_POSITION_NED; ATTITUDE_QUATERNION only if ``quaternion``);
PARAM_REQUEST_READ / PARAM_SET answered with PARAM_VALUE (integers cast to the float);
one COMMAND_ACK per command: DO_SET_MODE ACCEPTED or FAILED, arming FAILED with
"PreArm: Need Position Estimate" for ``arm_refused_s`` after start (or the first
``arm_refusals`` requests), NAV_TAKEOFF only
armed in GUIDED (param7: metres above home); SET_ATTITUDE_TARGET only in GUIDED, its
thrust a climb rate unless GUID_OPTIONS bit 3, GUID_TIMEOUT 3 s (then level, climb 0);
LAND descends and disarms on the ground.

SET_ATTITUDE_TARGET's body rates as ArduCopter's GUIDED reads them
(``GCS_MAVLINK_Copter::handle_message_set_attitude_target``, ``ModeGuided::set_angle``
and ``angle_control_run``, ``AC_AttitudeControl::input_quaternion``): all three taken or
all three ignored (``type_mask`` bits 0-2), anything between is ill-defined and GUIDED
holds its position, as it does when the thrust is ignored (bit 6); with the attitude
ignored (bit 7) the rates are flown as rates; with an attitude, the rates are not a
second setpoint (PX4's way) but advance the stored attitude target every attitude-loop
tick until the next message replaces it (``input_quaternion`` integrates
``attitude_desired_quat`` in place by the rates): the target runs on between messages
instead of holding.

And what the measured SITL does (``tests/data/ardupilot-sitl/README.md``): no
LOCAL_POSITION_NED (and "Need Position Estimate") until its EKF uses GPS
(``ekf_gps_s``, 42 s on the SITL); disarm refused unless landed; NAV_TAKEOFF climbing
at ~1 m/s and still climbing within 0.5 m of the height; ``ATC_ANGLE_BOOST`` (on by
default) dividing the thrust of GUIDED's thrust setpoints by the cosine of the target
tilt; ``MOT_THST_HOVER`` learned (10 s time constant) only in a level hover of its own
(climb under 0.6 m/s, tilt under 5 deg), never while SET_ATTITUDE_TARGET flies it;
after ``GUID_TIMEOUT`` the height held, the horizontal velocity kept (no position hold);
the GCS failsafe (``FS_GCS_ENABLE``, off by default) watching the heartbeat of system
``MAV_GCS_SYSID`` (255 by default) and landing ``FS_GCS_TIMEOUT`` after its last one.

What it does not: any real dynamics. A point mass under the commanded thrust along a
body z axis that follows the commanded attitude with a first-order lag; no EKF, no
input shaping, no wind. Its heartbeat period is a parameter (ArduPilot's is 1 s).
"""

from __future__ import annotations

import contextlib
import math
import os
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as ml

GUIDED, LOITER, LAND, BRAKE, STABILIZE = 4, 5, 9, 17, 0
KNOWN_MODES = {
    0: "STABILIZE",
    2: "ALT_HOLD",
    4: "GUIDED",
    5: "LOITER",
    6: "RTL",
    9: "LAND",
    17: "BRAKE",
}
ARMABLE = {0, 2, 4, 5}
G = 9.80665
GUID_OPTIONS_THRUST = 8
RATES_IGNORED, THRUST_IGNORED, ATTITUDE_IGNORED = 0b111, 64, 128  # type_mask bits
GUID_TIMEOUT_S = 3.0
MIN_INTERVAL_US = 3000  # measured: ATTITUDE up to 333 Hz, 400 Hz DENIED
HOVER_LEARN_TAU_S = 10.0  # MOT_THST_HOVER's learning (measured: 0.386 after 6 s from 0.390)
LEVEL_CLIMB_M_S, LEVEL_TILT_RAD = 0.6, math.radians(5.0)  # ArduCopter's "level hover"
LAND_DETECT_S = 1.0  # on the ground with low thrust this long: landed (disarm accepted)


@dataclass
class Setpoint:
    t_s: float
    type_mask: int
    q: tuple[float, float, float, float]
    rates: tuple[float, float, float]
    thrust: float


@dataclass
class ArduCopterLike:
    """Run with :meth:`start` (sends to ``127.0.0.1:peer_port``), stop with :meth:`stop`."""

    peer_port: int
    guid_options: int = 0
    hover_thrust: float = 0.4  # the true hover thrust (normalised)
    mot_thst_hover: float | None = None  # the parameter's value (default: hover_thrust)
    hover_learn: int = 2  # MOT_HOVER_LEARN: 0 off, 1 learn, 2 learn and save
    angle_boost: int = 1  # ATC_ANGLE_BOOST
    ekf_gps_s: float = 0.0  # no LOCAL_POSITION_NED (nor arming) before this vehicle time
    fs_gcs_enable: int = 0  # FS_GCS_ENABLE: any non-zero lands here (5 Land, 7 Brake or Land)
    gcs_sysid: int = 255  # MAV_GCS_SYSID
    fs_gcs_timeout_s: float = 5.0  # FS_GCS_TIMEOUT
    clock: Callable[[], float] = time.monotonic
    arm_refused_s: float = 0.0  # "PreArm: Need Position Estimate" this long after start
    arm_refusals: int = 0  # ... or for this many arming requests (independent of start-up time)
    quaternion: bool = False  # answer ATTITUDE_QUATERNION requests (else DENIED)
    heartbeat_s: float = 1.0
    attitude_tau_s: float = 0.15
    climb_m_s: float = 1.0  # takeoff climb (measured ~1 m/s)
    land_m_s: float = 1.5
    tick_s: float = 0.0025
    # records
    commands: list[tuple[int, tuple[float, ...]]] = field(default_factory=list)
    modes_requested: list[int] = field(default_factory=list)
    setpoints: list[Setpoint] = field(default_factory=list)
    param_sets: list[tuple[str, float]] = field(default_factory=list)
    events: list[tuple[float, str]] = field(default_factory=list)  # (t, "armed" / "mode 4" / ...)
    intervals_us: dict[int, int] = field(default_factory=dict)
    max_height_m: float = 0.0

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.mav = ml.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser = ml.MAVLink(None)
        self.parser.robust_parsing = True
        self.mode = STABILIZE
        self.armed = False
        self.sub = "hold"  # GUIDED: "hold", "takeoff", "angle"
        self.takeoff_alt_m = 0.0
        self.pos = [0.0, 0.0, 0.0]  # NED, home at the origin
        self.vel = [0.0, 0.0, 0.0]
        self.euler = [0.0, 0.0, 0.3]  # roll, pitch, yaw (FRD -> NED)
        self.rates = [0.0, 0.0, 0.0]
        self.target: Setpoint | None = None
        # GUIDED's attitude target: the message's, advanced by its rates until the next
        self.target_q = (1.0, 0.0, 0.0, 0.0)
        self._target_q_of: Setpoint | None = None
        self.landed_since: float | None = None
        self.params: dict[str, tuple[float, int]] = {
            "GUID_OPTIONS": (float(self.guid_options), ml.MAV_PARAM_TYPE_INT32),
            "MOT_THST_HOVER": (self.hover_thrust if self.mot_thst_hover is None else self.mot_thst_hover,
                               ml.MAV_PARAM_TYPE_REAL32),
            "GUID_TIMEOUT": (GUID_TIMEOUT_S, ml.MAV_PARAM_TYPE_REAL32),
            "MOT_HOVER_LEARN": (float(self.hover_learn), ml.MAV_PARAM_TYPE_INT8),
            "ATC_ANGLE_BOOST": (float(self.angle_boost), ml.MAV_PARAM_TYPE_INT8),
            "FS_GCS_ENABLE": (float(self.fs_gcs_enable), ml.MAV_PARAM_TYPE_INT8),
            "FS_GCS_TIMEOUT": (self.fs_gcs_timeout_s, ml.MAV_PARAM_TYPE_REAL32),
            "MAV_GCS_SYSID": (float(self.gcs_sysid), ml.MAV_PARAM_TYPE_INT16),
            "MAV_GCS_SYSID_HI": (0.0, ml.MAV_PARAM_TYPE_INT16),
        }  # fmt: skip
        self.gcs_seen_s: float | None = None  # last heartbeat from MAV_GCS_SYSID
        self.gcs_failsafe = False
        self.flown = False  # left the ground since arming (disarm then needs a landing)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._t0 = self.clock()
        self._next_due: dict[int, float] = {}
        self._lock = threading.Lock()

    # -- running ----------------------------------------------------------------------------

    def start(self) -> ArduCopterLike:
        self._t0 = self.clock()
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.sock.close()

    def now(self) -> float:
        return self.clock() - self._t0

    def height_m(self) -> float:
        return -self.pos[2]

    def _send(self, msg: Any) -> None:
        with contextlib.suppress(OSError):  # nobody listening yet
            self.sock.sendto(bytes(msg.pack(self.mav)), ("127.0.0.1", self.peer_port))

    def _run(self) -> None:
        next_hb = 0.0
        last = self.now()
        while not self._stop.is_set():
            ready, _, _ = select.select([self.sock], [], [], self.tick_s)
            if ready:
                self._receive()
            t = self.now()
            with self._lock:
                self._step(t, t - last)
            last = t
            if t >= next_hb:
                next_hb = t + self.heartbeat_s
                self._heartbeat()
            self._streams(t)

    def _heartbeat(self) -> None:
        base = ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            ml.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
        )
        status = ml.MAV_STATE_ACTIVE if self.armed else ml.MAV_STATE_STANDBY
        self._send(ml.MAVLink_heartbeat_message(ml.MAV_TYPE_QUADROTOR, ml.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                base, self.mode, status, 3))  # fmt: skip

    def _streams(self, t: float) -> None:
        boot_ms = int(t * 1000)
        for msg_id, interval_us in list(self.intervals_us.items()):
            if interval_us <= 0 or t < self._next_due.get(msg_id, 0.0):
                continue
            self._next_due[msg_id] = t + interval_us * 1e-6
            roll, pitch, yaw = self.euler
            if msg_id == ml.MAVLINK_MSG_ID_ATTITUDE:
                self._send(ml.MAVLink_attitude_message(boot_ms, roll, pitch, yaw, *self.rates))
            elif msg_id == ml.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
                q = _quat_from_euler(roll, pitch, yaw)
                self._send(
                    ml.MAVLink_attitude_quaternion_message(boot_ms, *q, *self.rates, [0.0] * 4)
                )
            elif msg_id == ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED and t >= self.ekf_gps_s:
                self._send(ml.MAVLink_local_position_ned_message(boot_ms, *self.pos, *self.vel))

    # -- receiving --------------------------------------------------------------------------

    def _receive(self) -> None:
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except (BlockingIOError, OSError):
                return
            for msg in self.parser.parse_buffer(data) or []:
                with self._lock:
                    self._handle(msg)

    def _ack(self, command: int, result: int, msg: Any) -> None:
        self._send(
            ml.MAVLink_command_ack_message(
                command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def _text(self, text: str, severity: int = ml.MAV_SEVERITY_CRITICAL) -> None:
        self._send(ml.MAVLink_statustext_message(severity, text.encode(), 0, 0))

    def _param_value(self, name: str) -> None:
        value, kind = self.params[name]
        index = sorted(self.params).index(name)
        self._send(
            ml.MAVLink_param_value_message(name.encode(), value, kind, len(self.params), index)
        )

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        t = self.now()
        if kind == "COMMAND_LONG":
            params = (
                msg.param1,
                msg.param2,
                msg.param3,
                msg.param4,
                msg.param5,
                msg.param6,
                msg.param7,
            )
            self.commands.append((msg.command, params))
            self._ack(msg.command, self._command(msg.command, params, t), msg)
        elif kind == "PARAM_REQUEST_READ":
            name = _text_of(msg.param_id)
            if name in self.params:
                self._param_value(name)
        elif kind == "PARAM_SET":
            name = _text_of(msg.param_id)
            if name in self.params:
                value = float(msg.param_value)
                kind_ = self.params[name][1]
                self.params[name] = (
                    float(int(value)) if kind_ == ml.MAV_PARAM_TYPE_INT32 else value,
                    kind_,
                )
                self.param_sets.append((name, value))
                self._param_value(name)
        elif kind == "SET_ATTITUDE_TARGET":
            if self.mode != GUIDED:
                return  # ArduCopter: only in a guided mode
            sp = Setpoint(t, msg.type_mask, tuple(msg.q), (msg.body_roll_rate, msg.body_pitch_rate,
                          msg.body_yaw_rate), msg.thrust)  # type: ignore[arg-type]  # fmt: skip
            self.setpoints.append(sp)
            rates_ignored = msg.type_mask & RATES_IGNORED
            if rates_ignored not in (0, RATES_IGNORED) or msg.type_mask & THRUST_IGNORED:
                self.sub = "hold"  # ArduCopter: ill-defined, mode_guided.hold_position()
                self.target = None
            elif self.armed:
                self.target = sp
                self.sub = "angle"
        elif kind == "HEARTBEAT" and msg.get_srcSystem() == int(self.params["MAV_GCS_SYSID"][0]):
            self.gcs_seen_s = t
        elif kind == "TIMESYNC" and msg.tc1 == 0:
            self._send(ml.MAVLink_timesync_message(time.monotonic_ns(), msg.ts1))

    def _command(self, command: int, p: tuple[float, ...], t: float) -> int:
        if command == ml.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval = int(p[0]), int(p[1])
            supported = {ml.MAVLINK_MSG_ID_ATTITUDE, ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED}
            if self.quaternion:
                supported.add(ml.MAVLINK_MSG_ID_ATTITUDE_QUATERNION)
            if msg_id not in supported or 0 < interval < MIN_INTERVAL_US:
                return ml.MAV_RESULT_DENIED
            self.intervals_us[msg_id] = 250_000 if interval == 0 else interval
            return ml.MAV_RESULT_ACCEPTED
        if command == ml.MAV_CMD_DO_SET_MODE:
            mode = int(p[1])
            self.modes_requested.append(mode)
            if not int(p[0]) & ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or mode not in KNOWN_MODES:
                return ml.MAV_RESULT_FAILED
            self._set_mode(mode, t)
            return ml.MAV_RESULT_ACCEPTED
        if command == ml.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] >= 0.5:
                if t < max(self.arm_refused_s, self.ekf_gps_s) or self.arm_refusals > 0:
                    self.arm_refusals -= 1
                    self._text("PreArm: Need Position Estimate")
                    return ml.MAV_RESULT_FAILED
                if self.mode not in ARMABLE:
                    self._text("Arm: Mode not armable")
                    return ml.MAV_RESULT_FAILED
                self.armed = True
                self.flown = False
                self.events.append((t, "armed"))
                return ml.MAV_RESULT_ACCEPTED
            if not self._landed(t):  # ArduCopter: not in flight, also just above the ground
                self.events.append((t, "disarm refused"))
                return ml.MAV_RESULT_FAILED
            self._disarm(t)
            return ml.MAV_RESULT_ACCEPTED
        if command == ml.MAV_CMD_NAV_TAKEOFF:
            if not self.armed or self.mode != GUIDED or self.height_m() > 0.05 or not p[6] > 0:
                return ml.MAV_RESULT_FAILED
            self.takeoff_alt_m = float(p[6])
            self.sub = "takeoff"
            self.events.append((t, "takeoff"))
            return ml.MAV_RESULT_ACCEPTED
        return ml.MAV_RESULT_UNSUPPORTED

    def _set_mode(self, mode: int, t: float) -> None:
        if mode != self.mode:
            self.mode = mode
            self.sub = "hold"
            self.target = None
            self.events.append((t, f"mode {mode}"))

    def _disarm(self, t: float) -> None:
        if self.armed:
            self.armed = False
            self.events.append((t, "disarmed"))

    # -- the vehicle ------------------------------------------------------------------------

    def _step(self, t: float, dt: float) -> None:
        if dt <= 0.0:
            return
        if not self.armed:
            self.vel = [0.0, 0.0, 0.0]
            self.rates = [0.0, 0.0, 0.0]
            return
        self._gcs_failsafe_check(t)
        level = [0.0, 0.0, self.euler[2]]
        acc: list[float] | None = None
        if self.mode == GUIDED and self.sub == "angle" and self.target is not None:
            sp = self.target
            if t - sp.t_s > GUID_TIMEOUT_S:
                self._follow(level, dt)
                self._climb_rate(0.0, dt)
            else:
                if sp.type_mask & ATTITUDE_IGNORED:  # integrate the body rates
                    target = [a + r * dt for a, r in zip(self.euler, sp.rates, strict=True)]
                else:
                    if self._target_q_of is not sp:  # a new message: its attitude
                        self.target_q, self._target_q_of = sp.q, sp
                    if not sp.type_mask & RATES_IGNORED:  # the target runs on with them
                        self.target_q = _advanced(self.target_q, sp.rates, dt)
                    target = list(_euler_from_quat(self.target_q))
                self._follow(target, dt)
                if int(self.params["GUID_OPTIONS"][0]) & GUID_OPTIONS_THRUST:
                    # ATC_ANGLE_BOOST: the throttle over the cosine of the target tilt (its
                    # attitude target; with rates only, integrated from where it is)
                    boost = 1.0
                    if int(self.params["ATC_ANGLE_BOOST"][0]):
                        boost = 1.0 / min(1.0, max(0.1, math.cos(target[0]) * math.cos(target[1])))
                    acc = self._thrust_acc(G * max(0.0, sp.thrust) * boost / self.hover_thrust)
                else:  # ArduCopter: thrust 0.5 is hold, 1 climbs at WPNAV_SPEED_UP
                    self._climb_rate(
                        (min(max(sp.thrust, 0.0), 1.0) - 0.5) * 2.0 * self.climb_m_s, dt
                    )
        elif self.mode == GUIDED and self.sub == "takeoff":
            self._follow(level, dt)
            self._brake_xy(dt)
            remaining = self.takeoff_alt_m - self.height_m()
            self.vel[2] = -min(self.climb_m_s, max(0.0, 2.0 * remaining))
            if remaining < 0.02:
                self.sub = "hold"
        elif self.mode == LAND:
            self._follow(level, dt)
            self._brake_xy(dt)
            self.vel[2] = self.land_m_s
        else:  # GUIDED hold, BRAKE, LOITER, other modes: stop and hold
            self._follow(level, dt)
            self._brake_xy(dt)
            self._climb_rate(0.0, dt)
            self._learn_hover(dt)
        if acc is not None:
            self.vel = [v + a * dt for v, a in zip(self.vel, acc, strict=True)]
        self.pos = [p + v * dt for p, v in zip(self.pos, self.vel, strict=True)]
        self.max_height_m = max(self.max_height_m, self.height_m())
        self.flown = self.flown or self.height_m() > 0.05
        if self.pos[2] >= 0.0:  # the ground
            self.pos[2] = 0.0
            self.vel = [0.0, 0.0, min(0.0, self.vel[2])]
            if self.mode == LAND or (
                self.sub == "angle" and self.target is not None and self.target.thrust < 0.1
            ):
                self.landed_since = t if self.landed_since is None else self.landed_since
                if t - self.landed_since > LAND_DETECT_S:
                    self._disarm(t)
        else:
            self.landed_since = None

    def _landed(self, t: float) -> bool:
        """ArduCopter's land detector: before the take-off on the ground; after it, low
        thrust on the ground for ``LAND_DETECT_S``."""
        if not self.flown:
            return self.height_m() <= 0.05
        return self.landed_since is not None and t - self.landed_since >= LAND_DETECT_S

    def _learn_hover(self, dt: float) -> None:
        """MOT_THST_HOVER towards the throttle of a level hover of its own (the throttle
        that holds the height is the true hover thrust here)."""
        roll, pitch, _ = self.euler
        level = abs(self.vel[2]) < LEVEL_CLIMB_M_S and max(abs(roll), abs(pitch)) < LEVEL_TILT_RAD
        if self.hover_learn and level and self.height_m() > 0.05:
            value, kind = self.params["MOT_THST_HOVER"]
            value += (self.hover_thrust - value) * min(1.0, dt / HOVER_LEARN_TAU_S)
            self.params["MOT_THST_HOVER"] = (value, kind)

    def _gcs_failsafe_check(self, t: float) -> None:
        """FS_GCS_ENABLE: once a heartbeat of MAV_GCS_SYSID was seen, FS_GCS_TIMEOUT
        without one lands an armed vehicle (ArduCopter's failsafe_gcs_check)."""
        if (
            int(self.params["FS_GCS_ENABLE"][0]) == 0
            or self.gcs_seen_s is None
            or self.gcs_failsafe
        ):
            return
        if t - self.gcs_seen_s > self.params["FS_GCS_TIMEOUT"][0]:
            self.gcs_failsafe = True
            self.events.append((t, "gcs failsafe"))
            self._text("GCS Failsafe")
            self._set_mode(LAND, t)

    def _follow(self, target: list[float], dt: float) -> None:
        k = min(1.0, dt / self.attitude_tau_s)
        new = []
        for a, b in zip(self.euler, target, strict=True):
            diff = math.remainder(b - a, 2.0 * math.pi)
            new.append(a + k * diff)
        self.rates = [
            (n - a) / dt for n, a in zip(new, self.euler, strict=True)
        ]  # Euler rates, small angles
        self.euler = new

    def _brake_xy(self, dt: float) -> None:
        k = min(1.0, dt / 0.3)
        self.vel[0] -= k * self.vel[0]
        self.vel[1] -= k * self.vel[1]

    def _climb_rate(self, climb_m_s: float, dt: float) -> None:
        k = min(1.0, dt / 0.3)
        self.vel[2] += k * (-climb_m_s - self.vel[2])

    def _thrust_acc(self, accel_m_s2: float) -> list[float]:
        """NED acceleration of a specific thrust ``accel_m_s2`` along body -z, and gravity."""
        roll, pitch, yaw = self.euler
        cr, sr, cp, sp, cy, sy = (
            math.cos(roll),
            math.sin(roll),
            math.cos(pitch),
            math.sin(pitch),
            math.cos(yaw),
            math.sin(yaw),
        )
        # third column of R (FRD -> NED, ZYX), times -accel
        zx = cy * sp * cr + sy * sr
        zy = sy * sp * cr - cy * sr
        zz = cp * cr
        return [-accel_m_s2 * zx, -accel_m_s2 * zy, G - accel_m_s2 * zz]


def _text_of(field_value: Any) -> str:
    text = (
        field_value.decode("ascii", "replace")
        if isinstance(field_value, bytes)
        else str(field_value)
    )
    return text.rstrip("\x00")


def _euler_from_quat(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def _advanced(
    q: tuple[float, float, float, float], rates_frd: tuple[float, float, float], dt: float
) -> tuple[float, float, float, float]:
    """``q`` turned by the body rates for ``dt`` (q * exp(rates dt / 2)), normalised."""
    rx, ry, rz = (r * dt for r in rates_frd)
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle < 1e-12:
        return q
    k = math.sin(0.5 * angle) / angle
    dw, dx, dy, dz = math.cos(0.5 * angle), rx * k, ry * k, rz * k
    w, x, y, z = q
    out = (
        w * dw - x * dx - y * dy - z * dz,
        w * dx + x * dw + y * dz - z * dy,
        w * dy - x * dz + y * dw + z * dx,
        w * dz + x * dy - y * dx + z * dw,
    )
    norm = math.sqrt(sum(c * c for c in out))
    return out[0] / norm, out[1] / norm, out[2] / norm, out[3] / norm


def _quat_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)  # fmt: skip
