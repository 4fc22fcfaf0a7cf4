"""The offboard mission, in MAVSDK's offboard order: connect, wait for the vehicle and a
position, arm, take off, stream a first setpoint, start OFFBOARD, fly the FL-MPC, hold,
land, wait for the disarm.

What differs between autopilots comes from an :class:`~offboard.autopilot.AutopilotProfile`
(chosen from the vehicle's heartbeat unless given). ArduPilot: its thrust option checked,
GUIDED before arming, NAV_TAKEOFF in GUIDED, the FL-MPC in GUIDED, BRAKE, LAND
(``docs/ardupilot.md``).

The link and the pilot factory are injected; a control step (:meth:`OffboardProcess.step`)
is the pipeline state -> pilot (law, setpoint) -> link, and never sleeps. The stages live
beside this module: :mod:`offboard.takeoff` (arm, take off), :mod:`offboard.flight_loops`
(lockstep: every state sample answered by exactly one setpoint stamped with its
``time_boot_ms``, ``docs/lockstep.md``; real time: locked to the state stream by
:mod:`offboard.realtime_schedule`), :mod:`offboard.link_recovery` (telemetry lost in
flight) and :mod:`offboard.flight_end` (hold, land, disarm).

Interrupts (SIGINT/SIGTERM, via :meth:`OffboardProcess.request_stop`) end the flight
phase at once: HOLD if airborne, then LAND (unless ``land_on_stop`` is off); setpoints
keep streaming whenever the vehicle is armed.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from offboard import connect, flight_end, flight_loops, frames, takeoff
from offboard.autopilot import PX4, AutopilotProfile
from offboard.flight_log import FlightLog
from offboard.link import (
    MAV_RESULT_ACCEPTED,
    CommandAck,
    Event,
    GlobalPosition,
    Heartbeat,
    LandedState,
    MavLink,
    StateUpdate,
    StatusText,
    VehicleCommand,
    result_name,
)
from offboard.model import VehicleModel
from offboard.offboard_config import OffboardConfig
from offboard.outcome import ExitCode, MissionAbort
from offboard.phase import Phase
from offboard.pilots import Pilot
from offboard.rotations import euler_zyx_from_rotmat, quat_to_rotmat
from offboard.setpoints import SETPOINT_KINDS, Setpoint, hover_setpoint
from offboard.state import VehicleState
from offboard.vehicle_checks import unboosted
from offboard.vehicle_setup import SetupFindings, VehicleSetup

Array = NDArray[np.float64]

MAV_LANDED_STATE_ON_GROUND = 1
MAV_PARAM_TYPE_INT32 = 6
HOVER_THRUST_TOLERANCE = 0.1  # relative difference to the model's before a warning


@dataclass(frozen=True)
class Progress:
    """What a live status shows after an offboard step."""

    t_s: float  # trajectory time
    error_m: float  # 3D distance to the reference, from the state the step used
    custom_mode: int | None  # the vehicle's, from its last heartbeat
    steps: int  # offboard steps so far


@dataclass(frozen=True)
class FlightStart:
    """What is known when the offboard phase starts, for the pilot built then: all of it
    decided before (lockstep may have been ruled out by the profile at connect; the hover
    thrust comes from the vehicle's set-up)."""

    state: VehicleState  # the start pose: the trajectory is relative to it
    lockstep: bool
    hover_thrust_start: float
    hover_thrust_start_std: float


PilotFactory = Callable[[FlightStart], Pilot]


class OffboardProcess:
    """Runs one offboard mission over ``link``. ``make_pilot(FlightStart)`` builds what
    flies the offboard phase once its start pose is known (the trajectory is relative to it)."""

    def __init__(
        self,
        link: MavLink,
        model: VehicleModel,
        config: OffboardConfig,
        make_pilot: PilotFactory,
        *,
        clock: Callable[[], float] = time.monotonic,
        say: Callable[[str], None] = lambda text: None,
        progress: Callable[[Progress], None] | None = None,
        on_flight_end: Callable[[], None] | None = None,
        autopilot: AutopilotProfile | None = None,
    ) -> None:
        self.link = link
        self.model = model
        self.cfg = config
        self.make_pilot = make_pilot
        self.clock = clock
        self.say = say
        self.progress = progress  # after every offboard step (a live status line)
        self.on_flight_end = on_flight_end  # the flight log is complete; hold and land follow
        self.phase = Phase.CONNECT
        self.state: VehicleState | None = None  # vehicle time
        self.state_stamp_ms = -1
        self.state_wall_s = -math.inf
        self.heartbeat: Heartbeat | None = None
        self.heartbeat_wall_s = -math.inf  # when it came in
        self.landed_state: int | None = None
        self.global_position: GlobalPosition | None = None
        self.acks: list[CommandAck] = []
        self.hold_setpoint: Setpoint | None = None  # what is streamed outside OFFBOARD flight
        self.pilot: Pilot | None = None
        self.offboard_t0_s: float | None = None  # vehicle time of the first step's sample
        self.start_error_m: float | None = (
            None  # distance from the reference when commanding (re)started
        )
        self.start_pose: tuple[Array, float] | None = None  # ENU position, ENU yaw
        self.log = FlightLog()
        self.stop_requested = False
        self.trajectory_flown = False  # to its end, neither stopped nor aborted
        self.stop_reason: str | None = None  # a stop not yet answered by a line
        self.answered_ms = -1
        self.unanswered_ms: int | None = None  # lockstep: the tick the sequence has yet to answer
        self.link_losses = 0
        self.stale_telemetry_recovered = 0  # real time: stale, then back within the confirmation
        self.offboard_wall_s: float | None = None  # wall time of the trajectory phase
        self.wall_start = clock()
        self.statustexts: list[str] = []
        self._last_hold_wall = -math.inf  # real time: when the hold setpoint last went out
        self.telemetry = "none"  # which streams carry the state (MavLink.request_telemetry)
        # None: from the vehicle's heartbeat at connect; PX4's until then
        self.profile_given = autopilot is not None
        self.profile: AutopilotProfile = autopilot or PX4
        self.modes_seen: list[int | None] = []
        self.sent_kinds: Counter[str] = Counter()  # the flight's setpoints, by SETPOINT_KINDS
        # what the vehicle's set-up showed (offboard.vehicle_setup): the file's hover thrust
        # until its parameter is read
        self.setup = SetupFindings(hover_thrust_start=model.hover_thrust_normalized)

    # -- events -----------------------------------------------------------------------------

    def request_stop(self, reason: str = "stop requested") -> None:
        """From a signal handler: end the flight phase; the process says, once, from its
        own loop, what it does about it (``_say_stop_plan``)."""
        self.stop_requested = True
        self.stop_reason = reason

    def on_event(self, event: Event) -> None:
        if isinstance(event, StateUpdate):
            self.state = event.state
            self.state_stamp_ms = event.time_boot_ms
            self.state_wall_s = self.clock()
            if self.cfg.lockstep:
                self._note_tick(event)
        elif isinstance(event, Heartbeat):
            self.heartbeat = event
            self.heartbeat_wall_s = self.clock()
            mode = self.custom_mode()
            if self.phase in (Phase.HOLD, Phase.LAND) and self.modes_seen[-1:] != [mode]:
                self.modes_seen.append(mode)
        elif isinstance(event, StatusText):
            self.statustexts.append(event.text)
        elif isinstance(event, CommandAck):
            self.acks.append(event)
        elif isinstance(event, LandedState):
            self.landed_state = event.landed_state
        elif isinstance(event, GlobalPosition):
            self.global_position = event

    def _note_tick(self, event: StateUpdate) -> None:
        """Lockstep, outside the flight loop: each sample is answered with the hold
        setpoint, so the vehicle advances and always has a setpoint stream; but only once
        the sequence has looked at it (``_wait``) and sent what it decided (a command):
        the vehicle waits for the answer, so a command always acts before the next tick,
        whatever the wall clock does (deterministic runs)."""
        if self.phase is Phase.OFFBOARD and self.pilot is not None:
            return  # the flight loop answers
        if self.phase is Phase.LINK_LOST:
            return  # not commanding
        self.unanswered_ms = event.time_boot_ms

    def _answer_tick(self) -> None:
        if self.unanswered_ms is not None:
            stamp, self.unanswered_ms = self.unanswered_ms, None
            if self.phase is Phase.RESUME:
                self.step_on_latest(stamp)
            else:
                self._send_hold(stamp)

    def step_on_latest(self, stamp_ms: int) -> None:
        assert self.state is not None
        self.step(self.state, stamp_ms, self.state_wall_s)

    def _send_hold(self, stamp_ms: int) -> None:
        if self.hold_setpoint is None and self.state is not None:
            self.hold_setpoint = self.level_hover()
        if self.hold_setpoint is not None and stamp_ms > self.answered_ms:
            self.link.send_setpoint(stamp_ms, self.hold_setpoint)
            self.answered_ms = stamp_ms

    def level_hover(self) -> Setpoint:
        assert self.state is not None
        return hover_setpoint(self.cfg.setpoint_mode, frames.quat_enu_flu_to_ned_frd(self.state.q_wxyz),
                              self.model, self.setup.hover_thrust_start)  # fmt: skip

    def _pump(self, timeout_s: float) -> None:
        flight_end.say_stop_plan(self)
        self._answer_tick()
        for event in self.link.poll(timeout_s):
            self.on_event(event)
        self._stream_hold()
        if self.clock() - self.wall_start > self.cfg.wall_limit_s:
            raise MissionAbort(
                ExitCode.FLIGHT_FAILED, f"wall-clock limit {self.cfg.wall_limit_s:g} s"
            )

    def _stream_hold(self) -> None:
        """Real time, outside the flight loop: keep the hold setpoint streaming at 20 Hz
        (PX4 wants >= 2 Hz), also while a command waits for its ACK: a lost ACK must not
        starve the stream that OFFBOARD needs."""
        if (
            self.cfg.lockstep
            or self.state is None
            or self.phase in (Phase.OFFBOARD, Phase.LINK_LOST)
        ):
            return
        if self.phase is Phase.RESUME:  # the law's setpoints, one for each new sample
            if self.state_stamp_ms > self.answered_ms:
                self.step_on_latest(self.state_stamp_ms)
            return
        if not self.profile.setpoints_before_switch:
            return  # ArduPilot GUIDED would fly the hold setpoint instead of its takeoff
        if self.clock() - self._last_hold_wall > 0.05:
            self._last_hold_wall = self.clock()
            if self.hold_setpoint is None:
                self.hold_setpoint = self.level_hover()
            self.link.send_setpoint(int(self.state.t_s * 1000), self.hold_setpoint)

    def wait(
        self, done: Callable[[], bool], wall_timeout_s: float, vehicle_timeout_s: float = math.inf
    ) -> bool:
        wall_end = self.clock() + wall_timeout_s
        t_start = self.state.t_s if self.state is not None else None
        while True:
            # lockstep: decide on a tick (the vehicle waits for our answer), not between
            decide = not self.cfg.lockstep or self.state is None or self.unanswered_ms is not None
            if decide and done():
                return True
            if self.stop_requested and self.phase not in (Phase.HOLD, Phase.LAND):
                return False
            if self.clock() > wall_end:
                return False
            if (
                t_start is not None
                and self.state is not None
                and self.state.t_s - t_start > vehicle_timeout_s
            ):
                return False
            if t_start is None and self.state is not None:
                t_start = self.state.t_s
            self._pump(0.02)
        return True

    def command(
        self, command: VehicleCommand, params: tuple[float, ...], retries: int | None = None
    ) -> int | None:
        self.acks.clear()
        return self.link.command_long(
            command, params, timeout_s=self.cfg.command_timeout_s,
            retries=self.cfg.command_retries if retries is None else retries, on_event=self.on_event,
            while_waiting=self._stream_hold,
        )  # fmt: skip

    def vehicle_time_s(self) -> float:
        return self.state.t_s if self.state is not None else -math.inf

    def custom_mode(self) -> int | None:
        return (
            None
            if self.heartbeat is None
            else self.heartbeat.custom_mode & self.profile.custom_mode_mask
        )

    def armed(self) -> bool:
        return self.heartbeat is not None and self.heartbeat.armed

    def height_m(self) -> float:
        assert self.state is not None and self.ground_z_m is not None
        return float(self.state.pos_m[2] - self.ground_z_m)

    def state_rate_hz(self) -> float:
        flying = self.phase in (Phase.PRE_OFFBOARD, Phase.OFFBOARD, Phase.RESUME)
        return (
            self.cfg.rate_hz
            if flying or not self.cfg.lockstep
            else min(self.cfg.idle_rate_hz, self.cfg.rate_hz)
        )

    def apply_state_rate(self) -> None:
        """The state stream at the phase's rate (a no-op in real time: always the loop's)."""
        if self.cfg.lockstep and self.cfg.idle_rate_hz < self.cfg.rate_hz:
            self.link.set_state_rate(self.telemetry, self.state_rate_hz(), timeout_s=self.cfg.command_timeout_s,
                                     retries=self.cfg.command_retries, on_event=self.on_event)  # fmt: skip

    def set_mode(self, custom_mode: int) -> int | None:
        return self.command(VehicleCommand.SET_MODE, self.profile.set_mode_params(custom_mode))

    def switch_mode(self, custom_mode: int, name: str) -> None:
        """DO_SET_MODE and watch the verdict and the heartbeat; OFFBOARD_REJECTED unless
        the vehicle is in ``custom_mode`` within the wait."""
        self.statustexts.clear()
        asked_wall_s = self.clock()
        result = self.set_mode(custom_mode)

        def refusals() -> list[int]:
            return [
                a.result
                for a in self.acks
                if a.command == VehicleCommand.SET_MODE and a.result != 0
            ]

        # a heartbeat from before the request is no verdict (after a link loss the last
        # one may still show the mode the vehicle left)
        def in_mode() -> bool:
            return self.custom_mode() == custom_mode and self.heartbeat_wall_s >= asked_wall_s

        if result == MAV_RESULT_ACCEPTED:
            # PX4 sends ACCEPTED, then possibly TEMPORARILY_REJECTED: watch both.
            # HEARTBEAT (1 Hz) shows the mode: allow for two lost ones on a lossy link.
            self.wait(lambda: bool(refusals()) or in_mode(), 6.0, 3.5)
        refused = refusals()
        if result != MAV_RESULT_ACCEPTED or refused or not in_mode():
            # PX4 answers ACCEPTED, then the verdict: report the refusing one
            result = refused[-1] if refused else result
            raise MissionAbort(ExitCode.OFFBOARD_REJECTED,
                               f"{name} rejected ({result_name(result)}): "
                               f"{self.last_text('vehicle did not switch')}")  # fmt: skip

    def last_text(self, default: str) -> str:
        return self.statustexts[-1] if self.statustexts else default

    # -- the sequence ---------------------------------------------------------------------

    def run(self) -> ExitCode:
        """The whole mission; returns the exit code (messages through ``say``)."""
        self.ground_z_m: float | None = None
        code = ExitCode.FLIGHT_FAILED
        try:
            connect.connect(self)
            self._vehicle_setup().before_arming()
            takeoff.arm(self)
            takeoff.take_off(self)
            self._pre_offboard()
            self._fly()
            self.trajectory_flown = not self.stop_requested
            code = ExitCode.INTERRUPTED if self.stop_requested else ExitCode.OK
            if self.on_flight_end is not None:
                self.on_flight_end()
        except MissionAbort as abort:
            self.say(str(abort))
            code = abort.code
        finally:
            try:
                flight_end.finish(self)
            except MissionAbort as abort:
                self.say(str(abort))
                code = abort.code if code is ExitCode.OK else code
        return code

    def _read_param(self, name: str, retries: int | None = None) -> float | None:
        return self.link.read_param(name, timeout_s=self.cfg.command_timeout_s,
                                    retries=self.cfg.command_retries if retries is None else retries,
                                    on_event=self.on_event, while_waiting=self._stream_hold)  # fmt: skip

    def _vehicle_setup(self) -> VehicleSetup:
        def wait_vehicle_s(seconds: float) -> None:
            t0 = self.vehicle_time_s()
            self.wait(lambda: self.vehicle_time_s() >= t0 + seconds, seconds + 2.0)

        return VehicleSetup(
            self.profile, self.link, self.model, self.cfg.hover_thrust, self.setup,
            say=self.say, read_param=self._read_param, wait_vehicle_s=wait_vehicle_s,
            on_event=self.on_event, set_thrust_option=self.cfg.set_thrust_option,
            command_timeout_s=self.cfg.command_timeout_s, command_retries=self.cfg.command_retries,
        )  # fmt: skip

    def _pre_offboard(self) -> None:
        self.phase = Phase.PRE_OFFBOARD
        self.apply_state_rate()
        assert self.state is not None
        self.hold_setpoint = self.level_hover()
        if self.profile.setpoints_before_switch:
            t0 = self.state.t_s
            self.wait(
                lambda: (
                    self.state is not None and self.state.t_s >= t0 + self.cfg.pre_offboard_stream_s
                ),
                10.0,
            )
        if self.stop_requested:
            raise MissionAbort(ExitCode.INTERRUPTED, "interrupted before offboard")
        self._vehicle_setup().hover_thrust()
        self.hold_setpoint = self.level_hover()  # with the hover thrust just read
        if self.profile.takeoff == "guided":
            # in the fly mode since before arming; the first setpoint takes over from its hold
            if self.custom_mode() != self.profile.fly_mode:
                raise MissionAbort(ExitCode.FLIGHT_FAILED,
                                   f"vehicle left {self.profile.fly_mode_name} after takeoff (mode "
                                   f"{self.custom_mode()}): {self.last_text('mode changed')}")  # fmt: skip
            return
        self.switch_mode(self.profile.fly_mode, self.profile.fly_mode_name)

    def _fly(self) -> None:
        assert self.state is not None
        self.phase = Phase.OFFBOARD
        start = self.state
        _, _, yaw = euler_zyx_from_rotmat(quat_to_rotmat(start.q_wxyz))
        self.start_pose = (start.pos_m.copy(), yaw)
        self.offboard_t0_s = start.t_s
        self.pilot = self.make_pilot(FlightStart(start, self.cfg.lockstep, self.setup.hover_thrust_start,
                                                 self.setup.hover_thrust_start_std))  # fmt: skip
        self.say(
            f"offboard at t = {start.t_s:.2f} s, start ENU {np.round(start.pos_m, 2)}, yaw {yaw:.3f} rad"
        )
        wall0 = self.clock()
        try:
            if self.cfg.lockstep:
                flight_loops.fly_lockstep(self)
            else:
                # building the pilot (its solvers were built before the switch: a few ms
                # here, more on a loaded or small computer) took no telemetry in: what
                # queued meanwhile is fresh, not a loss
                for event in self.link.poll(0.0):
                    self.on_event(event)
                # The trajectory starts with the law's first step, as in lockstep (where
                # the vehicle waits for the build): from the switch, it would have run on
                # while the vehicle hovered, and the law would start that far behind it
                # (0.4 s on a loaded machine: a 0.5 m start transient that a lossy,
                # delayed link turned into a divergence)
                self.offboard_t0_s = self.state.t_s
                flight_loops.fly_realtime(self)
        finally:
            self.offboard_wall_s = self.clock() - wall0

    def step(self, state: VehicleState, stamp_ms: int, received_wall_s: float) -> None:
        assert self.pilot is not None and self.offboard_t0_s is not None
        local = VehicleState(state.t_s - self.offboard_t0_s, state.pos_m, state.vel_m_s,
                             state.q_wxyz, state.rates_rad_s)  # fmt: skip
        # Real time: the sample is older than its arrival (link) plus the wait for the tick.
        age = (
            0.0
            if self.cfg.lockstep
            else self.clock() - received_wall_s + self.link.one_way_latency_s()
        )
        step = self.pilot.step(local, age)
        sent = unboosted(step.setpoint, state.q_wxyz) if self.setup.angle_boost else step.setpoint
        self.link.send_setpoint(stamp_ms, sent)
        self.sent_kinds[SETPOINT_KINDS[type(sent)]] += 1
        latency = self.clock() - received_wall_s
        self.answered_ms = max(self.answered_ms, stamp_ms)
        self.log.add(local, step, latency)
        error = float(np.linalg.norm(local.pos_m - step.ref_pos_m))
        if self.progress is not None:
            mode = None if self.heartbeat is None else self.heartbeat.custom_mode
            self.progress(Progress(local.t_s, error, mode, self.log.steps))
        if self.start_error_m is None:
            self.start_error_m = error
        elif self.phase is Phase.RESUME:
            # until the law is known to fly the vehicle, no guard: it counts from the
            # farthest the vehicle got meanwhile (the reference went on without it)
            self.start_error_m = max(self.start_error_m, error)
        elif not error <= self.start_error_m + self.cfg.max_tracking_error_m:  # NaN too
            raise MissionAbort(ExitCode.FLIGHT_FAILED,
                               f"tracking error {error:.2f} m at t = {local.t_s:.2f} s exceeds the start's "
                               f"{self.start_error_m:.2f} m by more than safety.max_tracking_error_m "
                               f"({self.cfg.max_tracking_error_m:g} m): offboard ended")  # fmt: skip

    def answer_switch_tick(self) -> None:
        """Lockstep: the tick the sequence switched on waits for an answer, the law's first step."""
        if self.unanswered_ms is not None and self.state is not None:
            stamp, self.unanswered_ms = self.unanswered_ms, None
            self.step_on_latest(stamp)

    def require_fly_mode(self) -> None:
        """In flight: the vehicle still in the mode the law flies it in (unknown: fine)."""
        if self.custom_mode() not in (self.profile.fly_mode, None):
            raise MissionAbort(ExitCode.FLIGHT_FAILED,
                               f"vehicle left {self.profile.fly_mode_name}: {self.last_text('mode changed')}")  # fmt: skip

    def telemetry_fresh(self) -> bool:
        return self.clock() - self.state_wall_s < self.cfg.telemetry_loss_s

    def height_or_none(self) -> float | None:
        known = self.state is not None and self.ground_z_m is not None
        return self.height_m() if known else None

    def airborne(self) -> bool:
        height = self.height_or_none()
        return self.landed_state not in (MAV_LANDED_STATE_ON_GROUND, None) or (
            height is not None and height > 0.3
        )

    # -- figures ----------------------------------------------------------------------------

    def timing_figures(self) -> dict[str, Any]:
        lat = self.log.latency
        median, p99 = lat.quantile(0.5), lat.quantile(0.99)
        return {
            "mode": "lockstep" if self.cfg.lockstep else "realtime",
            # what the flight sent (the baseline: position targets); before any, what it would
            "setpoint_mode": (
                self.sent_kinds.most_common(1)[0][0] if self.sent_kinds else self.cfg.setpoint_mode
            ),
            "setpoints_by_kind": dict(self.sent_kinds),
            "attitude_body_rates": self.link.attitude_body_rates,
            "lead_s": self.cfg.lead_s,
            "steps": self.log.steps,
            "telemetry_to_setpoint_ms": {  # from LatencyHistogram: 1.2 % bins
                "median": None if median is None else 1e3 * median,
                "p99": None if p99 is None else 1e3 * p99,
                "max": 1e3 * lat.max_s if lat.count else None,
            },
            "deadline_misses": self.log.deadline_misses,
            "deadline_miss_share": self.log.deadline_misses
            / max(1, self.log.steps + self.log.deadline_misses),
            # [flight time s, periods missed] of each stretch (the first MAX_MISS_EVENTS):
            # one long stretch is a stalled machine, many short ones a loop too slow
            "deadline_miss_events": [[round(t, 3), n] for t, n in self.log.deadline_miss_events],
            "steps_without_new_telemetry": self.log.setpoint_gaps,
            "link_losses": self.link_losses,
            "stale_telemetry_recovered": self.stale_telemetry_recovered,
            "offboard_wall_s": self.offboard_wall_s,
            "offboard_t0_s": self.offboard_t0_s,
            "telemetry_rejections": self.link.estimator.rejections_dict(),
            "statustexts": self.statustexts[-20:],
        }
