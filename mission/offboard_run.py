"""``flmpc offboard``'s work: fly a mission on a vehicle at a MAVLink URL
(:func:`run_offboard`, what tests call), write its run directory and summary. ``flmpc
run`` (the bundled SITL beside it) is :mod:`mission.sitl_run`; the command lines are
:mod:`mission.offboard_cli`.

MAVLink 2 signing (``docs/signing.md``): both commands take ``--signing-key-file`` /
``--signing-key-env`` (or ``$FLMPC_SIGNING_KEY``); ``run`` hands the key to its SITL
child in an environment variable (``mission.signing.CHILD_KEY_ENV``), never on its
command line, so ``ps`` does not show it.
"""

from __future__ import annotations

import contextlib
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

from mission.airframes import controller_model, load_airframe
from mission.config import Mission
from mission.run_record import RunRecord
from mission.scheduling import scheduling_figures
from mission.signing import (
    write_timestamp_file,
)
from mission.summary import OffboardSummary, flight_summary
from mission.trajectories import Relative
from offboard.autopilot import AutopilotProfile, profile_named
from offboard.controller import FLMPCController, ObservedLaw
from offboard.flmpc_planners import FlmpcPlanners
from offboard.hover_thrust import HoverThrustEstimator
from offboard.link import LinkEvent, LinkSigning, MavLink
from offboard.model import VehicleModel
from offboard.nmpc import import_casadi
from offboard.pilots import FlmpcPilot, Pilot, PositionTargetPilot
from offboard.process import (
    ExitCode,
    FlightStart,
    OffboardConfig,
    OffboardProcess,
    PilotFactory,
)
from offboard.reference import HeldStart, Trajectory
from offboard.setpoints import SetpointMode, lead_time_s
from offboard.state import VehicleState
from offboard.telemetry import StateEstimator

TLOG_FILE = "mavlink.tlog"
FLMPC = "flmpc"
NMPC = "nmpc"
BASELINE = "px4-position"


def _offboard_config(
    mission: Mission,
    mode: SetpointMode,
    lockstep: bool,
    duration_s: float,
    quiet_streams: bool,
    set_thrust_option: bool = False,
    lockstep_spin_s: float = 0.0,
    position_timeout_s: float | None = None,
    actuator_setpoints: bool = False,
    land_at_end: bool = True,
) -> OffboardConfig:
    rate = mission.controller.rate_hz
    il = mission.inner_loop
    lead = lead_time_s(
        mode,
        1.0 / rate,
        il.attitude_time_constant_s,
        il.rate_time_constant_s,
        il.model_lag,
    )
    return OffboardConfig(
        setpoint_mode=mode,
        rate_hz=rate,
        duration_s=duration_s,
        takeoff_altitude_m=mission.start.takeoff_altitude_m,
        lead_s=lead,
        lockstep=lockstep,
        telemetry_loss_s=mission.link.stale_telemetry_s,
        resume_on_link=mission.link.resume_on_link,
        max_tracking_error_m=mission.safety.max_tracking_error_m,
        quiet_unused_streams=quiet_streams,
        set_thrust_option=set_thrust_option,
        lockstep_spin_s=lockstep_spin_s,
        position_timeout_s=position_timeout_s,
        actuator_setpoints=actuator_setpoints,
        hover_thrust=mission.controller.hover_thrust,
        land_at_end=land_at_end,
        # A long mission in real time takes its duration and more: never cut it short.
        wall_limit_s=600.0 + 2.0 * duration_s,
    )


@dataclass(frozen=True)
class RunPlan:
    """One offboard run decided before anything opens: the mission (loaded once), the
    controller and the model it believes, the trajectory for the run's duration, the
    autopilot profile asked for (None: from the heartbeat) and the process's configuration."""

    mission: Mission
    controller: str
    model: VehicleModel
    trajectory: Trajectory
    profile: AutopilotProfile | None
    config: OffboardConfig


def plan_run(
    mission: Mission,
    *,
    setpoint_mode: str | None,
    lockstep: bool,
    duration_s: float | None,
    controller: str,
    quiet_streams: bool | None,
    autopilot: str,
    set_guid_options: bool,
    lockstep_spin_s: float,
    position_timeout_s: float | None,
    actuator_setpoints: bool,
    land_at_end: bool = True,
) -> RunPlan:
    """The run's plan from the mission and the options; ValueError (an unknown autopilot)
    or the missing NMPC extra's one line before anything starts."""
    if controller == NMPC:
        import_casadi()
    duration = mission.duration_s if duration_s is None else duration_s
    quiet = mission.link.quiet_unused_streams if quiet_streams is None else quiet_streams
    profile = profile_named(autopilot)
    cfg = _offboard_config(
        mission, SetpointMode(setpoint_mode or mission.setpoint_mode), lockstep, duration, quiet,
        set_guid_options, lockstep_spin_s, position_timeout_s, actuator_setpoints, land_at_end,
    )  # fmt: skip
    model = controller_model(load_airframe(mission.airframe))
    return RunPlan(mission, controller, model, mission.trajectory_for(duration), profile, cfg)


def flying_pilot(plan: RunPlan) -> PilotFactory:
    """What builds the offboard phase's pilot from its start: the plan's controller on
    the trajectory taken relative to the start pose. The controller's solvers are built
    now (the NMPC's take seconds, the FL-MPC's OSQP set-up up to 0.4 s on a loaded
    machine): offboard's failsafe would not wait for them at the switch."""
    planner = None
    cfg = plan.config
    if plan.controller == NMPC:
        from offboard.nmpc_controller import NmpcPlanner

        planner = NmpcPlanner(plan.model, plan.mission.controller,
                              wall_clock=not cfg.lockstep, lead_s=cfg.lead_s)  # fmt: skip
    inner_loop, rate_loop = cfg.setpoint_mode.inner_loop, cfg.setpoint_mode is SetpointMode.RATES
    ahead: list[FlmpcPlanners] = []
    if plan.controller == FLMPC:
        ahead.append(FlmpcPlanners(plan.model, plan.mission.controller, inner_loop=inner_loop,
                                   rate_loop=rate_loop, wall_clock=not cfg.lockstep))  # fmt: skip

    def make_pilot(flight: FlightStart) -> Pilot:
        _, _, yaw = _yaw_of(flight.state)
        start_m = tuple(float(x) for x in flight.state.pos_m)
        trajectory = Relative(plan.trajectory, start_m, yaw)  # type: ignore[arg-type]
        if plan.controller == BASELINE:
            return PositionTargetPilot(trajectory)
        model, cfg, params = plan.model, plan.config, plan.mission.controller
        # held at its start until the hover thrust is known well enough (FlmpcPilot); the
        # solver on a wall-clock budget only when the vehicle does not wait for us
        law: ObservedLaw
        if plan.controller == NMPC:
            from offboard.nmpc_controller import NmpcController

            law = NmpcController(model, params, HeldStart(trajectory), wall_clock=not flight.lockstep,
                                 lead_s=cfg.lead_s, planner=planner)  # fmt: skip
        else:
            # the ones built ahead, once, if the flight is as planned (the profile may
            # have ruled lockstep out at connect: then the solvers' time limit differs)
            built = ahead.pop() if ahead and ahead[0].wall_clock == (not flight.lockstep) else None
            law = FLMPCController(model, params, HeldStart(trajectory), inner_loop=inner_loop,
                                  rate_loop=rate_loop, wall_clock=not flight.lockstep,
                                  planners=built)  # fmt: skip
        hover = HoverThrustEstimator(flight.hover_thrust_start, params.hover_thrust, model.gravity_m_s2,
                                     model.drag_per_mass_1_s, flight.hover_thrust_start_std)  # fmt: skip
        return FlmpcPilot(law, model, cfg.setpoint_mode, cfg.lead_s, hover)

    return make_pilot


def run_offboard(
    mission: Mission,
    url: str,
    out_dir: Path | None,
    *,
    setpoint_mode: str | None = None,
    lockstep: bool = True,
    duration_s: float | None = None,
    say: Any = None,
    controller: str = "flmpc",
    pilot_factory: PilotFactory | None = None,
    signing: LinkSigning | None = None,
    signing_timestamp_file: Path | None = None,
    quiet_streams: bool | None = None,
    on_link_open: Callable[[MavLink], None] | None = None,
    on_flown: Callable[[], None] | None = None,
    amend_summary: Callable[[OffboardSummary, OffboardProcess], OffboardSummary] | None = None,
    autopilot: str = "auto",
    set_guid_options: bool = False,
    lockstep_spin_s: float = 0.0,
    position_timeout_s: float | None = None,
    actuator_setpoints: bool = False,
    land_at_end: bool = True,
) -> tuple[ExitCode, dict[str, Any], OffboardProcess]:
    """Fly ``mission`` on the vehicle at ``url``; writes the run to ``out_dir`` if given.
    Returns the exit code, the summary and the process (for its series). ``signing``
    signs the link and checks what arrives (``docs/signing.md``); the next signing
    timestamp is stored in ``signing_timestamp_file`` at the end, whatever happened.
    ``quiet_streams`` (default: the mission's ``link.quiet_unused_streams``) turns off the
    vehicle's streams the process does not read. ``on_link_open`` runs once our end of
    the link is open (``run`` starts its SITL there); ``on_flown`` runs as soon as the
    mission has ended, before the summary and the figures (``run`` stops its SITL there);
    ``amend_summary`` then completes the summary before the run directory is written
    (``run`` adds the figures against the SITL's truth log). ``autopilot``: "auto" (from
    the vehicle's heartbeat), "px4" or "ardupilot" (``offboard.autopilot``);
    ``set_guid_options`` sets ArduPilot's GUID_OPTIONS thrust bit instead of refusing
    (``docs/ardupilot.md``); ``position_timeout_s`` (``--position-timeout``): the wait
    for the vehicle's first position, wall seconds (default: the autopilot profile's);
    ``land_at_end`` False (``--no-land``): the vehicle is left holding, armed."""
    plan = plan_run(
        mission, setpoint_mode=setpoint_mode, lockstep=lockstep, duration_s=duration_s,
        controller=controller, quiet_streams=quiet_streams, autopilot=autopilot,
        set_guid_options=set_guid_options, lockstep_spin_s=lockstep_spin_s,
        position_timeout_s=position_timeout_s, actuator_setpoints=actuator_setpoints,
        land_at_end=land_at_end,
    )  # fmt: skip
    return fly_plan(
        plan, url, out_dir, say=say, pilot_factory=pilot_factory, signing=signing,
        signing_timestamp_file=signing_timestamp_file, on_link_open=on_link_open,
        on_flown=on_flown, amend_summary=amend_summary,
    )  # fmt: skip


def fly_plan(
    plan: RunPlan,
    url: str,
    out_dir: Path | None,
    *,
    say: Any = None,
    pilot_factory: PilotFactory | None = None,
    signing: LinkSigning | None = None,
    signing_timestamp_file: Path | None = None,
    on_link_open: Callable[[MavLink], None] | None = None,
    on_flown: Callable[[], None] | None = None,
    amend_summary: Callable[[OffboardSummary, OffboardProcess], OffboardSummary] | None = None,
) -> tuple[ExitCode, dict[str, Any], OffboardProcess]:
    """:func:`run_offboard` for a plan already made."""
    mission = plan.mission
    record = RunRecord(out_dir)
    say = say or record.say
    link = MavLink(url, StateEstimator(), tlog_path=None if out_dir is None else out_dir / TLOG_FILE,
                   signing=signing)  # fmt: skip
    if on_link_open is not None:
        try:
            on_link_open(link)
        except BaseException:
            link.close()
            raise
    process = OffboardProcess(link, plan.model, plan.config, pilot_factory or flying_pilot(plan),
                              say=say, progress=record.after_step if record.watched else None,
                              on_flight_end=record.flight_ended, autopilot=plan.profile)  # fmt: skip
    record.attach(process, mission.summary_keys())
    previous = _install_signal_handlers(process)
    wall0 = time.perf_counter()
    try:
        code = process.run()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        record.close()
        link.close()
        if signing_timestamp_file is not None and link.signing_timestamp:
            write_timestamp_file(signing_timestamp_file, link.signing_timestamp)
        if on_flown is not None:
            on_flown()
    wall = time.perf_counter() - wall0
    if code is ExitCode.NO_VEHICLE and signing is not None:
        _explain_signing_drops(link, say)
    typed = _summary(plan, process, wall, code)
    if amend_summary is not None:
        typed = amend_summary(typed, process)
    summary = typed.as_json()
    record.write(summary)
    return code, summary, process


def _hover_summary(
    process: OffboardProcess, series: dict[str, Any], file_hover: float, mission: Mission
) -> dict[str, Any]:
    """The file's, the vehicle's and the estimated hover thrust (normalised), and how the
    estimate stood 10 s into offboard (docs/controller-parameters.md, "Hover thrust")."""
    pilot = process.pilot
    estimator = pilot.hover if isinstance(pilot, FlmpcPilot) else None
    hover_series = series["hover_thrust"]
    at_10s = hover_series[series["t_s"] >= 10.0]
    return {
        "source": mission.controller.hover_thrust.source,
        "param": process.profile.hover_thrust_param,
        "file": file_hover,
        "vehicle": process.setup.hover_thrust_param_value,  # None: not read (or not airborne)
        # what was read (ArduPilot: again a second later) and whether it was taken as the
        # vehicle's (not a default, not still being learned)
        "vehicle_reads": process.setup.hover_thrust_param_reads,
        "vehicle_trusted": process.setup.hover_thrust_param_value is not None
        and process.setup.hover_thrust_param_doubt is None,
        "start": process.setup.hover_thrust_start,
        "estimated": None if estimator is None else estimator.hover,
        "estimated_at_10s": float(at_10s[0]) if at_10s.size else None,
        "start_std": process.setup.hover_thrust_start_std,
        "held_start_s": pilot.trajectory.hold_s
        if isinstance(pilot, FlmpcPilot) and isinstance(pilot.trajectory, HeldStart)
        else 0.0,
        "relative_std": None if estimator is None else estimator.relative_std,
        "rejected_samples": None if estimator is None else estimator.rejected,
    }


def _explain_signing_drops(link: MavLink, say: Any) -> None:
    """No vehicle heard with signing on: say whether its frames were dropped, and why."""
    c = link.counters
    if c[LinkEvent.UNSIGNED]:
        say(f"signing: dropped {c[LinkEvent.UNSIGNED]} unsigned frames from the vehicle: does it "
            f"sign (has it the key)? --allow-unsigned-telemetry accepts one that does not")  # fmt: skip
    if c[LinkEvent.BAD_SIGNATURE]:
        say(f"signing: dropped {c[LinkEvent.BAD_SIGNATURE]} frames signed with another key: "
            f"is it the same key on both sides?")  # fmt: skip
    if c[LinkEvent.REPLAYED]:
        say(f"signing: dropped {c[LinkEvent.REPLAYED]} frames with stale timestamps: is the "
            f"vehicle's signing clock more than a minute behind ours?")  # fmt: skip


def _yaw_of(state: VehicleState) -> tuple[float, float, float]:
    from offboard.rotations import euler_zyx_from_rotmat, quat_to_rotmat

    return euler_zyx_from_rotmat(quat_to_rotmat(state.q_wxyz))


def _install_signal_handlers(process: OffboardProcess) -> dict[int, Any]:
    previous: dict[int, Any] = {}

    def stop(signum: int, frame: FrameType | None) -> None:
        # the process says what it does about it (one line) from its own loop: a print
        # here could land inside one of its own
        process.request_stop(signal.Signals(signum).name)

    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(ValueError):  # not the main thread: caller stops it
            previous[sig] = signal.signal(sig, stop)
    return previous


def _summary(
    plan: RunPlan, process: OffboardProcess, wall_s: float, code: ExitCode
) -> OffboardSummary:
    mission = plan.mission
    series = process.log.series()
    flmpc = process.pilot.controller if isinstance(process.pilot, FlmpcPilot) else None
    observing = (
        flmpc.observer is not None if flmpc is not None else mission.controller.observer.enabled
    )
    flight = flight_summary(
        mission, series, wall_s, controller=plan.controller,
        control_rate_hz=mission.controller.rate_hz, observer=observing,
        faults=flmpc.faults.as_dict() if flmpc is not None else {},
    )  # fmt: skip
    return OffboardSummary(
        flight=flight,
        exit_code=int(code),
        autopilot=process.profile.name,
        timing={**process.timing_figures(), "scheduling": scheduling_figures()},
        telemetry_streams=process.telemetry,
        angle_boost_compensated=process.setup.angle_boost,
        companion_failsafe=process.setup.companion_failsafe,
        link=process.link.link_figures(),
        hover_thrust=_hover_summary(process, series, plan.model.hover_thrust_normalized, mission),
    )
