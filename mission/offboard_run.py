"""``flmpc offboard`` (fly a mission on a vehicle at a MAVLink URL) and ``flmpc run``
(start the bundled SITL in lockstep, fly, stop it, judge the flight on its truth log).

The CLI only parses; :func:`run_offboard` and :func:`run_with_sitl` do the work and are
what tests call. Register with ``add_offboard_parsers(subparsers)``.

MAVLink 2 signing (``docs/signing.md``): both commands take ``--signing-key-file`` /
``--signing-key-env`` (or ``$FLMPC_SIGNING_KEY``); ``run`` hands the key to its SITL
child in an environment variable (``mission.signing.CHILD_KEY_ENV``), never on its
command line, so ``ps`` does not show it.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np

from mission.airframes import controller_model, load_airframe, write_vehicle_airframe
from mission.config import Mission, check_link_url, load_mission, mission_path
from mission.live_record import LiveRecord
from mission.metrics import format_table, tracking_summary
from mission.runs import SeriesWriter, summary_json, write_run, write_summary
from mission.scheduling import OPTION, scheduling_figures, use_realtime_priority
from mission.schema import ConfigError, InvalidValue
from mission.signing import (
    CHILD_KEY_ENV,
    DEFAULT_KEY_ENV,
    SigningKey,
    add_signing_arguments,
    require_signed_telemetry,
    signing_key_from_args,
    start_timestamp,
    write_timestamp_file,
)
from mission.sitl_launch import (
    DEFAULT_LOCKSTEP_PERIOD_S,
    REALTIME_STEP_S,
    choose_control_rate,
    read_counters_file,
)
from mission.status_line import StatusLine
from mission.trajectories import Relative
from offboard import frames
from offboard.autopilot import AUTOPILOT_CHOICES, profile_named
from offboard.controller import FLMPCController, ObservedLaw
from offboard.hover_thrust import HoverThrustEstimator
from offboard.link import LinkEvent, LinkSigning, MavLink
from offboard.nmpc import import_casadi
from offboard.pilots import FlmpcPilot, Pilot, PositionTargetPilot
from offboard.process import ExitCode, OffboardConfig, OffboardProcess, Progress
from offboard.reference import HeldStart
from offboard.setpoints import lead_time_s
from offboard.state import VehicleState
from offboard.telemetry import StateEstimator
from sitl_plant.lockstep import MAX_LOCKSTEP_SPIN_S

TLOG_FILE = "mavlink.tlog"
RUN_LOCKSTEP_TIMEOUT_S = 60.0  # `flmpc run`'s SITL: wall seconds without an answer
# `flmpc run` owns both ends of its lockstep link: each side looks for the other's answer
# without sleeping this long before it sleeps (`--lockstep-spin`; docs/lockstep.md)
RUN_LOCKSTEP_SPIN_S = 0.001
TRUTH_FILE = "truth.csv"
SITL_COUNTERS_FILE = "sitl-counters.json"  # the SITL child's wire counters, written at its exit
FLMPC = "flmpc"
NMPC = "nmpc"
BASELINE = "px4-position"


def _offboard_config(
    mission: Mission,
    mode: str,
    lockstep: bool,
    duration_s: float,
    quiet_streams: bool,
    set_thrust_option: bool = False,
    lockstep_spin_s: float = 0.0,
    position_timeout_s: float | None = None,
    actuator_setpoints: bool = False,
) -> OffboardConfig:
    rate = mission.controller.rate_hz
    il = mission.inner_loop
    lead = lead_time_s(
        mode,  # type: ignore[arg-type]
        1.0 / rate,
        il.attitude_time_constant_s,
        il.rate_time_constant_s,
        il.model_lag,
    )
    return OffboardConfig(
        setpoint_mode=mode,  # type: ignore[arg-type]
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
        # A long mission in real time takes its duration and more: never cut it short.
        wall_limit_s=600.0 + 2.0 * duration_s,
    )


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
    pilot_factory: Callable[[VehicleState], Pilot] | None = None,
    signing: LinkSigning | None = None,
    signing_timestamp_file: Path | None = None,
    quiet_streams: bool | None = None,
    on_link_open: Callable[[MavLink], None] | None = None,
    on_flown: Callable[[], None] | None = None,
    amend_summary: Callable[[dict[str, Any], OffboardProcess], dict[str, Any]] | None = None,
    autopilot: str = "auto",
    set_guid_options: bool = False,
    lockstep_spin_s: float = 0.0,
    position_timeout_s: float | None = None,
    actuator_setpoints: bool = False,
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
    for the vehicle's first position, wall seconds (default: the autopilot profile's)."""
    if controller == NMPC:
        import_casadi()  # a missing extra is the one-line error, before anything starts
    status = StatusLine(sys.stderr)

    def say_on_stderr(text: str) -> None:
        status.clear()
        print(f"flmpc: {text}", file=sys.stderr, flush=True)

    say = say or say_on_stderr
    mode = setpoint_mode or mission.setpoint_mode
    duration = mission.duration_s if duration_s is None else duration_s
    airframe = load_airframe(mission.airframe)
    model = controller_model(airframe)
    inner = mission.trajectory_for(duration)
    quiet = mission.link.quiet_unused_streams if quiet_streams is None else quiet_streams
    profile = profile_named(autopilot)  # ValueError before anything opens
    cfg = _offboard_config(
        mission, mode, lockstep, duration, quiet, set_guid_options, lockstep_spin_s,
        position_timeout_s, actuator_setpoints,
    )  # fmt: skip

    def make_pilot(start: VehicleState) -> Pilot:
        _, _, yaw = _yaw_of(start)
        trajectory = Relative(inner, tuple(float(x) for x in start.pos_m), yaw)  # type: ignore[arg-type]
        if controller == BASELINE:
            return PositionTargetPilot(trajectory)
        params = mission.controller
        # held at its start until the hover thrust is known well enough (FlmpcPilot); the
        # solver on a wall-clock budget only when the vehicle does not wait for us
        # (process.cfg: lockstep is off with an autopilot that cannot, process._choose_profile)
        law: ObservedLaw
        if controller == NMPC:
            from offboard.nmpc_controller import NmpcController

            law = NmpcController(model, params, HeldStart(trajectory), wall_clock=not process.cfg.lockstep,
                                 lead_s=cfg.lead_s, planner=planner)  # fmt: skip
        else:
            law = FLMPCController(model, params, HeldStart(trajectory), inner_loop=cfg.setpoint_mode != "torque",
                                  rate_loop=cfg.setpoint_mode == "rates",
                                  wall_clock=not process.cfg.lockstep)  # fmt: skip
        hover = HoverThrustEstimator(process.setup.hover_thrust_start, params.hover_thrust, model.gravity_m_s2,
                                     model.drag_per_mass_1_s, process.setup.hover_thrust_start_std)  # fmt: skip
        return FlmpcPilot(law, model, cfg.setpoint_mode, cfg.lead_s, hover)

    planner = None
    if controller == NMPC:  # built now: offboard's failsafe would not wait for it
        from offboard.nmpc_controller import NmpcPlanner

        planner = NmpcPlanner(model, mission.controller, wall_clock=not lockstep)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
    link = MavLink(url, StateEstimator(), tlog_path=None if out_dir is None else out_dir / TLOG_FILE,
                   signing=signing)  # fmt: skip
    if on_link_open is not None:
        try:
            on_link_open(link)
        except BaseException:
            link.close()
            raise
    writers: list[SeriesWriter] = []
    live: list[LiveRecord] = []  # the run directory kept current in flight (mission.live_record)

    def after_step(step: Progress) -> None:
        if status.enabled:  # the status line, only on a terminal
            status(step)
        if live:
            live[0].update()

    def write_series_meanwhile() -> None:
        # the time series and figures, drawn by a child process while the vehicle lands
        if live:
            live[0].close()
        if out_dir is not None and process.log.steps:
            writers.append(SeriesWriter(out_dir, process.log.series()))

    # a step calls nothing when neither is on (no terminal, no run directory)
    watched = status.enabled or out_dir is not None
    process = OffboardProcess(link, model, cfg, pilot_factory or make_pilot, say=say,
                              progress=after_step if watched else None,
                              on_flight_end=write_series_meanwhile, autopilot=profile)  # fmt: skip
    if out_dir is not None:
        base = lambda: {**mission.summary_keys(), "autopilot": process.profile.name}  # noqa: E731
        live.append(LiveRecord(out_dir, process.log, base, lambda: process.phase.value))
    previous = _install_signal_handlers(process)
    wall0 = time.perf_counter()
    try:
        code = process.run()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        status.clear()
        link.close()
        if live:
            live[0].close()
        if signing_timestamp_file is not None and link.signing_timestamp:
            write_timestamp_file(signing_timestamp_file, link.signing_timestamp)
        if on_flown is not None:
            on_flown()
    wall = time.perf_counter() - wall0
    if code is ExitCode.NO_VEHICLE and signing is not None:
        _explain_signing_drops(link, say)
    summary = _summary(mission, process, wall, code)
    summary["controller"] = controller
    summary["link"] = link.link_figures()
    summary["hover_thrust"] = _hover_summary(process, model.hover_thrust_normalized, mission)
    if amend_summary is not None:
        summary = amend_summary(summary, process)
    if out_dir is not None and writers:
        writers[0].finish()
        write_summary(out_dir, summary)
    elif out_dir is not None and process.log.steps:
        write_run(out_dir, process.log.series(), summary)
    elif out_dir is not None:
        write_summary(out_dir, summary)
    return code, summary, process


def _hover_summary(process: OffboardProcess, file_hover: float, mission: Mission) -> dict[str, Any]:
    """The file's, the vehicle's and the estimated hover thrust (normalised), and how the
    estimate stood 10 s into offboard (docs/controller-parameters.md, "Hover thrust")."""
    pilot = process.pilot
    estimator = pilot.hover if isinstance(pilot, FlmpcPilot) else None
    series = process.log.series()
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
    mission: Mission, process: OffboardProcess, wall_s: float, code: ExitCode
) -> dict[str, Any]:
    series = process.log.series()
    t = series["t_s"]
    if t.size:
        flmpc = process.pilot.controller if isinstance(process.pilot, FlmpcPilot) else None
        observing = flmpc is not None and flmpc.observer is not None
        summary = tracking_summary(t, series["pos_m"], series["ref_pos_m"])
        solve = series["solve_time_s"]
        extra = {
            "mpc_solve_ms": {
                "median": 1e3 * float(np.median(solve)),
                "p99": 1e3 * float(np.percentile(solve, 99)),
                "solver_share": float(np.mean(series["used_solver"])),
            },
            "faults": flmpc.faults.as_dict() if flmpc is not None else {},
            "observer": observing,
        }
    else:
        summary, extra = {}, {"observer": mission.controller.observer.enabled, "faults": {}}
    sim_s = float(t[-1]) if t.size else 0.0
    summary.update(
        {
            **mission.summary_keys(),
            "control_rate_hz": mission.controller.rate_hz,
            "sim_s": sim_s,
            "wall_s": wall_s,
            "real_time_factor": sim_s / wall_s if wall_s > 0 else float("inf"),
            **extra,
            "exit_code": int(code),
            "timing": {**process.timing_figures(), "scheduling": scheduling_figures()},
            "telemetry_source": "estimate",
            "autopilot": process.profile.name,
            "telemetry_streams": process.telemetry,
            # ArduPilot: thrust sent x cos(tilt) (ATC_ANGLE_BOOST), and whether its GCS
            # failsafe would land it if the process died (None: not checked)
            "angle_boost_compensated": process.setup.angle_boost,
            "companion_failsafe": process.setup.companion_failsafe,
        }
    )
    return summary


def truth_summary(
    truth_path: Path, process: OffboardProcess, summary: dict[str, Any]
) -> dict[str, Any]:
    """The tracking figures recomputed against the vehicle's TRUE state (truth log) over
    the offboard flight; the reference is the controller's (relative) trajectory."""
    from sitl_plant.truth_log import read_truth_log

    truth = read_truth_log(truth_path)
    t0 = process.offboard_t0_s
    if t0 is None or process.pilot is None:
        return summary
    t_local = truth["t_s"] - t0
    duration = process.log.last_t_s or 0.0
    window = (t_local >= 0.0) & (t_local <= duration + 1e-9)
    if not window.any():
        return summary
    pos = np.array([frames.ned_to_enu(p) for p in truth["pos_ned_m"][window]])
    ref = process.pilot.trajectory.evaluate(t_local[window]).pos_derivs_m[:, 0, :]
    out = dict(summary)
    out.update(tracking_summary(t_local[window], pos, ref))
    out["telemetry_source"] = "truth"
    out["estimate_rmse_m"] = summary.get("rmse_m")
    return out


def sitl_child(
    mission: Mission,
    mission_file: Path,
    api_port: int,
    truth_path: Path,
    *,
    lockstep: bool,
    signing_key: SigningKey | None,
    counters_path: Path | None = None,
    environ: dict[str, str] | None = None,
    sensor_noise: bool = False,
    lockstep_spin_s: float = 0.0,
    vehicle_airframe: Path | None = None,
    seed: int | None = None,
    accept_actuator_setpoints: bool = False,
) -> tuple[list[str], dict[str, str]]:
    """The command line and environment of ``run``'s SITL child. The key travels in the
    environment (``CHILD_KEY_ENV``, 64 hex characters) and the command line only names
    the variable: ``ps`` shows command lines to every user. Without a key the child gets
    none either (``$FLMPC_SIGNING_KEY`` is removed from its environment)."""
    cmd = [
        sys.executable, "-m", "mission.sitl_launch", "--airframe", str(vehicle_airframe or mission.airframe),
        "--api-port", str(api_port), "--api-local-port", "0", "--no-gcs",
        "--truth-log", str(truth_path), "--physics-rate", f"{mission.physics_rate_hz:g}",
    ]  # fmt: skip
    if lockstep:
        # Our own child, stopped by us: a stall of a loaded machine (the controller's
        # set-up, a starved process) must not let it run ahead, or the run is not
        # deterministic. A dead peer is the offboard process's own link-loss check.
        cmd += ["--lockstep", "--lockstep-timeout", f"{RUN_LOCKSTEP_TIMEOUT_S:g}",
                "--lockstep-spin", f"{lockstep_spin_s:g}"]  # fmt: skip
    if counters_path is not None:
        cmd += ["--counters-file", str(counters_path)]
    if sensor_noise:
        cmd.append("--sensor-noise")
    if accept_actuator_setpoints:  # torque mode: PX4 1.14+ would ignore these setpoints
        cmd.append("--accept-actuator-setpoints")
    if seed is not None:  # the vehicle's sensor noise and its gusts (campaign draws)
        cmd += ["--seed", str(seed)]
    if not mission.wind.is_calm:
        cmd += ["--wind", str(mission_file)]
    env = dict(os.environ if environ is None else environ)
    # the child signs exactly when we do: no key of the caller's environment decides
    env.pop(CHILD_KEY_ENV, None)
    env.pop(DEFAULT_KEY_ENV, None)
    if signing_key is not None:
        env[CHILD_KEY_ENV] = signing_key.as_hex()
        cmd += ["--signing-key-env", CHILD_KEY_ENV]
    return cmd, env


def _check_sitl_physics_rate(mission: Mission, path: Path, lockstep: bool) -> None:
    """The bundled SITL's own limits on ``physics_rate_hz`` (its inner loops at 250 Hz or
    more, a whole number of physics steps per tick), as the mission's error before the
    child starts: otherwise the child refuses and the run ends in 'no vehicle'."""
    tick_s = DEFAULT_LOCKSTEP_PERIOD_S if lockstep else REALTIME_STEP_S
    try:
        choose_control_rate(mission.physics_rate_hz, tick_s)
    except ConfigError as exc:
        expected = (
            exc.expected
            if exc.key == "--physics-rate"
            else f"a whole number of steps per {tick_s:g} s tick"
        )
        raise ConfigError("physics_rate_hz", mission.physics_rate_hz,
                          f"{expected} on the bundled SITL vehicle (flmpc run)", str(path)) from None  # fmt: skip


def run_with_sitl(
    mission_ref: str,
    out_dir: Path,
    *,
    setpoint_mode: str | None = None,
    duration_s: float | None = None,
    lockstep: bool = True,
    controller: str = "flmpc",
    signing_key: SigningKey | None = None,
    require_signed: bool | None = None,
    signing_timestamp_file: Path | None = None,
    sensor_noise: bool = False,
    lockstep_spin_s: float = 0.0,
    vehicle_airframe: str | None = None,
    seed: int | None = None,
) -> tuple[ExitCode, dict[str, Any]]:
    """Start the bundled SITL (subprocess), fly the mission on it, stop it, and judge the
    flight on the SITL's truth log. With ``signing_key`` both sides sign; the offboard
    side drops unsigned telemetry unless ``require_signed`` is False, and starts its
    timestamps past the one stored in ``signing_timestamp_file`` (updated at the end).
    The summary's ``sitl_counters`` are the SITL's wire counters (signing drops among
    them). ``vehicle_airframe`` (``--vehicle-airframe``) is what the SITL flies instead of
    the mission's own ``vehicle_airframe`` (default its airframe): the controller keeps the
    mission's airframe. ``lockstep_spin_s``: each side's bounded busy wait for the other's answer
    (``flmpc run --lockstep-spin``, 1 ms there; 0 here: callers that run many flights at
    once, as the test suite, would only take CPU from each other). ``seed``: the SITL's
    ``--seed`` (its sensor noise and gusts; default its own, 0 and the mission's)."""
    if controller == NMPC:
        import_casadi()
    mission = load_mission(mission_ref)
    path = mission_path(mission_ref)
    if vehicle_airframe is not None:
        try:  # its own error, before anything starts
            load_airframe(vehicle_airframe)
        except ConfigError as exc:
            key = (
                "--vehicle-airframe" if exc.key == "airframe" else f"--vehicle-airframe ({exc.key})"
            )
            raise ConfigError(key, exc.value, exc.expected, exc.source) from None
        mission = replace(mission, vehicle_airframe=vehicle_airframe)
    _check_sitl_physics_rate(mission, path, lockstep)
    out_dir.mkdir(parents=True, exist_ok=True)
    vehicle = write_vehicle_airframe(mission, out_dir)
    truth_path = out_dir / TRUTH_FILE
    signing = None
    if signing_key is not None:
        signing = LinkSigning(
            signing_key.secret, require_signed_telemetry(signing_key, require_signed),
            initial_timestamp=start_timestamp(signing_timestamp_file),
        )  # fmt: skip
    log_path = out_dir / "sitl.log"
    counters_path = out_dir / SITL_COUNTERS_FILE
    counters_path.unlink(missing_ok=True)  # a resumed directory's old run says nothing of this one
    log = log_path.open("w")
    children: list[subprocess.Popen[bytes]] = []

    def start_sitl(link: MavLink) -> None:
        # Once our socket is bound, on the port the kernel picked (a port found free and
        # given up could be another program's by then): the vehicle's first heartbeat then
        # finds it (a lockstep vehicle re-sends it only every 0.5 s). Its own session: a
        # terminal's Ctrl-C reaches this process only, which then lands the vehicle and
        # stops the SITL itself, instead of the vehicle vanishing mid-flight.
        assert link.local_port is not None  # a udpin link
        cmd, env = sitl_child(
            mission, path, link.local_port, truth_path, lockstep=lockstep, signing_key=signing_key,
            counters_path=counters_path, sensor_noise=sensor_noise, lockstep_spin_s=lockstep_spin_s,
            vehicle_airframe=vehicle, seed=seed,
            accept_actuator_setpoints=(setpoint_mode or mission.setpoint_mode) == "torque",
        )  # fmt: skip
        children.append(subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
                                         start_new_session=True))  # fmt: skip

    def stop_sitl() -> None:
        for sitl in children:
            if sitl.poll() is None:
                sitl.send_signal(signal.SIGINT)
            try:
                sitl.wait(timeout=10)
            except subprocess.TimeoutExpired:
                sitl.kill()
                sitl.wait()

    def against_truth(summary: dict[str, Any], process: OffboardProcess) -> dict[str, Any]:
        summary["sitl_counters"] = read_counters_file(counters_path)
        if truth_path.exists() and process.log.steps:
            summary = truth_summary(truth_path, process, summary)
        return summary

    try:
        code, summary, _ = run_offboard(
            mission, "udpin://127.0.0.1:0", out_dir, setpoint_mode=setpoint_mode,
            lockstep=lockstep, duration_s=duration_s, controller=controller, signing=signing,
            signing_timestamp_file=signing_timestamp_file if signing is not None else None,
            quiet_streams=True,  # the SITL's api link is ours alone
            lockstep_spin_s=lockstep_spin_s,
            actuator_setpoints=True,  # the SITL child takes them in torque mode (sitl_child)
            on_link_open=start_sitl,
            on_flown=stop_sitl,  # the truth log ends with the mission, not with the figures
            amend_summary=against_truth,
        )  # fmt: skip
    finally:
        stop_sitl()
        log.close()
    return code, summary


# -- CLI ---------------------------------------------------------------------------------


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("mission", metavar="NAME_OR_FILE")
    p.add_argument("--out", type=Path, metavar="DIR", help="run directory (default runs/NAME-TIME)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument(
        "--setpoint-mode",
        choices=("attitude", "rates", "torque"),
        help="what to send (default: the mission's)",
    )
    p.add_argument(
        "--duration", type=float, metavar="S", help="offboard flight time (default: the mission's)"
    )
    p.add_argument(
        "--controller",
        choices=(FLMPC, NMPC, BASELINE),
        default=FLMPC,
        help="flmpc (default); nmpc: the nonlinear MPC (CasADi, docs/nmpc.md); or px4-position: "
        "the same reference as position, velocity and acceleration targets to the autopilot's own "
        "position controller (the baseline)",
    )
    timing = p.add_mutually_exclusive_group()
    timing.add_argument(
        "--lockstep",
        dest="lockstep",
        action="store_true",
        default=None,
        help="answer every ODOMETRY with one setpoint (vehicle waits)",
    )
    timing.add_argument(
        "--realtime",
        dest="lockstep",
        action="store_false",
        help="real-time loop on the wall clock, a step on each fresh state sample (asked for at the "
        "control rate)",
    )
    p.add_argument(
        OPTION,
        type=int,
        metavar="N",
        help="real time only: run under SCHED_FIFO at priority N (1-99; root or CAP_SYS_NICE), so that a "
        "busy companion computer does not delay the control loop; children (run's SITL) inherit it",
    )
    add_signing_arguments(p, telemetry=True)


def add_offboard_parsers(subparsers: argparse._SubParsersAction) -> None:
    """``flmpc offboard`` and ``flmpc run``."""
    off = subparsers.add_parser(
        "offboard", help="fly a mission on a vehicle over MAVLink (PX4, ArduPilot, the bundled SITL)",
        description="Connect to a vehicle, take off, fly the mission with the FL-MPC (PX4: OFFBOARD, "
        "ArduPilot: GUIDED), hold, land. Exit codes: 2 bad input, 3 no vehicle, 4 arming denied, "
        "5 OFFBOARD/GUIDED rejected, 6 flight failed, 7 link lost, 8 vehicle parameter to set "
        "(ArduPilot's GUID_OPTIONS), 130 interrupted.",
    )  # fmt: skip
    off.add_argument(
        "--connect",
        metavar="URL",
        help="udpin://host:port, udpout://host:port, tcp://host:port, serial:///dev/ttyX:baud "
        "(default: the mission's connect:, udpin://0.0.0.0:14540 unless the file says)",
    )
    add_autopilot_arguments(off)
    add_position_timeout_argument(off)
    off.add_argument(
        "--actuator-setpoints",
        action="store_true",
        help="the vehicle takes SET_ACTUATOR_CONTROL_TARGET (the bundled SITL run with "
        "--accept-actuator-setpoints): allows --setpoint-mode torque on PX4's profile, which "
        "PX4 1.14 and later refuse",
    )
    off.add_argument(
        "--quiet-streams",
        action="store_true",
        default=None,
        help="turn off the vehicle's streams on this link that flmpc does not read "
        "(default: the mission's link.quiet_unused_streams); not on a shared link",
    )
    _common(off)
    off.set_defaults(handler=run_offboard_command)
    run = subparsers.add_parser(
        "run", help="fly a mission on the bundled SITL (started and stopped here)",
        description="Start the bundled SITL in lockstep on free ports, fly the mission over "
        "MAVLink, stop the SITL and print the table computed against its truth log.",
    )  # fmt: skip
    run.add_argument(
        "--sensor-noise",
        action="store_true",
        help="the SITL flies on an EKF2-like estimate from PX4 SIH's noisy sensors "
        "(docs/sitl-vehicle.md); the table stays on the true state",
    )
    run.add_argument(
        "--vehicle-airframe",
        metavar="NAME_OR_FILE",
        help="the airframe the SITL flies (default: the mission's vehicle_airframe, else its "
        "airframe); the controller keeps the mission's: a vehicle unlike its airframe file",
    )
    run.add_argument(
        "--lockstep-spin",
        type=float,
        default=None,
        metavar="S",
        help=f"lockstep: each process looks for the other's answer without sleeping "
        f"this long first (default {RUN_LOCKSTEP_SPIN_S:g} with two CPUs or more, else 0; "
        f"0 on a loaded, shared machine)",
    )
    _common(run)
    run.set_defaults(handler=run_run_command)


def add_autopilot_arguments(p: argparse.ArgumentParser) -> None:
    """``--autopilot`` and ``--set-guid-options`` (``flmpc offboard`` and ``flmpc identify``)."""
    p.add_argument(
        "--autopilot",
        choices=AUTOPILOT_CHOICES,
        default="auto",
        help="the vehicle's autopilot: auto (default: from its HEARTBEAT, ArduPilot if 3, "
        "else PX4), px4 or ardupilot (docs/ardupilot.md)",
    )
    p.add_argument(
        "--set-guid-options",
        action="store_true",
        help="ArduPilot: set GUID_OPTIONS bit 3 (thrust is thrust, not a climb rate) on the "
        "vehicle and read it back, instead of refusing to fly without it",
    )


def add_position_timeout_argument(p: argparse.ArgumentParser) -> None:
    """``--position-timeout`` (``flmpc offboard`` and ``flmpc identify``)."""
    p.add_argument(
        "--position-timeout",
        type=float,
        metavar="S",
        help="wait this long (wall seconds) for the vehicle's first position (default: PX4 10, "
        "ArduPilot 90: its EKF sends none until it uses GPS, ~42 s after a SITL starts)",
    )


def check_position_timeout(value: float | None) -> None:
    if value is not None and not (math.isfinite(value) and 0 < value <= 3600):
        raise ConfigError("--position-timeout", value, "0 < timeout <= 3600 s")


def _lockstep_spin(requested: float | None) -> float:
    """``--lockstep-spin``, or the default: spinning needs a CPU for each process (on one,
    the spinner would hold the CPU its peer needs to answer)."""
    if requested is not None:
        return requested
    affinity = getattr(os, "sched_getaffinity", None)  # Linux; elsewhere the CPU count
    cpus = len(affinity(0)) if affinity is not None else (os.cpu_count() or 1)
    return RUN_LOCKSTEP_SPIN_S if cpus >= 2 else 0.0


def _check_args(args: argparse.Namespace) -> None:
    if getattr(args, "connect", None) is not None:
        try:
            check_link_url("--connect", args.connect)
        except InvalidValue as exc:
            raise ConfigError(exc.key, exc.value, exc.expected) from None
    if args.duration is not None and not (
        math.isfinite(args.duration) and 0 < args.duration <= 7200
    ):
        raise ConfigError("--duration", args.duration, "0 < duration <= 7200 s")
    check_position_timeout(getattr(args, "position_timeout", None))
    spin = getattr(args, "lockstep_spin", None)
    if spin is not None and not (math.isfinite(spin) and 0.0 <= spin <= MAX_LOCKSTEP_SPIN_S):
        raise ConfigError("--lockstep-spin", spin, f"0 <= spin <= {MAX_LOCKSTEP_SPIN_S:g} s")


def _signing_from_args(args: argparse.Namespace) -> tuple[SigningKey | None, bool, Path | None]:
    """The key, whether unsigned telemetry is dropped, and the timestamp file."""
    key = signing_key_from_args(args)
    require = require_signed_telemetry(key, getattr(args, "require_signed_telemetry", None))
    timestamp_file = getattr(args, "signing_timestamp_file", None)
    if timestamp_file is not None and key is None:
        raise ConfigError("--signing-timestamp-file", str(timestamp_file), "a signing key as well")
    if key is not None:
        start_timestamp(timestamp_file)  # a bad file fails here, before anything starts
        drops = "unsigned telemetry dropped" if require else "unsigned telemetry accepted"
        print(f"flmpc: signing on (key from {key.origin}), {drops}", file=sys.stderr, flush=True)
    return key, require, timestamp_file


def _apply_priority(args: argparse.Namespace, lockstep: bool) -> None:
    """After the mission and the options are known good, before anything starts. Real-time
    flights only: in lockstep both processes work (and spin) without pause, which at a
    real-time priority would take the machine's CPUs from everything else."""
    if args.realtime_priority is None:
        return
    if lockstep:
        raise ConfigError(
            OPTION, args.realtime_priority, "a real-time flight (--realtime), not lockstep"
        )
    use_realtime_priority(args.realtime_priority)


def _default_out(name: str) -> Path:
    return Path("runs") / f"{name}-{time.strftime('%Y%m%d-%H%M%S')}"


def _print(summary: dict[str, Any], as_json: bool, title: str) -> None:
    if as_json:
        print(summary_json(summary))
    elif "rmse_m" in summary:
        print(format_table(summary, title))
        timing = summary["timing"]
        lat = timing["telemetry_to_setpoint_ms"]
        print(f"{timing['mode']}, {timing['setpoint_mode']} setpoints, {timing['steps']} steps; "
              f"telemetry->setpoint median {lat['median']:.3f} ms, p99 {lat['p99']:.3f} ms; "
              f"deadline misses {timing['deadline_misses']}; exit {summary['exit_code']}")  # fmt: skip
    link = summary.get("link", {})
    if link.get("signing", {}).get("enabled"):
        c = link.get("counters", {})
        line = (f"signing: {c.get('signed', 0)} frames verified; dropped unsigned {c.get('unsigned', 0)}, "
                f"bad signature {c.get('bad_signature', 0)}, replayed {c.get('replayed', 0)}")  # fmt: skip
        sitl = summary.get("sitl_counters") or {}
        if sitl:
            line += (f"; vehicle dropped unsigned {sitl.get('unsigned', 0)}, bad signature "
                     f"{sitl.get('bad_signature', 0)}, replayed {sitl.get('replayed', 0)}")  # fmt: skip
        print(line)


def run_offboard_command(args: argparse.Namespace) -> int:
    _check_args(args)
    mission = load_mission(args.mission)
    key, require, timestamp_file = _signing_from_args(args)
    _apply_priority(args, lockstep=args.lockstep is True)
    signing = None
    if key is not None:
        initial = start_timestamp(timestamp_file)
        signing = LinkSigning(key.secret, require, initial_timestamp=initial)
    url = mission.connect if args.connect is None else args.connect
    out = args.out or _default_out(mission.name)
    code, summary, _ = run_offboard(
        mission, url, out, setpoint_mode=args.setpoint_mode,
        lockstep=False if args.lockstep is False else bool(args.lockstep),
        duration_s=args.duration, controller=args.controller, signing=signing,
        signing_timestamp_file=timestamp_file, quiet_streams=args.quiet_streams,
        autopilot=args.autopilot, set_guid_options=args.set_guid_options,
        position_timeout_s=args.position_timeout, actuator_setpoints=args.actuator_setpoints,
    )  # fmt: skip
    _print(summary, args.json, f"{mission.name} on {url} (estimated state)")
    print(f"run directory: {out}", file=sys.stderr)
    return int(code)


def run_run_command(args: argparse.Namespace) -> int:
    _check_args(args)
    mission = load_mission(args.mission)
    key, require, timestamp_file = _signing_from_args(args)
    _apply_priority(args, lockstep=args.lockstep is not False)
    out = args.out or _default_out(mission.name)
    code, summary = run_with_sitl(
        args.mission, out, setpoint_mode=args.setpoint_mode, duration_s=args.duration,
        lockstep=args.lockstep is not False, controller=args.controller,
        signing_key=key, require_signed=require, signing_timestamp_file=timestamp_file,
        sensor_noise=args.sensor_noise, lockstep_spin_s=_lockstep_spin(args.lockstep_spin),
        vehicle_airframe=args.vehicle_airframe,
    )  # fmt: skip
    _print(summary, args.json, f"{mission.name} on the bundled SITL (true state)")
    print(f"run directory: {out}", file=sys.stderr)
    return int(code)


__all__ = [
    "add_autopilot_arguments",
    "add_offboard_parsers",
    "add_position_timeout_argument",
    "check_position_timeout",
    "run_offboard",
    "run_with_sitl",
]
