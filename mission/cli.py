"""The ``flmpc`` command line. It parses arguments and calls ``run_*`` functions that tests
call directly; a bad mission or airframe file is one line on stderr and exit code 2."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from mission.campaign_cli import add_campaign_parser
from mission.identify import add_identify_parser
from mission.offboard_cli import add_offboard_parsers
from mission.relay import add_relay_parser
from mission.runs import summary_json
from mission.schema import ConfigError
from mission.sitl_launch import add_sitl_parser

EXIT_BAD_INPUT = 2
EXIT_NO_FIGURES = 3  # flmpc report without the plot extra: the table only


def _sim_parser(subparsers: argparse._SubParsersAction) -> None:
    sim = subparsers.add_parser(
        "sim",
        help="fly a mission in process, the controller seeing the true state",
        description="Fly a bundled mission (by name) or a mission YAML file in an in-process "
        "simulation and print the tracking table (the paper's Table 2 format).",
    )
    sim.add_argument("mission", metavar="NAME_OR_FILE")
    sim.add_argument("--no-observer", action="store_true", help="disable the disturbance observer")
    sim.add_argument(
        "--rate", type=float, metavar="HZ", help="control rate (default: the mission's)"
    )
    sim.add_argument(
        "--duration", type=float, metavar="S", help="simulated time (default: the mission's)"
    )
    sim.add_argument("--json", action="store_true", help="print the summary as JSON")
    sim.add_argument(
        "--out", type=Path, metavar="DIR", help="write time series, summary and figures"
    )
    sim.add_argument(
        "--controller",
        choices=("flmpc", "nmpc"),
        default="flmpc",
        help="flmpc (default), or nmpc: the nonlinear MPC (CasADi, docs/nmpc.md)",
    )
    sim.set_defaults(handler=run_sim_command)


def run_sim_command(args: argparse.Namespace) -> int:
    from mission.config import load_mission
    from mission.metrics import format_table
    from mission.runs import write_run
    from mission.sim import run_sim

    if args.controller == "nmpc":
        from offboard.nmpc import import_casadi

        import_casadi()  # a missing extra is the one-line error, before anything starts
    mission = load_mission(args.mission)
    if args.rate is not None and not 0 < args.rate <= mission.physics_rate_hz:
        raise ConfigError(
            "--rate", args.rate, f"0 < rate <= physics rate {mission.physics_rate_hz:g} Hz"
        )
    if args.duration is not None and not 0 < args.duration <= 7200:
        raise ConfigError("--duration", args.duration, "0 < duration <= 7200 s")
    result = run_sim(
        mission,
        observer=False if args.no_observer else None,
        rate_hz=args.rate,
        duration_s=args.duration,
        controller=args.controller,
    )
    if args.out is not None:
        write_run(args.out, result.series, result.summary)
    if args.json:
        print(summary_json(result.summary))
    else:
        title = f"{mission.name}: {mission.description}" + (
            " (no observer)" if args.no_observer else ""
        )
        print(format_table(result.summary, title))
        print(
            f"simulated {result.summary['sim_s']:.1f} s in {result.summary['wall_s']:.2f} s "
            f"(real-time factor {result.summary['real_time_factor']:.1f})"
        )
    return 0


def _report_parser(subparsers: argparse._SubParsersAction) -> None:
    report = subparsers.add_parser(
        "report",
        help="print the table and draw the figures of a past run",
        description="Print the tracking table of a run directory (flmpc sim --out, flmpc "
        "run, flmpc offboard) and, with the plot extra, write its figures there: tracking "
        "error, attitude, thrust and torque against bounds, disturbance, timing, and the "
        "paper's position and 3-D path (docs/report.md). Without matplotlib: the table, "
        f"a line saying how to get figures, and exit code {EXIT_NO_FIGURES}.",
    )
    report.add_argument("run_dir", metavar="RUN_DIR", type=Path)
    report.add_argument("--json", action="store_true", help="print the summary as JSON")
    report.add_argument(
        "--against",
        type=Path,
        metavar="RUN_DIR",
        help="another run overlaid on the position and 3-D figures (the paper's with and "
        "without the disturbance observer)",
    )
    report.set_defaults(handler=run_report_command)


def run_report_command(args: argparse.Namespace) -> int:
    from mission import report
    from mission.metrics import format_table

    run, notes = report.read_run_dir(args.run_dir)
    table, note = report.table_summary(run)
    notes += [note] if note else []
    if args.json:
        print(summary_json(run.summary))
    elif table is not None:
        print(format_table(table, run.name))
    against = None if args.against is None else report.read_run_dir(args.against)[0]
    for note in notes:
        print(f"flmpc report: {note}", file=sys.stderr)
    try:
        drawn, skipped = report.draw_report(args.run_dir, run, against)
    except report.PlotExtraMissing as exc:
        print(f"flmpc report: no figures: {exc}", file=sys.stderr)
        return EXIT_NO_FIGURES
    for note in skipped:
        print(f"flmpc report: {note}", file=sys.stderr)
    print("figures: " + ", ".join(str(p) for p in drawn), file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flmpc",
        description="Feedback-linearization MPC for quadcopters over MAVLink, with a bundled SITL vehicle.",
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    registrars: list[Callable[[argparse._SubParsersAction], None]] = [
        _sim_parser,
        add_sitl_parser,
        add_offboard_parsers,
        add_identify_parser,
        add_relay_parser,
        _report_parser,
        add_campaign_parser,
    ]
    for register in registrars:
        register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args))
    except ConfigError as exc:
        print(f"flmpc: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (OSError, ValueError) as exc:
        print(f"flmpc: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("flmpc: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: one line for the user, the traceback on request
        if os.environ.get("FLMPC_DEBUG"):
            raise
        print(
            f"flmpc: internal error: {exc.__class__.__name__}: {exc} (FLMPC_DEBUG=1 shows the traceback)",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":
    sys.exit(main())
