"""The offboard phase's two loops: lockstep (every state sample answered by one step,
stamped with its ``time_boot_ms``: ``docs/lockstep.md``) and real time (on the wall clock,
locked to the state stream by :class:`~offboard.realtime_schedule.RealtimeSchedule`).
Both end after the mission's duration, on a stop, or with the vehicle out of its fly mode;
stale telemetry hands over to :mod:`offboard.link_recovery`."""

from __future__ import annotations

from typing import TYPE_CHECKING

from offboard import link_recovery
from offboard.link import StateUpdate
from offboard.outcome import ExitCode, MissionAbort
from offboard.realtime_schedule import RealtimeSchedule

if TYPE_CHECKING:
    from offboard.process import OffboardProcess

SPIN_BACKOFF_POLLS = 50  # lockstep flight: polls without spinning after one the spin missed
# Real time, telemetry stale: how long to listen on (beyond twice the link's one-way
# latency) before calling the link lost
STALE_CONFIRM_S = 0.1


def fly_lockstep(process: OffboardProcess) -> None:
    end = process.cfg.duration_s
    process.answer_switch_tick()
    spin_skip = 0  # polls left without spinning: a wait that outlasted the spin (a
    # loaded machine) turns it off for a while, it would only take CPU from the vehicle
    answered_s = process.clock()  # wall time of our last answer: silence counts from it
    while not process.stop_requested:
        spin = process.cfg.lockstep_spin_s if spin_skip == 0 else 0.0
        spin_skip = max(0, spin_skip - 1)
        events = process.link.poll(0.05, spin_s=spin)
        if process.link.spin_missed:
            spin_skip = SPIN_BACKOFF_POLLS
        for event in events:
            process.on_event(event)
            if isinstance(event, StateUpdate):
                process.step(event.state, event.time_boot_ms, process.state_wall_s)
                answered_s = process.clock()
        assert process.offboard_t0_s is not None
        if process.state is not None and process.state.t_s - process.offboard_t0_s >= end:
            return
        process.require_fly_mode()
        # Lockstep: the vehicle waits for us, so only a dead link (or a starved
        # machine) leaves us without telemetry; allow for the latter. The time our own
        # step took is not the link's: the vehicle waited for it (a full NMPC solve can
        # take seconds on a loaded machine, and ended the flight as a lost link)
        silent_s = process.clock() - max(process.state_wall_s, answered_s)
        if silent_s > max(5.0, process.cfg.telemetry_loss_s):
            link_recovery.link_lost(process)
        if process.clock() - process.wall_start > process.cfg.wall_limit_s:
            raise MissionAbort(ExitCode.FLIGHT_FAILED, "wall-clock limit during the flight")


def fly_realtime(process: OffboardProcess) -> None:
    """The real-time loop, stepping when the schedule says (each fresh sample at once, a
    fallback step without one, never faster than the control rate). Telemetry that came
    in during a step is taken in before the next; waiting happens only between steps. A
    step without new telemetry counts in ``steps_without_new_telemetry``, a period that
    passes without a step while the loop is never idle as a deadline miss."""
    assert process.offboard_t0_s is not None
    t0 = process.offboard_t0_s
    schedule = RealtimeSchedule(1.0 / process.cfg.rate_hz, process.clock())
    steps = 0
    while not process.stop_requested:
        for event in process.link.poll(0.0):  # what came in during the step; never blocks
            process.on_event(event)
        now = process.clock()
        wake = schedule.wake_time(now, process.state_stamp_ms)
        if wake is not None:
            for event in process.link.poll(wake - now):
                process.on_event(event)
            schedule.waited(wake, process.clock())
            continue
        assert process.state is not None
        if now - process.state_wall_s > process.cfg.telemetry_loss_s and not heard_again(process):
            link_recovery.link_lost(process)
            schedule.restart(process.clock())
            continue
        taken = schedule.take_step(now, process.state_stamp_ms)
        if taken.missed_periods > 0:
            process.log.add_deadline_miss(process.state.t_s - t0, taken.missed_periods)
        if taken.stale:
            process.log.setpoint_gaps += 1  # no new sample since the last step
        process.step(process.state, process.state_stamp_ms, process.state_wall_s)
        if process.state.t_s - t0 >= process.cfg.duration_s:
            return
        process.require_fly_mode()
        steps += 1
        if steps % int(process.cfg.rate_hz) == 0:
            process.link.send_timesync()  # keeps the latency estimate current


def heard_again(process: OffboardProcess) -> bool:
    """Telemetry looks stale: listen ``STALE_CONFIRM_S`` (and the link's round trip) more
    before calling the link lost; True when a sample came in meanwhile (counted in
    ``stale_telemetry_recovered``). A machine that stalls as a whole (a loaded VM: this
    process, the vehicle's and the relay's stopped together for a second) resumes with
    this loop finding its socket empty only because the vehicle has not run yet: the
    silence it measured was its own, and the stream is back within milliseconds."""
    stale_s = process.clock() - process.state_wall_s
    until = process.clock() + STALE_CONFIRM_S + 2.0 * process.link.one_way_latency_s()
    while not process.stop_requested and (left := until - process.clock()) > 0.0:
        for event in process.link.poll(left):
            process.on_event(event)
        if process.telemetry_fresh():
            process.stale_telemetry_recovered += 1
            process.say(f"telemetry stale for {stale_s:.2f} s, then back: a stall, not a lost link")
            return True
    return False
