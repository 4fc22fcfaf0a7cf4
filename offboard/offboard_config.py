"""What one offboard mission is asked to do: the setpoint mode and rate, the timings of
each phase, the safety limits, how the link is treated. Built once, before the process."""

from __future__ import annotations

from dataclasses import dataclass, field

from offboard.hover_thrust import HoverThrustParams
from offboard.setpoints import SetpointMode


@dataclass(frozen=True)
class OffboardConfig:
    setpoint_mode: SetpointMode
    rate_hz: float
    duration_s: float
    takeoff_altitude_m: float
    lead_s: float  # setpoint lead (offboard.setpoints.lead_time_s)
    lockstep: bool = True
    heartbeat_timeout_s: float = 10.0  # wall
    # wall; None: the autopilot profile's (PX4 10 s, ArduPilot 90 s: its EKF's GPS start)
    position_timeout_s: float | None = None
    command_timeout_s: float = 1.0  # wall, per try
    command_retries: int = 3
    arm_retries: int = 5
    takeoff_timeout_s: float = 60.0  # vehicle time
    takeoff_settled_m_s: float = 0.1  # a GUIDED takeoff is done below this speed (near the height)
    pre_offboard_stream_s: float = 0.6  # vehicle time of hover setpoints before OFFBOARD
    hold_s: float = 2.0  # vehicle time in HOLD after the trajectory
    land_timeout_s: float = 60.0  # vehicle time until disarm
    telemetry_loss_s: float = 0.5  # wall time without a valid state in flight: stop commanding
    resume_on_link: bool = False  # after a link loss, fly on when telemetry returns
    # Distance from the reference beyond the first step's plus this: end offboard (the
    # vehicle's hold mode, then land, exit FLIGHT_FAILED), a law gone wrong is not flown on.
    max_tracking_error_m: float = 5.0
    wall_limit_s: float = 600.0  # whole mission, wall
    land_on_stop: bool = True
    # After the trajectory and hold_s: land (False, --no-land: leave the vehicle armed in
    # the profile's hold mode, for a next mission or the pilot to take it from there).
    land_at_end: bool = True
    # Turn off the vehicle's streams nothing here reads (only on a link of our own).
    quiet_unused_streams: bool = False
    # Lockstep: state rate outside the offboard phase (takeoff, hold, landing). Every
    # sample is a round trip the vehicle waits for; these phases need no 100 Hz.
    idle_rate_hz: float = 2.0
    # where the hover thrust of the hold setpoints and of the law's start comes from
    hover_thrust: HoverThrustParams = field(default_factory=HoverThrustParams)
    # Lockstep flight: wait for the next tick without sleeping this long (s) first; the
    # vehicle's answer comes within it, and a process that is awake costs the sender no
    # wake-up (on a VM ~60 us a datagram). 0: sleep at once (a shared, loaded machine).
    lockstep_spin_s: float = 0.0
    # Set the profile's thrust option bit on the vehicle (and read it back) instead of
    # refusing (ArduPilot: GUID_OPTIONS bit 3).
    set_thrust_option: bool = False
    # The vehicle takes SET_ACTUATOR_CONTROL_TARGET (the bundled SITL run with
    # --accept-actuator-setpoints; no PX4 since 1.14): torque setpoints on the PX4 profile
    actuator_setpoints: bool = False

    def __post_init__(self) -> None:
        # from a CLI option or a test as its plain name
        object.__setattr__(self, "setpoint_mode", SetpointMode(self.setpoint_mode))
