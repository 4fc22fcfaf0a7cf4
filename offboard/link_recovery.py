"""Telemetry lost in flight: stop commanding at once and watch the vehicle's failsafe;
with ``resume_on_link``, fly on once the link is back and the vehicle is in the fly mode
again (``docs/architecture.md``, link loss)."""

from __future__ import annotations

from typing import TYPE_CHECKING, NoReturn

from offboard.link import VehicleCommand
from offboard.outcome import ExitCode, MissionAbort
from offboard.phase import Phase

if TYPE_CHECKING:
    from offboard.process import OffboardProcess

# After a link loss, how long to wait for a heartbeat that shows the vehicle's mode (1 Hz:
# two may be lost) before asking for the fly mode anyway
RESUME_HEARTBEAT_WAIT_S = 2.5


def link_lost(process: OffboardProcess) -> None:
    """Telemetry went stale in flight: stop commanding at once (the vehicle's
    offboard-loss failsafe holds, then lands). Returns when the flight resumes
    (``resume_on_link`` and the link came back with the vehicle airborne); otherwise
    raises LINK_LOST once the vehicle has disarmed or the wait ends."""
    declare_link_loss(process)
    wall_end = process.clock() + max(120.0, process.cfg.land_timeout_s)
    while not process.stop_requested and process.clock() < wall_end:
        for event in process.link.poll(0.05):
            process.on_event(event)
        if not process.telemetry_fresh():
            continue
        if not process.armed():
            break  # the failsafe landed and disarmed the vehicle
        if process.cfg.resume_on_link and process.height_m() > 1.0:
            if resume(process):
                return
            declare_link_loss(process)  # stale again while resuming
    raise MissionAbort(
        ExitCode.LINK_LOST, "telemetry lost in flight; the vehicle's failsafe took over"
    )


def declare_link_loss(process: OffboardProcess) -> None:
    stale = process.clock() - process.state_wall_s
    process.link_losses += 1
    process.phase = Phase.LINK_LOST
    process.unanswered_ms = None  # not commanding
    process.say(
        f"telemetry stale for {stale:.2f} s: stopped commanding, the vehicle's failsafe takes over"
    )
    if process.profile.link_loss_mode is not None:
        # its setpoint timeout only levels the vehicle: ask once, unanswered, for a mode that lands
        process.link.send_command_long(
            VehicleCommand.SET_MODE, process.profile.set_mode_params(process.profile.link_loss_mode)
        )


def resume(process: OffboardProcess) -> bool:
    """``resume_on_link``: True once the law flies the vehicle again, False when
    telemetry goes stale again meanwhile. The law streams its setpoints from the start
    (after a short outage the vehicle may still be in the fly mode, flying the last
    one), but learns nothing from what the vehicle does until it is known to fly them.
    A heartbeat sent since the link came back tells: in the fly mode, the law just goes
    on; otherwise, as at the first switch, the stream runs ``pre_offboard_stream_s``
    (PX4), the mode is asked for, its verdict watched, and the law restarts from the
    state the failsafe left (``Pilot.resume``). A refusal or a stop meanwhile ends
    the flight as a link loss: the failsafe flies the vehicle, the process watches."""
    assert process.state is not None and process.pilot is not None
    process.say("telemetry back: resuming the trajectory (resume_on_link)")
    back_wall_s, back_t_s = process.clock(), process.state.t_s
    process.pilot.resume(process.state)  # its own commands stopped with the link
    process.pilot.set_observing(False)
    process.start_error_m = None
    process.phase = Phase.RESUME
    heard = lambda: process.heartbeat_wall_s >= back_wall_s  # noqa: E731
    process.wait(lambda: heard() or not process.telemetry_fresh(), RESUME_HEARTBEAT_WAIT_S)
    if process.stop_requested:
        end_resumption(process, "interrupted while resuming after a link loss")
    if not process.telemetry_fresh():
        return False
    name = process.profile.fly_mode_name
    if heard() and process.custom_mode() == process.profile.fly_mode:
        process.say(f"vehicle back in {name} (heartbeat): the law flies on")
    else:
        # Known to be elsewhere: what the law streamed meanwhile was not flown, so it
        # restarts once switched. Not heard: PX4 most likely went back by itself when
        # the stream resumed, and a restart would cut the thrust it is flying.
        elsewhere = heard()
        process.say(f"vehicle in custom mode {process.custom_mode()}: asking for {name} again" if elsewhere
                 else f"no heartbeat since the link returned: asking for {name} again")  # fmt: skip
        if process.profile.setpoints_before_switch:

            def streamed() -> bool:
                return (
                    process.state is not None
                    and process.state.t_s >= back_t_s + process.cfg.pre_offboard_stream_s
                )

            process.wait(lambda: streamed() or not process.telemetry_fresh(), 10.0)
        if not process.telemetry_fresh():
            return False
        try:
            process.switch_mode(process.profile.fly_mode, process.profile.fly_mode_name)
        except MissionAbort as refusal:
            end_resumption(
                process, f"{'interrupted' if process.stop_requested else refusal} after a link loss"
            )
        if elsewhere:
            process.pilot.resume(process.state)
    process.pilot.set_observing(True)
    process.phase = Phase.OFFBOARD
    process.answer_switch_tick()
    return True


def end_resumption(process: OffboardProcess, why: str) -> NoReturn:
    process.phase = Phase.LINK_LOST  # not commanding: _finish watches the failsafe land
    process.unanswered_ms = None
    raise MissionAbort(ExitCode.LINK_LOST, f"{why}; the vehicle's failsafe flies it")
