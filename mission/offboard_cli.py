"""The command lines of ``flmpc offboard`` and ``flmpc run``: they only parse and check
the options, then call :func:`~mission.offboard_run.run_offboard` or
:func:`~mission.sitl_run.run_with_sitl`. Register with ``add_offboard_parsers(subparsers)``."""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from mission.config import check_link_url, load_mission
from mission.metrics import format_table
from mission.offboard_run import BASELINE, FLMPC, NMPC, run_offboard
from mission.runs import summary_json
from mission.scheduling import OPTION, use_realtime_priority
from mission.schema import ConfigError, InvalidValue
from mission.signing import (
    SigningKey,
    add_signing_arguments,
    require_signed_telemetry,
    signing_key_from_args,
    start_timestamp,
)
from mission.sitl_run import RUN_LOCKSTEP_SPIN_S, run_with_sitl
from offboard.autopilot import AUTOPILOT_CHOICES
from offboard.link import LinkSigning
from offboard.setpoints import SetpointMode
from sitl_plant.lockstep import MAX_LOCKSTEP_SPIN_S


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("mission", metavar="NAME_OR_FILE")
    p.add_argument("--out", type=Path, metavar="DIR", help="run directory (default runs/NAME-TIME)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument(
        "--setpoint-mode",
        choices=[m.value for m in SetpointMode],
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
    p.add_argument(
        "--no-land",
        dest="land_at_end",
        action="store_false",
        help="after the trajectory, leave the vehicle armed in its hold mode (PX4 AUTO.LOITER, "
        "ArduPilot BRAKE) and exit 0, instead of landing (run: the SITL stops there)",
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
    _add_run_parser(subparsers)


def _add_run_parser(subparsers: argparse._SubParsersAction) -> None:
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
        f"this long first (default {RUN_LOCKSTEP_SPIN_S:g} where the 1-minute load average "
        f"leaves {SPIN_FREE_CPUS:g} CPUs free, one for each process; else 0)",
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


# Spinning needs a free CPU for each of the two processes; the load average's last half
# CPU is an idle machine's background
SPIN_FREE_CPUS = 1.5


def _lockstep_spin(requested: float | None) -> float:
    """``--lockstep-spin``, or the default: spin only where each process has a CPU of its
    own. On one CPU the spinner holds the CPU its peer needs to answer; beside other work
    (a test suite, a campaign) spinning costs a quarter more CPU and takes it from them."""
    if requested is not None:
        return requested
    affinity = getattr(os, "sched_getaffinity", None)  # Linux; elsewhere the CPU count
    cpus = len(affinity(0)) if affinity is not None else (os.cpu_count() or 1)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else 0.0
    return RUN_LOCKSTEP_SPIN_S if cpus - load >= SPIN_FREE_CPUS else 0.0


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
        land_at_end=args.land_at_end,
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
        vehicle_airframe=args.vehicle_airframe, land_at_end=args.land_at_end,
    )  # fmt: skip
    _print(summary, args.json, f"{mission.name} on the bundled SITL (true state)")
    print(f"run directory: {out}", file=sys.stderr)
    return int(code)
