"""The end of an offboard mission: what a stop does (said once, in one line), and
leaving offboard cleanly: the hold mode if airborne, the landing the profile asks for, the
wait for the disarm, and one line with what was asked, the answers and the modes seen."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from offboard.link import MAV_RESULT_ACCEPTED, VehicleCommand, result_name
from offboard.outcome import ExitCode, MissionAbort
from offboard.phase import Phase

if TYPE_CHECKING:
    from offboard.process import OffboardProcess


def say_stop_plan(process: OffboardProcess) -> None:
    if process.stop_reason is None:
        return
    reason, process.stop_reason = process.stop_reason, None
    p = process.profile
    if process.phase is Phase.LINK_LOST:
        plan = "not commanding (link lost): watching the vehicle's failsafe land it"
    elif not process.armed():
        plan = "the vehicle is not armed: nothing to land, exiting"
    elif process.phase is Phase.LAND:
        plan = "already landing: waiting for the touchdown and the disarm"
    elif process.airborne() and not process.cfg.land_on_stop:
        plan = f"ending the flight: {p.hold_mode_name}, holding there (land_on_stop off)"
    elif process.airborne():
        land = "NAV_LAND" if p.land_mode is None else p.mode_name(p.land_mode)
        # a stop does not wait out hold_s: the land request follows the hold's answer
        plan = f"ending the flight: {p.hold_mode_name}, then {land}, waiting for the touchdown and the disarm"
    else:
        plan = ("on the ground: " + (f"{p.mode_name(p.land_mode)} until it disarms" if p.land_mode is not None
                                      else "disarming"))  # fmt: skip
    process.say(f"{reason}: {plan} (exit 130)")


def finish(process: OffboardProcess) -> None:
    """Leave offboard cleanly: HOLD if airborne, LAND, wait for the disarm. After a
    link loss it commands nothing: the failsafe is flying, only watch it land."""
    say_stop_plan(process)
    if not process.armed():
        process.phase = Phase.DONE
        return
    if process.phase is Phase.LINK_LOST:
        process.wait(
            lambda: not process.armed(),
            max(120.0, process.cfg.land_timeout_s),
            process.cfg.land_timeout_s,
        )
        process.phase = Phase.DONE
        return
    height = process.height_or_none()
    airborne = process.airborne()
    if process.state is not None:
        process.hold_setpoint = process.level_hover()
    process.phase = Phase.HOLD
    process.modes_seen = []
    # Lockstep: command only on a tick not yet answered (the flight loop answered its
    # last one; a command sent now could reach the vehicle before or after its next
    # tick, depending on the wall clock: docs/lockstep.md)
    process.wait(lambda: True, 5.0)
    process.apply_state_rate()
    done: list[str] = []
    end_t_s = process.vehicle_time_s()
    if airborne and _ends_holding(process, height, done):
        return
    process.phase = Phase.LAND
    land(process, airborne, done)
    # A high vehicle needs longer: descent at the autopilot's ~0.7 m/s, with margin.
    land_timeout = max(process.cfg.land_timeout_s, 30.0 + 2.0 * (height or 0.0) / 0.7)
    disarmed = process.wait(lambda: not process.armed(), max(120.0, land_timeout), land_timeout)
    process.phase = Phase.DONE
    what = end_what(height, done)
    seen = ", ".join(process.profile.mode_name(m) for m in process.modes_seen) or "no heartbeat"
    took_s = process.vehicle_time_s() - end_t_s
    if not disarmed:
        now = (
            f"{process.height_m():.2f} m"
            if process.state is not None and process.ground_z_m is not None
            else "unknown height"
        )
        raise MissionAbort(ExitCode.FLIGHT_FAILED,
                           f"{what}; landing not confirmed: the vehicle ({seen}) still armed after "
                           f"{took_s:.0f} s, at {now} in {process.profile.mode_name(process.custom_mode())}")  # fmt: skip
    process.say(f"{what}; the vehicle ({seen}) landed and disarmed {took_s:.1f} s later")


def _ends_holding(process: OffboardProcess, height: float | None, done: list[str]) -> bool:
    """The hold mode, then ``hold_s`` in it before a landing unless stopped; True where the
    flight ends there (the trajectory flown with ``--no-land``, at once: a failed flight
    lands; a stop with ``land_on_stop`` off)."""
    result = process.set_mode(process.profile.hold_mode)
    done.append(f"{process.profile.hold_mode_name} ({result_name(result)})")
    if process.trajectory_flown and not process.cfg.land_at_end:
        # one more sample: the vehicle has flown in its hold mode (a lockstep vehicle's
        # tick), not only answered the command
        t_s = process.vehicle_time_s()
        process.wait(lambda: process.vehicle_time_s() > t_s, 5.0)
        process.phase = Phase.DONE
        process.say(f"{end_what(height, done)}; not landing (--no-land): the vehicle holds, armed")
        return True
    if not process.stop_requested:
        t0 = process.state.t_s if process.state else 0.0
        process.wait(
            lambda: process.state is not None and process.state.t_s >= t0 + process.cfg.hold_s,
            30.0,
        )
    if process.stop_requested and not process.cfg.land_on_stop:
        process.say(f"{end_what(height, done)}; not landing (land_on_stop off)")
        return True
    return False


def land(process: OffboardProcess, airborne: bool, done: list[str]) -> None:
    """Ask for the landing; ``done`` gets what was asked and the answers. The
    profile's land mode whatever the height (ArduCopter refuses a disarm in flight,
    also just above the ground, and in GUIDED would fly the last setpoint on; LAND
    disarms once landed); without one, NAV_LAND in the air, a disarm on the ground
    and NAV_LAND if that is refused."""
    if process.profile.land_mode is not None:
        result = process.set_mode(process.profile.land_mode)
        done.append(
            f"{process.profile.mode_name(process.profile.land_mode)} ({result_name(result)})"
        )
        return
    nav_land = (0, 0, 0, math.nan, math.nan, math.nan, math.nan)
    if not airborne:
        result = process.command(VehicleCommand.ARM_DISARM, (0.0, 0.0))
        done.append(f"disarm ({result_name(result)})")
        if result == MAV_RESULT_ACCEPTED:
            return
    done.append(f"NAV_LAND ({result_name(process.command(VehicleCommand.LAND, nav_land))})")


def end_what(height_m: float | None, done: list[str]) -> str:
    at = "unknown height" if height_m is None else f"{height_m:.2f} m"
    return f"end of offboard at {at}: asked for {', then '.join(done)}"
