"""What differs between autopilots in the offboard sequence, as data: one frozen
:class:`AutopilotProfile` per autopilot. :mod:`offboard.process` reads its modes,
its takeoff and its checks from the profile and has no autopilot constants of its own.

The profile is chosen from the vehicle's ``HEARTBEAT.autopilot`` (:func:`profile_for`)
unless the user names one (``flmpc offboard --autopilot``). ArduPilot facts are from
ArduCopter's documentation and source and a measured ArduCopter 4.8 SITL
(``docs/ardupilot.md``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from offboard.setpoints import SetpointMode

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1

# PX4 custom_mode: main mode in bits 16-23, sub mode in bits 24-31
PX4_OFFBOARD = 6 << 16
PX4_AUTO_LOITER = 4 << 16 | 3 << 24
PX4_AUTO_TAKEOFF = 4 << 16 | 2 << 24
PX4_AUTO_LAND = 4 << 16 | 6 << 24
# ArduCopter custom_mode: the mode number
COPTER_STABILIZE = 0
COPTER_GUIDED = 4
COPTER_RTL = 6
COPTER_LOITER = 5
COPTER_LAND = 9
COPTER_BRAKE = 17

Takeoff = Literal["px4_auto", "guided"]
# DO_SET_MODE: PX4 takes main and sub mode in params 2 and 3, ArduPilot the mode number
ModeEncoding = Literal["px4_main_sub", "number"]


@dataclass(frozen=True)
class AutopilotProfile:
    name: str  # "px4", "ardupilot": what ``--autopilot`` takes
    fly_mode: int  # custom_mode the trajectory is flown in
    fly_mode_name: str
    hold_mode: int  # after the trajectory, while airborne
    hold_mode_name: str
    land_mode: int | None  # None: MAV_CMD_NAV_LAND (PX4 switches to AUTO.LAND itself)
    # (custom_mode, name) of the modes the end of a flight may show, for its messages
    mode_names: tuple[tuple[int, str], ...]
    # "px4_auto": NAV_TAKEOFF (AMSL altitude) from any mode, done in AUTO.LOITER; the fly
    # mode is entered afterwards. "guided": the fly mode before arming, NAV_TAKEOFF in it
    # (altitude above home), done when the height is reached in the fly mode.
    takeoff: Takeoff
    # PX4 OFFBOARD needs a setpoint stream before the switch (and keeps it outside the
    # flight). ArduPilot GUIDED would fly any SET_ATTITUDE_TARGET instead of its takeoff.
    setpoints_before_switch: bool
    request_odometry: bool  # ask for ODOMETRY first (else LOCAL_POSITION_NED + attitude)
    custom_mode_mask: int  # the bits of custom_mode that name the mode
    mode_encoding: ModeEncoding
    setpoint_modes: tuple[SetpointMode, ...]  # what the fly mode takes
    # Why torque setpoints are not among them, for the refusal (PX4 1.14+ has no
    # SET_ACTUATOR_CONTROL_TARGET handler)
    no_torque_reason: str
    # whether a vehicle of this profile may take them when asked: the bundled SITL, a PX4
    # stand-in, run with --accept-actuator-setpoints (OffboardConfig.actuator_setpoints)
    torque_when_asked: bool
    # SET_ATTITUDE_TARGET with an attitude also carries the body rates (type_mask 0)
    # instead of ignoring them (7). PX4 makes them a second rate setpoint racing its
    # attitude controller's, not a feed-forward: measured (docs/controller-parameters.md)
    attitude_body_rates: bool
    # (parameter, bit) that must be set for SET_ATTITUDE_TARGET.thrust to be a thrust
    thrust_option: tuple[str, int] | None
    hover_thrust_param: str | None  # read and compared with the airframe model
    # whether the autopilot learns it in flight (0: off), and its default values: a
    # default, or a value that moves between two reads, is not taken (vehicle_checks)
    hover_learn_param: str | None
    hover_param_defaults: tuple[float, ...]
    # ATC_ANGLE_BOOST: on, the thrust of an attitude setpoint is divided by the cosine of
    # its tilt; the process then sends thrust x cos(tilt)
    angle_boost_param: str | None
    # the GCS failsafe that lands the vehicle when the offboard process dies: its enable
    # parameter, the ground station id parameter (and the older name), its upper bound
    gcs_failsafe_params: tuple[str, str, str, str] | None
    hover_thrust_note: str  # added to a disagreement warning: how the autopilot sets it
    arm_window_s: float  # keep retrying arming this long (vehicle time) after the first try
    arm_hint: str  # added to the message when arming stays denied
    # wall seconds to wait for the first position (OffboardConfig.position_timeout_s
    # overrides), and why it may take long (said while waiting)
    position_wait_s: float
    position_hint: str
    link_loss_mode: int | None  # asked for once when telemetry goes stale in flight
    lockstep: bool  # can run lockstep with us (the bundled SITL)

    def mode_name(self, custom_mode: int | None) -> str:
        """The name of a mode the sequence uses, else its number."""
        if custom_mode is None:
            return "unknown mode"
        return dict(self.mode_names).get(custom_mode, f"custom mode {custom_mode}")

    def set_mode_params(self, custom_mode: int) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE params 1-3 for ``custom_mode``."""
        if self.mode_encoding == "px4_main_sub":
            return (
                MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                (custom_mode >> 16) & 0xFF,
                (custom_mode >> 24) & 0xFF,
            )
        return (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode, 0)

    @property
    def takeoff_done_mode(self) -> int:
        """The mode the vehicle is in once its takeoff is complete."""
        return PX4_AUTO_LOITER if self.takeoff == "px4_auto" else self.fly_mode


PX4 = AutopilotProfile(
    name="px4", fly_mode=PX4_OFFBOARD, fly_mode_name="OFFBOARD",
    hold_mode=PX4_AUTO_LOITER, hold_mode_name="AUTO.LOITER", land_mode=None,
    mode_names=((PX4_OFFBOARD, "OFFBOARD"), (PX4_AUTO_LOITER, "AUTO.LOITER"), (PX4_AUTO_LAND, "AUTO.LAND"),
                (PX4_AUTO_TAKEOFF, "AUTO.TAKEOFF")),
    takeoff="px4_auto", setpoints_before_switch=True, request_odometry=True,
    custom_mode_mask=0xFFFF0000, mode_encoding="px4_main_sub", setpoint_modes=(SetpointMode.ATTITUDE, SetpointMode.RATES),
    no_torque_reason="PX4 1.14 and later take no actuator setpoints (SET_ACTUATOR_CONTROL_TARGET has no "
    "handler, OFFBOARD is refused)", torque_when_asked=True, attitude_body_rates=False,
    thrust_option=None, hover_thrust_param="MPC_THR_HOVER", hover_learn_param=None,
    hover_param_defaults=(), angle_boost_param=None,
    gcs_failsafe_params=None,  # PX4's offboard-loss failsafe (COM_OBL_RC_ACT) acts on a dead stream
    hover_thrust_note="MPC_THR_HOVER is the airframe's setting (PX4's hover-thrust estimator "
    "works from it in flight)",
    arm_window_s=0.0, arm_hint="", position_wait_s=10.0, position_hint="",
    link_loss_mode=None,  # PX4's offboard-loss failsafe flies
    lockstep=True,
)  # fmt: skip

ARDUPILOT = AutopilotProfile(
    name="ardupilot", fly_mode=COPTER_GUIDED, fly_mode_name="GUIDED",
    hold_mode=COPTER_BRAKE, hold_mode_name="BRAKE", land_mode=COPTER_LAND,
    mode_names=((COPTER_GUIDED, "GUIDED"), (COPTER_LOITER, "LOITER"), (COPTER_LAND, "LAND"),
                (COPTER_BRAKE, "BRAKE"), (COPTER_RTL, "RTL"), (COPTER_STABILIZE, "STABILIZE")),
    takeoff="guided", setpoints_before_switch=False, request_odometry=False,
    custom_mode_mask=0xFFFFFFFF, mode_encoding="number",
    setpoint_modes=(SetpointMode.ATTITUDE, SetpointMode.RATES),
    no_torque_reason="ArduCopter's GUIDED takes no actuator setpoints (SET_ACTUATOR_CONTROL_TARGET)",
    torque_when_asked=False,
    # GUIDED runs its attitude target on with the rates between messages (ArduCopter's
    # input_quaternion): measured on the scripted ArduCopter, helix-sih 20 s, 0.0135 m
    # sent against 0.0350 m ignored (docs/controller-parameters.md)
    attitude_body_rates=True,
    thrust_option=("GUID_OPTIONS", 8), hover_thrust_param="MOT_THST_HOVER",
    hover_thrust_note="MOT_THST_HOVER is what ArduCopter learned in a level hover (MOT_HOVER_LEARN)",
    hover_learn_param="MOT_HOVER_LEARN",
    hover_param_defaults=(0.35, 0.39),  # the firmware's default, the SITL's copter.parm
    angle_boost_param="ATC_ANGLE_BOOST",
    gcs_failsafe_params=("FS_GCS_ENABLE", "MAV_GCS_SYSID", "SYSID_MYGCS", "MAV_GCS_SYSID_HI"),
    # measured on ArduCopter SITL: "Need Position Estimate" for 31-37 s after start
    arm_window_s=60.0,
    arm_hint="ArduPilot refuses arming until its EKF has a position (about 35 s after a SITL starts)",
    # measured on ArduCopter SITL: no LOCAL_POSITION_NED until EKF3 uses GPS, 41.5-42 s
    # after its first client connected (its clock starts then)
    position_wait_s=90.0,
    position_hint="ArduPilot sends no LOCAL_POSITION_NED until its EKF uses GPS (about 42 s after a SITL starts)",
    # GUIDED's own timeout (GUID_TIMEOUT) only levels the vehicle and holds its height
    link_loss_mode=COPTER_LAND,
    lockstep=False,
)  # fmt: skip

PROFILES: dict[str, AutopilotProfile] = {p.name: p for p in (PX4, ARDUPILOT)}
AUTOPILOT_CHOICES = ("auto", *PROFILES)


def profile_for(heartbeat_autopilot: int) -> AutopilotProfile:
    """ArduPilot for MAV_AUTOPILOT_ARDUPILOTMEGA, PX4 for everything else: an autopilot
    without a profile of its own gets PX4's, the one the bundled SITL (which reports
    PX4) tests end to end."""
    return ARDUPILOT if heartbeat_autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA else PX4


def profile_named(name: str) -> AutopilotProfile | None:
    """The profile ``--autopilot NAME`` names; None for "auto" (from the heartbeat)."""
    if name == "auto":
        return None
    if name not in PROFILES:
        raise ValueError(f"autopilot {name!r}: expected one of {', '.join(AUTOPILOT_CHOICES)}")
    return PROFILES[name]


def setpoint_mode_refusal(
    profile: AutopilotProfile, mode: SetpointMode, actuator_setpoints: bool
) -> str | None:
    """Why ``profile``'s fly mode cannot take ``mode`` (a line that says what to use), or
    None. Torque goes to PX4 only as actuator setpoints the vehicle was told to accept."""
    torque = mode is SetpointMode.TORQUE
    if mode in profile.setpoint_modes or (
        torque and profile.torque_when_asked and actuator_setpoints
    ):
        return None
    why = (
        profile.no_torque_reason
        if torque
        else f"{profile.name} {profile.fly_mode_name} takes no {mode} setpoints"
    )
    bundled = (" (the bundled SITL takes them: flmpc sitl --accept-actuator-setpoints with "
               "flmpc offboard --actuator-setpoints; flmpc run does both)"
               if torque and profile.torque_when_asked else "")  # fmt: skip
    return f"{why}: use --setpoint-mode {' or '.join(profile.setpoint_modes)}{bundled}"
