"""Meeting the vehicle: its heartbeat, the autopilot profile it asks for (and what that
profile cannot fly), the telemetry streams, and the first valid position."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

from offboard.autopilot import profile_for, setpoint_mode_refusal
from offboard.outcome import ExitCode, MissionAbort
from offboard.phase import Phase

if TYPE_CHECKING:
    from offboard.process import OffboardProcess

POSITION_PROGRESS_S = 10.0  # wall: a line this often while waiting for the first position


def connect(process: OffboardProcess) -> None:
    """The vehicle's heartbeat, its profile, the telemetry asked for, the first position."""
    process.phase = Phase.CONNECT
    if not process.wait(lambda: process.heartbeat is not None, process.cfg.heartbeat_timeout_s):
        if process.stop_requested:
            raise MissionAbort(ExitCode.INTERRUPTED, "interrupted while waiting for the vehicle")
        raise MissionAbort(ExitCode.NO_VEHICLE,
                           f"no vehicle heartbeat on {process.link.url} within "
                           f"{process.cfg.heartbeat_timeout_s:g} s: is the autopilot running "
                           f"and sending to this address?")  # fmt: skip
    assert process.heartbeat is not None
    process.say(
        f"vehicle: system {process.link.target_system}, autopilot {process.heartbeat.autopilot}"
    )
    choose_profile(process, process.heartbeat.autopilot)
    process.telemetry = process.link.request_telemetry(
        process.state_rate_hz(), odometry=process.profile.request_odometry,
        timeout_s=process.cfg.command_timeout_s, retries=process.cfg.command_retries, on_event=process.on_event,
    )  # fmt: skip
    if process.cfg.quiet_unused_streams:
        # one try each: a stream the autopilot does not have may go unanswered
        process.link.silence_unused_streams(
            process.telemetry,
            timeout_s=process.cfg.command_timeout_s,
            retries=1,
            on_event=process.on_event,
        )
    wait_for_position(process)
    assert process.state is not None
    process.ground_z_m = float(process.state.pos_m[2])
    process.link.send_timesync()


def wait_for_position(process: OffboardProcess) -> None:
    """Up to the position timeout (wall), saying every ``POSITION_PROGRESS_S`` that it
    still waits and why it may take long (ArduPilot: its EKF's GPS start)."""
    timeout = process.cfg.position_timeout_s
    timeout = process.profile.position_wait_s if timeout is None else timeout
    start = process.clock()
    while not process.wait(
        lambda: process.state is not None,
        min(POSITION_PROGRESS_S, timeout - (process.clock() - start)),
    ):
        waited = process.clock() - start
        if process.stop_requested:
            raise MissionAbort(ExitCode.INTERRUPTED, "interrupted while waiting for a position")
        if waited >= timeout:
            raise MissionAbort(ExitCode.NO_VEHICLE,
                               f"no valid position from the vehicle within {timeout:g} s (telemetry: "
                               f"{process.telemetry}); {process.profile.position_hint or 'is its estimator running?'} "
                               f"(--position-timeout S waits longer)")  # fmt: skip
        hint = f": {process.profile.position_hint}" if process.profile.position_hint else ""
        process.say(
            f"waiting for a position from the vehicle: {waited:.0f} s of up to {timeout:g} s{hint}"
        )


def choose_profile(process: OffboardProcess, heartbeat_autopilot: int) -> None:
    """The profile from the heartbeat (unless given), and what it cannot fly."""
    if not process.profile_given:
        process.profile = profile_for(heartbeat_autopilot)
    p = process.profile
    process.link.attitude_body_rates = p.attitude_body_rates
    process.say(
        f"autopilot profile: {p.name} (fly in {p.fly_mode_name}, hold in {p.hold_mode_name})"
    )
    if process.cfg.lockstep and not p.lockstep:
        # lockstep answers every state sample, also outside the flight: GUIDED would
        # fly those answers instead of its takeoff. Nothing has been sent yet.
        process.cfg = dataclasses.replace(process.cfg, lockstep=False)
        process.unanswered_ms = None  # a sample that came with the heartbeat: no answer
        process.say(
            f"{p.name} does not run lockstep with flmpc (that is the bundled SITL): flying in real time"
        )
    refusal = setpoint_mode_refusal(p, process.cfg.setpoint_mode, process.cfg.actuator_setpoints)
    if refusal is not None:
        raise MissionAbort(ExitCode.BAD_INPUT, refusal)
