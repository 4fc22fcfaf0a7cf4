"""Setpoints on the wire: SET_ATTITUDE_TARGET (attitude or rates), SET_ACTUATOR_CONTROL_TARGET
(torque) and SET_POSITION_TARGET_LOCAL_NED (the baseline), from the frozen setpoints of
:mod:`offboard.setpoints` (already NED/FRD)."""

from __future__ import annotations

from typing import Any

from offboard.link.messages import (
    ATT_IGNORE_ATTITUDE,
    ATT_IGNORE_BODY_RATES,
    MAV_FRAME_LOCAL_NED,
    POS_USE_ALL,
    POS_USE_POSITION_YAW,
)
from offboard.link.transport import Transport
from offboard.setpoints import (
    AttitudeSetpoint,
    PositionSetpoint,
    RatesSetpoint,
    Setpoint,
    TorqueSetpoint,
)


class SetpointService(Transport):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.sent_setpoints = 0
        # SET_ATTITUDE_TARGET with an attitude carries its body rates (type_mask 0), or
        # ignores them (7): the autopilot profile's choice (``AutopilotProfile``)
        self.attitude_body_rates = True

    def send_setpoint(self, time_boot_ms: int, setpoint: Setpoint) -> bool:
        """The setpoint's message, stamped ``time_boot_ms`` (the lockstep answer)."""
        ok = False
        if isinstance(setpoint, AttitudeSetpoint | RatesSetpoint):
            ok = self.send_attitude_target(time_boot_ms, setpoint)
        elif isinstance(setpoint, TorqueSetpoint):
            ok = self.send_actuator_control_target(time_boot_ms * 1000, setpoint)
        elif isinstance(setpoint, PositionSetpoint):
            ok = self.send_position_setpoint(time_boot_ms, setpoint)
        self.sent_setpoints += ok
        return ok

    def send_attitude_target(self, time_boot_ms: int, sp: AttitudeSetpoint | RatesSetpoint) -> bool:
        """SET_ATTITUDE_TARGET: attitude + thrust, with the body rates unless
        ``attitude_body_rates`` is off (then ignored by the type_mask), or (RatesSetpoint)
        body rates + thrust with the attitude ignored."""
        rates = [float(x) for x in sp.body_rates_frd]
        if isinstance(sp, AttitudeSetpoint):
            mask = 0 if self.attitude_body_rates else ATT_IGNORE_BODY_RATES
            q = [float(x) for x in sp.q_ned_frd]
        else:
            mask, q = ATT_IGNORE_ATTITUDE, [1.0, 0.0, 0.0, 0.0]
        return self._send(self.mav.set_attitude_target_send, time_boot_ms & 0xFFFFFFFF,
                          self.target_system, self.target_component, mask, q, *rates,
                          float(sp.thrust_norm))  # fmt: skip

    def send_actuator_control_target(self, time_usec: int, sp: TorqueSetpoint) -> bool:
        """SET_ACTUATOR_CONTROL_TARGET group 0: roll, pitch, yaw torque, thrust."""
        controls = [float(x) for x in sp.torque_norm_frd] + [float(sp.thrust_norm)] + [0.0] * 4
        return self._send(self.mav.set_actuator_control_target_send, time_usec, 0,
                          self.target_system, self.target_component, controls)  # fmt: skip

    def send_position_setpoint(self, time_boot_ms: int, sp: PositionSetpoint) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED with position, velocity, acceleration, yaw, yaw rate."""
        return self._send(
            self.mav.set_position_target_local_ned_send, time_boot_ms & 0xFFFFFFFF,
            self.target_system, self.target_component, MAV_FRAME_LOCAL_NED, POS_USE_ALL,
            *(float(x) for x in sp.pos_ned_m), *(float(x) for x in sp.vel_ned_m_s),
            *(float(x) for x in sp.acc_ned_m_s2), float(sp.yaw_ned_rad), float(sp.yaw_rate_ned_rad_s),
        )  # fmt: skip

    def send_position_target_local_ned(
        self, time_boot_ms: int, pos_ned_m: tuple[float, float, float], yaw_ned_rad: float
    ) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED: position + yaw only."""
        return self._send(
            self.mav.set_position_target_local_ned_send, time_boot_ms & 0xFFFFFFFF,
            self.target_system, self.target_component, MAV_FRAME_LOCAL_NED, POS_USE_POSITION_YAW,
            *pos_ned_m, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw_ned_rad, 0.0,
        )  # fmt: skip
