"""Getting the vehicle into the air: arming (retried through the autopilot's arming
window) and the take-off, PX4's own (AUTO.TAKEOFF to the height, done in AUTO.LOITER)
or ArduPilot's in GUIDED (done once near the height and slow enough to hand over)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from offboard import flight_end
from offboard.link import MAV_RESULT_ACCEPTED, VehicleCommand, result_name
from offboard.outcome import ExitCode, MissionAbort
from offboard.phase import Phase

if TYPE_CHECKING:
    from offboard.process import OffboardProcess


def arm(process: OffboardProcess) -> None:
    process.phase = Phase.ARM
    if process.profile.takeoff == "guided":
        # never armed without a mode that flies it: GUIDED first (accepted disarmed)
        process.switch_mode(process.profile.fly_mode, process.profile.fly_mode_name)
    result = None
    attempt = 0
    first_try_s = process.vehicle_time_s()
    while True:
        if process.stop_requested:
            flight_end.say_stop_plan(process)
            raise MissionAbort(ExitCode.INTERRUPTED, "interrupted before arming")
        result = process.command(VehicleCommand.ARM_DISARM, (1.0, 0.0))
        if result == MAV_RESULT_ACCEPTED:
            process.wait(process.armed, 3.0)
            if process.armed():
                return
        # PX4 refuses arming for ~2 s after boot, ArduPilot for ~35 s: let vehicle
        # time pass and retry.
        retry_after_s = (process.state.t_s if process.state else 0.0) + 1.0
        process.wait(lambda: process.vehicle_time_s() > retry_after_s, 3.0)  # noqa: B023
        attempt += 1
        tried_s = process.vehicle_time_s() - first_try_s
        if attempt >= process.cfg.arm_retries and not tried_s < process.profile.arm_window_s:
            break
    message = f"arming denied ({result_name(result)}): {process.last_text('no reason given')}"
    if process.profile.arm_window_s > 0:
        message += (
            f" ({attempt} tries over {tried_s:.0f} s of vehicle time; {process.profile.arm_hint})"
        )
    raise MissionAbort(ExitCode.ARM_DENIED, message)


def take_off(process: OffboardProcess) -> None:
    process.phase = Phase.TAKEOFF
    alt = process.cfg.takeoff_altitude_m
    if process.profile.takeoff == "guided":
        target = alt  # ArduCopter: param7 is the altitude above home
    else:
        target = math.nan  # PX4: AMSL, NaN for its default
        if process.global_position is not None:
            gp = process.global_position
            target = gp.alt_amsl_m - gp.relative_alt_m + alt
    result = process.command(
        VehicleCommand.TAKEOFF, (0, 0, 0, math.nan, math.nan, math.nan, target)
    )
    if result != MAV_RESULT_ACCEPTED:
        raise MissionAbort(ExitCode.FLIGHT_FAILED,
                           f"takeoff refused ({result_name(result)}): {process.last_text('')}")  # fmt: skip
    done_mode = process.profile.takeoff_done_mode
    near = lambda: (process.custom_mode() == done_mode  # noqa: E731
                    and abs(process.height_m() - alt) < max(0.5, 0.1 * alt) and settled(process))  # fmt: skip
    if not process.wait(near, process.cfg.wall_limit_s, process.cfg.takeoff_timeout_s):
        if process.stop_requested:
            raise MissionAbort(ExitCode.INTERRUPTED, "interrupted during takeoff")
        raise MissionAbort(ExitCode.FLIGHT_FAILED,
                           f"takeoff to {alt:g} m not completed (height {process.height_m():.2f} m, "
                           f"mode {process.custom_mode()})")  # fmt: skip


def settled(process: OffboardProcess) -> bool:
    """The takeoff is over: PX4 says so by its mode (AUTO.LOITER); in GUIDED,
    ArduCopter's takeoff is still climbing (~1 m/s) within 0.5 m of the height, and a
    law handed a climbing vehicle overshoots: its speed must have come down."""
    if process.profile.takeoff != "guided":
        return True
    assert process.state is not None
    return float(np.linalg.norm(process.state.vel_m_s)) < process.cfg.takeoff_settled_m_s
