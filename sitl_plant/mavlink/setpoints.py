"""SET_ATTITUDE_TARGET, SET_POSITION_TARGET_LOCAL_NED and SET_ACTUATOR_CONTROL_TARGET
into the vehicle's setpoints, with PX4's type_mask rules (body rates are a rate setpoint
unless bits 0-2 ignore them); in lockstep each of them also answers a tick."""

from __future__ import annotations

import math
import struct
from collections import Counter
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any

from sitl_plant.mavlink.protocol import (
    MAV_FRAME_BODY_NED,
    MAV_FRAME_LOCAL_NED,
    POS_FORCE_SET,
    POS_IGNORE_AXYZ,
    POS_IGNORE_VXYZ,
    POS_IGNORE_XYZ,
    POS_IGNORE_YAW,
    POS_IGNORE_YAW_RATE,
    Vec3,
    WireEvent,
    masked,
    payload,
)
from sitl_plant.mavlink.wire import Link, Wire
from sitl_plant.quat import qrotate, qyaw

if TYPE_CHECKING:
    from sitl_plant.vehicle import Vehicle

# SET_ATTITUDE_TARGET type_mask bits
ATT_IGNORE_ROLL_RATE = 1
ATT_IGNORE_PITCH_RATE = 2
ATT_IGNORE_YAW_RATE = 4
ATT_THRUST_BODY_SET = 32
ATT_IGNORE_THRUST = 64
ATT_IGNORE_ATTITUDE = 128


class Setpoints:
    """The setpoint handlers of one vehicle: ``handlers`` maps message types to them.
    ``answer_tick(link, time_boot_ms)`` hears a setpoint's stamp as a lockstep answer;
    ``send_statustexts`` reports a refused setpoint as PX4 does."""

    def __init__(
        self,
        vehicle: Vehicle,
        wire: Wire,
        answer_tick: Callable[[Link, int], None],
        send_statustexts: Callable[[Iterable[tuple[int, str]]], None],
    ) -> None:
        self._vehicle = vehicle
        self._wire = wire
        self._counters: Counter[str] = wire.counters
        self._answer_tick = answer_tick
        self._send_statustexts = send_statustexts
        self.handlers = {
            "SET_ATTITUDE_TARGET": self.on_set_attitude_target,
            "SET_POSITION_TARGET_LOCAL_NED": self.on_set_position_target_local_ned,
            "SET_ACTUATOR_CONTROL_TARGET": self.on_set_actuator_control_target,
        }

    def on_set_attitude_target(self, link: Link, msg: Any) -> None:
        if not self._wire.for_us(msg.target_system, msg.target_component):
            return
        self._answer_tick(link, msg.time_boot_ms)
        mask = msg.type_mask
        attitude = not mask & ATT_IGNORE_ATTITUDE
        rates = not mask & ATT_IGNORE_ROLL_RATE and not mask & ATT_IGNORE_PITCH_RATE
        if not (attitude or rates):
            self._counters[WireEvent.INVALID_SETPOINT] += 1
            return
        thrust = math.nan if mask & ATT_IGNORE_THRUST else msg.thrust
        if mask & ATT_THRUST_BODY_SET:
            # MAVLink 2 extension thrust_body[3] (bytes 39..51), unknown to pymavlink 2.4.50
            raw = (payload(msg) + bytes(51))[39:51]
            thrust = -struct.unpack("<3f", raw)[2]  # multicopter: thrust along -z body
        q = msg.q
        accepted = self._vehicle.set_attitude_target(
            (q[0], q[1], q[2], q[3]) if attitude else None,
            (
                math.nan if mask & ATT_IGNORE_ROLL_RATE else msg.body_roll_rate,
                math.nan if mask & ATT_IGNORE_PITCH_RATE else msg.body_pitch_rate,
                math.nan if mask & ATT_IGNORE_YAW_RATE else msg.body_yaw_rate,
            ),
            thrust,
        )
        if not accepted:
            self._counters[WireEvent.INVALID_SETPOINT] += 1

    def on_set_position_target_local_ned(self, link: Link, msg: Any) -> None:
        if not self._wire.for_us(msg.target_system, msg.target_component):
            return
        self._answer_tick(link, msg.time_boot_ms)
        mask = msg.type_mask
        nan = math.nan
        vel = masked(mask, POS_IGNORE_VXYZ, (msg.vx, msg.vy, msg.vz))
        acc = masked(mask, POS_IGNORE_AXYZ, (msg.afx, msg.afy, msg.afz))
        if msg.coordinate_frame == MAV_FRAME_LOCAL_NED:
            pos = masked(mask, POS_IGNORE_XYZ, (msg.x, msg.y, msg.z))
        elif msg.coordinate_frame == MAV_FRAME_BODY_NED:
            pos = (nan, nan, nan)
            vel, acc = self._body_ned_to_local(mask, vel, acc)
        else:
            self._reject_setpoint(
                f"SET_POSITION_TARGET_LOCAL_NED coordinate frame {msg.coordinate_frame} unsupported"
            )
            return
        if any(math.isfinite(a) for a in acc) and mask & POS_FORCE_SET:
            self._reject_setpoint("SET_POSITION_TARGET_LOCAL_NED force not supported")
            return
        if not any(math.isfinite(x) for x in (*pos, *vel, *acc)):
            self._reject_setpoint("SET_POSITION_TARGET_LOCAL_NED invalid")
            return
        accepted = self._vehicle.set_position_target_local_ned(
            pos,
            vel,
            acc,
            nan if mask & POS_IGNORE_YAW else msg.yaw,
            nan if mask & POS_IGNORE_YAW_RATE else msg.yaw_rate,
        )
        if not accepted:
            self._counters[WireEvent.INVALID_SETPOINT] += 1

    def _body_ned_to_local(self, mask: int, vel: Vec3, acc: Vec3) -> tuple[Vec3, Vec3]:
        """MAV_FRAME_BODY_NED as PX4: velocity rotated by the yaw, acceleration by the
        attitude, each only when none of its three components is ignored."""
        nan3 = (math.nan, math.nan, math.nan)
        qw, qx, qy, qz = self._vehicle.navigation_state.q_wxyz  # PX4: its estimate
        out_vel = nan3
        if not mask & (POS_IGNORE_VXYZ[0] | POS_IGNORE_VXYZ[1] | POS_IGNORE_VXYZ[2]):
            yaw = qyaw((qw, qx, qy, qz))
            c, s = math.cos(yaw), math.sin(yaw)
            out_vel = (c * vel[0] - s * vel[1], s * vel[0] + c * vel[1], vel[2])
        out_acc = nan3
        if not mask & (POS_IGNORE_AXYZ[0] | POS_IGNORE_AXYZ[1] | POS_IGNORE_AXYZ[2]):
            out_acc = qrotate((qw, qx, qy, qz), acc)
        return out_vel, out_acc

    def on_set_actuator_control_target(self, link: Link, msg: Any) -> None:
        """Group 0: controls[0..3] = roll, pitch, yaw torque (normalised, -1..1) and
        thrust (0..1). PX4 has no handler for it since v1.14: ignored unless the vehicle
        accepts actuator setpoints (the torque mode). Its stamp still answers a lockstep
        tick: the lockstep protocol is the SITL's, not PX4's."""
        if not self._wire.for_us(msg.target_system, msg.target_component):
            return
        self._answer_tick(link, msg.time_usec // 1000)
        if not self._vehicle.accept_actuator_setpoints:
            self._counters[WireEvent.IGNORED] += 1
            return
        if msg.group_mlx != 0:
            self._counters[WireEvent.INVALID_SETPOINT] += 1
            return
        c = msg.controls
        if not self._vehicle.set_actuator_control_target((c[0], c[1], c[2]), c[3]):
            self._counters[WireEvent.INVALID_SETPOINT] += 1

    def _reject_setpoint(self, text: str) -> None:
        self._counters[WireEvent.INVALID_SETPOINT] += 1
        self._send_statustexts([(2, text + "\t")])  # PX4: mavlink_log_critical
