"""``flmpc run``: the bundled SITL started as a child (lockstep by default), the mission
flown on it by :func:`~mission.offboard_run.run_offboard`, the SITL stopped, and the flight
judged on the SITL's truth log (what the vehicle did, not what it said)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from mission.airframes import load_airframe, write_vehicle_airframe
from mission.config import Mission, load_mission, mission_path
from mission.metrics import TrackingFigures, tracking_figures
from mission.offboard_run import RunPlan, fly_plan, plan_run
from mission.schema import ConfigError
from mission.signing import (
    CHILD_KEY_ENV,
    DEFAULT_KEY_ENV,
    SigningKey,
    require_signed_telemetry,
    start_timestamp,
)
from mission.sitl_launch import (
    DEFAULT_LOCKSTEP_PERIOD_S,
    REALTIME_STEP_S,
    choose_control_rate,
    read_counters_file,
)
from mission.sitl_process import SitlChild, start_sitl_process
from mission.summary import OffboardSummary
from offboard import frames
from offboard.link import LinkSigning, MavLink
from offboard.process import (
    ExitCode,
    OffboardProcess,
)

RUN_LOCKSTEP_TIMEOUT_S = 60.0  # `flmpc run`'s SITL: wall seconds without an answer
# `flmpc run` owns both ends of its lockstep link: each side looks for the other's answer
# without sleeping this long before it sleeps (`--lockstep-spin`; docs/lockstep.md)
RUN_LOCKSTEP_SPIN_S = 0.001
TRUTH_FILE = "truth.csv"
SITL_COUNTERS_FILE = "sitl-counters.json"  # the SITL child's wire counters, written at its exit


def truth_figures(truth_path: Path, process: OffboardProcess) -> TrackingFigures | None:
    """The tracking figures recomputed against the vehicle's TRUE state (truth log) over
    the offboard flight; the reference is the controller's (relative) trajectory. None:
    no truth log, or no offboard step in it."""
    from sitl_plant.truth_log import read_truth_log

    t0 = process.offboard_t0_s
    if t0 is None or process.pilot is None or not process.log.steps or not truth_path.exists():
        return None
    truth = read_truth_log(truth_path)
    t_local = truth["t_s"] - t0
    duration = process.log.last_t_s or 0.0
    window = (t_local >= 0.0) & (t_local <= duration + 1e-9)
    if not window.any():
        return None
    pos = np.array([frames.ned_to_enu(p) for p in truth["pos_ned_m"][window]])
    ref = process.pilot.trajectory.evaluate(t_local[window]).pos_derivs_m[:, 0, :]
    return tracking_figures(t_local[window], pos, ref)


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
    sitl_api_port: Callable[[int], int] | None = None,
    land_at_end: bool = True,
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
    ``--seed`` (its sensor noise and gusts; default its own, 0 and the mission's).
    ``sitl_api_port``: the port the SITL is to send to, given our link's (a campaign's
    relay between the two); default our link's own. ``land_at_end`` False (``--no-land``):
    the flight ends holding after the trajectory, and the SITL stops there."""
    mission = _mission_flying(mission_ref, vehicle_airframe)
    path = mission_path(mission_ref)
    _check_sitl_physics_rate(mission, path, lockstep)
    plan = plan_run(
        mission, setpoint_mode=setpoint_mode, lockstep=lockstep, duration_s=duration_s,
        controller=controller, quiet_streams=True,  # the SITL's api link is ours alone
        autopilot="auto", set_guid_options=False, lockstep_spin_s=lockstep_spin_s,
        position_timeout_s=None,
        actuator_setpoints=True,  # the SITL child takes them in torque mode (sitl_child)
        land_at_end=land_at_end,
    )  # fmt: skip
    out_dir.mkdir(parents=True, exist_ok=True)
    signing = _offboard_signing(signing_key, require_signed, signing_timestamp_file)
    child = _SitlChild(
        plan, path, out_dir, signing_key=signing_key, sensor_noise=sensor_noise, seed=seed,
        api_port=sitl_api_port,
    )  # fmt: skip
    try:
        code, summary, _ = fly_plan(
            plan, "udpin://127.0.0.1:0", out_dir, signing=signing,
            signing_timestamp_file=signing_timestamp_file if signing is not None else None,
            on_link_open=child.start,
            on_flown=child.stop,  # the truth log ends with the mission, not with the figures
            amend_summary=child.against_truth,
        )  # fmt: skip
    finally:
        child.close()
    return code, summary


def _offboard_signing(
    key: SigningKey | None, require_signed: bool | None, timestamp_file: Path | None
) -> LinkSigning | None:
    """The offboard side's signing with ``key`` (None: unsigned), its timestamps past the
    one stored in ``timestamp_file``."""
    if key is None:
        return None
    return LinkSigning(
        key.secret, require_signed_telemetry(key, require_signed),
        initial_timestamp=start_timestamp(timestamp_file),
    )  # fmt: skip


def _mission_flying(mission_ref: str, vehicle_airframe: str | None) -> Mission:
    """The mission, with the vehicle the SITL is to fly instead of its own (checked now,
    before anything starts, as its option's error)."""
    mission = load_mission(mission_ref)
    if vehicle_airframe is None:
        return mission
    try:
        load_airframe(vehicle_airframe)
    except ConfigError as exc:
        key = "--vehicle-airframe" if exc.key == "airframe" else f"--vehicle-airframe ({exc.key})"
        raise ConfigError(key, exc.value, exc.expected, exc.source) from None
    return replace(mission, vehicle_airframe=vehicle_airframe)


class _SitlChild:
    """``run``'s SITL vehicle, a child process: started once our end of the link is open,
    stopped as soon as the mission has ended; its truth log and counters then judge the
    flight. Its output goes to ``sitl.log`` in the run directory."""

    def __init__(
        self,
        plan: RunPlan,
        mission_file: Path,
        out_dir: Path,
        *,
        signing_key: SigningKey | None,
        sensor_noise: bool,
        seed: int | None,
        api_port: Callable[[int], int] | None,
    ) -> None:
        self.plan = plan
        self.mission_file = mission_file
        self.vehicle_airframe = write_vehicle_airframe(plan.mission, out_dir)
        self.truth_path = out_dir / TRUTH_FILE
        self.counters_path = out_dir / SITL_COUNTERS_FILE
        # a resumed directory's old run says nothing of this one
        self.counters_path.unlink(missing_ok=True)
        self.signing_key = signing_key
        self.sensor_noise = sensor_noise
        self.seed = seed
        self.api_port = api_port
        self.log = (out_dir / "sitl.log").open("w")
        self._children: list[SitlChild] = []

    def start(self, link: MavLink) -> None:
        # Once our socket is bound, on the port the kernel picked (a port found free and
        # given up could be another program's by then): the vehicle's first heartbeat then
        # finds it (a lockstep vehicle re-sends it only every 0.5 s). Its own session: a
        # terminal's Ctrl-C reaches this process only, which then lands the vehicle and
        # stops the SITL itself, instead of the vehicle vanishing mid-flight.
        assert link.local_port is not None  # a udpin link
        port = link.local_port if self.api_port is None else self.api_port(link.local_port)
        cfg = self.plan.config
        cmd, env = sitl_child(
            self.plan.mission, self.mission_file, port, self.truth_path, lockstep=cfg.lockstep,
            signing_key=self.signing_key, counters_path=self.counters_path,
            sensor_noise=self.sensor_noise, lockstep_spin_s=cfg.lockstep_spin_s,
            vehicle_airframe=self.vehicle_airframe, seed=self.seed,
            accept_actuator_setpoints=not cfg.setpoint_mode.inner_loop,
        )  # fmt: skip
        self._children.append(start_sitl_process(cmd, env=env, log=self.log, new_session=True))

    def stop(self) -> None:
        for sitl in self._children:
            if sitl.poll() is None:
                sitl.send_signal(signal.SIGINT)
            try:
                sitl.wait(timeout=10)
            except subprocess.TimeoutExpired:
                sitl.kill()
                sitl.wait()

    def close(self) -> None:
        """Stopped, and its log closed."""
        self.stop()
        self.log.close()

    def against_truth(self, summary: OffboardSummary, process: OffboardProcess) -> OffboardSummary:
        summary = summary.with_extra(sitl_counters=read_counters_file(self.counters_path))
        truth = truth_figures(self.truth_path, process)
        return summary if truth is None else summary.against_truth(truth)
