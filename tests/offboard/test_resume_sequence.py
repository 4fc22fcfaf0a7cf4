"""Resuming after a link loss (``offboard.link_recovery.resume``, ``link.resume_on_link``) against
a scripted PX4: the state stream, a 1 Hz heartbeat and its answers to DO_SET_MODE (PX4
answers a refused OFFBOARD with ACCEPTED, then TEMPORARILY_REJECTED)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pymavlink.dialects.v20.common as ml
import pytest

from mission.airframes import controller_model, load_airframe
from offboard.autopilot import PX4, PX4_AUTO_LOITER, PX4_OFFBOARD
from offboard.link import CommandAck, Event, Heartbeat, StateUpdate
from offboard.link_recovery import resume
from offboard.pilots import PilotStep
from offboard.process import ExitCode, MissionAbort, OffboardConfig, OffboardProcess, Phase
from offboard.setpoints import AttitudeSetpoint
from offboard.state import VehicleState
from tests.helpers.scripted_clock import Clock

ARMED = ml.MAV_MODE_FLAG_SAFETY_ARMED | ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
ACCEPTED, TEMPORARILY_REJECTED = ml.MAV_RESULT_ACCEPTED, ml.MAV_RESULT_TEMPORARILY_REJECTED


class Estimator:
    def rejections_dict(self) -> dict[str, int]:
        return {}


class ScriptedPx4:
    """The vehicle's side of the link on a scripted clock (vehicle time = wall time)."""

    spin_missed = False
    url = "scripted"

    def __init__(self, clock: Clock, mode: int, refuse: bool, state_until_s: float = 1e9,
                 heartbeat_phase_s: float = 0.9) -> None:  # fmt: skip
        self.clock, self.mode, self.refuse = clock, mode, refuse
        self.state_until_s = state_until_s
        self.estimator = Estimator()
        self.next_state_s, self.next_heartbeat_s = clock.t, clock.t + heartbeat_phase_s
        self.pending: list[tuple[float, Event]] = []
        self.mode_requests: list[tuple[float, int]] = []  # (time, custom_mode)
        self.setpoints: list[float] = []  # when each went out

    def _next(self, until: float) -> Event | None:
        times = [self.next_heartbeat_s, *(t for t, _ in self.pending)]
        if self.next_state_s <= self.state_until_s:
            times.append(self.next_state_s)
        t = min(times)
        if t > until:
            return None
        self.clock.t = max(self.clock.t, t)
        if t == self.next_state_s:
            self.next_state_s += 0.01
            state = VehicleState(
                t,
                np.array([0.0, 0.0, 10.0]),
                np.zeros(3),
                np.array([1.0, 0.0, 0.0, 0.0]),
                np.zeros(3),
            )
            return StateUpdate(state, round(t * 1000))
        if t == self.next_heartbeat_s:
            self.next_heartbeat_s += 1.0
            return Heartbeat(
                1,
                1,
                ml.MAV_TYPE_QUADROTOR,
                ml.MAV_AUTOPILOT_PX4,
                ARMED,
                self.mode,
                ml.MAV_STATE_ACTIVE,
            )
        index = [when for when, _ in self.pending].index(t)
        return self.pending.pop(index)[1]

    def poll(self, timeout_s: float = 0.0, spin_s: float = 0.0) -> list[Event]:
        until = self.clock.t + max(timeout_s, 0.0)
        event = self._next(until)
        if event is None:
            self.clock.t = until
            return []
        return [event]

    def send_command_long(
        self, command: int, params: tuple[float, ...], confirmation: int = 0
    ) -> None:
        now = self.clock.t
        self.pending.append((now + 0.02, CommandAck(command, ACCEPTED)))
        if command == ml.MAV_CMD_DO_SET_MODE:
            custom_mode = int(params[1]) << 16 | int(params[2]) << 24  # PX4's main and sub mode
            self.mode_requests.append((now, custom_mode))
            if self.refuse:
                self.pending.append((now + 0.05, CommandAck(command, TEMPORARILY_REJECTED)))
            else:
                self.mode = custom_mode

    def command_long(
        self, command, params, *, timeout_s=1.0, retries=3, on_event=None, while_waiting=None
    ):  # type: ignore[no-untyped-def]
        self.send_command_long(command, params)
        deadline = self.clock.t + timeout_s
        while self.clock.t < deadline:
            for event in self.poll(0.02):
                if isinstance(event, CommandAck) and event.command == command:
                    return event.result
                on_event(event)
            if while_waiting is not None:
                while_waiting()
        return None

    def send_setpoint(self, stamp_ms: int, setpoint: object) -> None:
        self.setpoints.append(self.clock.t)

    def one_way_latency_s(self) -> float:
        return 0.001


@dataclass
class RecordingPilot:
    trajectory: object = None
    resumed_at: list[float] = field(default_factory=list)
    observing: list[bool] = field(default_factory=list)  # per step

    _on: bool = True

    def step(self, state: VehicleState, age_s: float = 0.0) -> PilotStep:
        self.observing.append(self._on)
        return PilotStep(
            AttitudeSetpoint(np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), 0.5), None, state.pos_m
        )

    def resume(self, state: VehicleState) -> None:
        self.resumed_at.append(state.t_s)

    def set_observing(self, on: bool) -> None:
        self._on = on


def _process(
    mode: int, refuse: bool = False, **vehicle: float
) -> tuple[OffboardProcess, ScriptedPx4, RecordingPilot]:
    """The moment telemetry is back after a loss: the last heartbeat heard is from before
    the outage and shows OFFBOARD."""
    clock = Clock()
    link = ScriptedPx4(clock, mode, refuse, **vehicle)
    config = OffboardConfig(setpoint_mode="attitude", rate_hz=100.0, duration_s=30.0, takeoff_altitude_m=5.0,
                            lead_s=0.0, lockstep=False, resume_on_link=True)  # fmt: skip
    pilot = RecordingPilot()
    process = OffboardProcess(link, controller_model(load_airframe("paper")), config,  # type: ignore[arg-type]
                              make_pilot=lambda _: pilot, clock=clock, say=lambda _: None, autopilot=PX4)  # fmt: skip
    process.heartbeat = Heartbeat(1, 1, ml.MAV_TYPE_QUADROTOR, ml.MAV_AUTOPILOT_PX4, ARMED, PX4_OFFBOARD,
                                  ml.MAV_STATE_ACTIVE)  # fmt: skip
    process.heartbeat_wall_s = -5.0
    process.ground_z_m = 0.0
    for event in link.poll(0.0):
        process.on_event(event)
    process.pilot, process.offboard_t0_s = pilot, 0.0  # type: ignore[assignment]
    process.phase = Phase.LINK_LOST
    return process, link, pilot


def test_that_a_vehicle_still_in_offboard_is_flown_by_the_law_at_once_without_a_mode_request():
    # the outage was shorter than PX4's offboard-loss timeout: it still flies our last setpoint
    process, link, pilot = _process(PX4_OFFBOARD)
    assert resume(process) is True
    assert link.mode_requests == []
    assert process.phase is Phase.OFFBOARD
    assert link.setpoints and link.setpoints[0] <= 0.011  # the law streams from the first sample
    assert pilot.resumed_at == [0.0]
    assert not any(pilot.observing) and pilot._on  # learning again only once it is known to fly


def test_that_a_vehicle_in_its_failsafe_is_switched_back_after_a_stream_and_the_law_restarts():
    process, link, pilot = _process(PX4_AUTO_LOITER)
    assert resume(process) is True
    [(asked_s, mode)] = link.mode_requests
    assert mode == PX4_OFFBOARD
    assert asked_s >= process.cfg.pre_offboard_stream_s  # PX4 wants a setpoint stream first
    streamed = np.array(link.setpoints)
    assert np.count_nonzero(streamed < asked_s) >= 0.9 * 100.0 * asked_s  # one per sample
    assert pilot.resumed_at == [0.0, pytest.approx(link.clock.t, abs=0.011)]  # again once switched
    assert pilot._on and process.phase is Phase.OFFBOARD


def test_that_a_refusal_after_an_accepted_is_not_hidden_by_the_heartbeat_from_before_the_outage():
    # no heartbeat for 3 s (two lost): the mode is asked for without knowing the vehicle's,
    # and the last heartbeat heard, from before the outage, still shows OFFBOARD
    process, _, _ = _process(PX4_AUTO_LOITER, refuse=True, heartbeat_phase_s=3.0)
    with pytest.raises(MissionAbort) as refusal:
        resume(process)
    assert refusal.value.code is ExitCode.LINK_LOST
    assert "TEMPORARILY_REJECTED" in str(refusal.value)
    assert process.phase is Phase.LINK_LOST  # flight_end.finish only watches the failsafe land


def test_that_a_stop_while_resuming_leaves_the_vehicle_to_its_failsafe():
    process, link, _ = _process(PX4_AUTO_LOITER)
    stop_at = 0.3
    pump = process._pump

    def pump_and_stop(timeout_s: float) -> None:
        if link.clock.t >= stop_at:
            process.request_stop()
        pump(timeout_s)

    process._pump = pump_and_stop  # type: ignore[method-assign]
    with pytest.raises(MissionAbort) as stopped:
        resume(process)
    assert stopped.value.code is ExitCode.LINK_LOST and "interrupted" in str(stopped.value)
    assert process.phase is Phase.LINK_LOST
    assert link.mode_requests == []  # no HOLD over the failsafe's landing


def test_that_telemetry_stale_again_while_resuming_is_a_new_loss():
    process, link, _ = _process(PX4_AUTO_LOITER, state_until_s=0.3)
    assert resume(process) is False
    assert link.mode_requests == []
