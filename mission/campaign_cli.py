"""``flmpc campaign FILE`` and ``flmpc campaign report DIR``: the command line over
:mod:`mission.campaign_run` (flying) and :mod:`mission.campaign_report` (reading)."""

from __future__ import annotations

import json
import math
import signal
import sys
from pathlib import Path
from types import FrameType
from typing import Any

from mission.campaign_run import EXIT_INTERRUPTED, RAY_INSTALL, ray_module, run_campaign
from mission.schema import ConfigError


def add_campaign_parser(subparsers: Any) -> None:
    """``flmpc campaign FILE`` and ``flmpc campaign report DIR``."""
    p = subparsers.add_parser(
        "campaign", help="fly a campaign of seeded cases (process pool or Ray); 'campaign report DIR'",
        description="Fly every case of a campaign (a bundled name or a YAML file, docs/campaigns.md): "
        "one row per case in DIR/results.csv (and .parquet with pyarrow), resumable. "
        "'flmpc campaign report DIR' prints per-group percentiles and failure counts.",
    )  # fmt: skip
    p.add_argument("target", metavar="NAME_OR_FILE", help="a campaign, or 'report' followed by DIR")
    p.add_argument(
        "report_dir",
        metavar="DIR",
        nargs="?",
        type=Path,
        help="with 'report': the campaign's directory",
    )
    p.add_argument(
        "--out", type=Path, metavar="DIR", help="campaign directory (default campaigns/NAME)"
    )
    p.add_argument("--workers", type=int, metavar="N", help="worker processes (default: all cores)")
    p.add_argument(
        "--ray",
        metavar="ADDRESS",
        help=f"run the cases as Ray tasks on the cluster at ADDRESS, or 'local' ({RAY_INSTALL})",
    )
    p.add_argument(
        "--timeout", type=float, metavar="S", help="per case (default: the campaign's timeout_s)"
    )
    p.add_argument(
        "--keep-runs",
        action="store_true",
        help="keep every case's run directory (failed ones always)",
    )
    p.add_argument(
        "--dry-run", action="store_true", help="check the campaign and list its cases; fly nothing"
    )
    p.add_argument(
        "--by", metavar="DIM", action="append", help="report: group by these dimensions only"
    )
    p.set_defaults(handler=run_campaign_command)


def run_campaign_command(args: Any) -> int:
    if args.target == "report":
        from mission.campaign_report import run_report

        if args.report_dir is None:
            raise ConfigError("report", None, "a campaign directory: flmpc campaign report DIR")
        return run_report(args.report_dir, by=args.by)
    from mission.campaign import load_campaign

    if args.report_dir is not None:
        raise ConfigError(
            "DIR", str(args.report_dir), "no second argument (only 'campaign report DIR' takes one)"
        )
    if args.workers is not None and not 1 <= args.workers <= 1024:
        raise ConfigError("--workers", args.workers, "1 to 1024 processes")
    if args.timeout is not None and not (math.isfinite(args.timeout) and args.timeout > 0):
        raise ConfigError("--timeout", args.timeout, "a positive number of seconds")
    if args.ray is not None:
        ray_module(args.ray)  # missing: one line naming the install command, nothing started
    campaign = load_campaign(args.target)
    if args.dry_run:
        print(f"campaign {campaign.spec.name}: {len(campaign.cases)} cases over "
              f"{', '.join(campaign.dimensions) or 'no dimensions'}")  # fmt: skip
        for case in campaign.cases:
            print(f"{case.index:5d} {case.hash} {json.dumps(case.params)}")
        return 0
    out = args.out or Path("campaigns") / campaign.spec.name
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        outcome = run_campaign(campaign, out, workers=args.workers, ray_address=args.ray,
                               keep_runs=args.keep_runs, timeout_s=args.timeout)  # fmt: skip
    except KeyboardInterrupt:
        print(
            f"flmpc: campaign interrupted; run the same command again to resume ({out})",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    finally:
        signal.signal(signal.SIGTERM, previous)
    counts = ", ".join(f"{n} {s}" for s, n in outcome.counts.items() if n)
    print(f"campaign {campaign.spec.name}: {outcome.total} cases ({outcome.skipped} from before, "
          f"{outcome.flown} flown now): {counts}")  # fmt: skip
    print("table: " + ", ".join(str(p) for p in outcome.tables))
    return 0


def _interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt
