"""The paper campaign's cases of one mission (No.1 by default: the 14 m step on the paper
airframe, attitude setpoints, ``--sensor-noise``, gusts of 0.05 m/s^2; No.2 the same step in
the wind of three sines), lockstep on the bundled SITL, each case as the
campaign flies it: its mission file with ``wind.gust_seed`` set, and the case's seed as the
vehicle's ``--seed`` (its sensor noise and gusts). Deterministic: the figures are the same
on any machine; only the wall time is not.

Prints one row per case (exit code, whole-run and after-10-s 3D RMSE against the truth,
final error, whole-run 3D RMSE against the estimate the law flew on) and how many ended
with a non-zero exit (docs/results.md, "No.1's 14 m steps on a noisy estimate", "No.2's
hover on a noisy estimate" and "No.3 / No.4 on a noisy estimate").

    python bench/bench_paper.py                 # the first 9 No.1 cases, 100 s each
    python bench/bench_paper.py --mission no2 --cases 10
    python bench/bench_paper.py --mission no2 --seeds 592328 --duration 30 \
        --set controller.mpc.torque_fraction_for_snap=0.5
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import yaml

from mission.campaign import Case, load_campaign, write_mission
from mission.dotted_keys import set_dotted
from mission.sitl_run import run_with_sitl

CAMPAIGN = "paper"


def _fly(
    case: Case, campaign_path: Path, duration: float | None, root: Path, sets: dict[str, Any]
) -> dict[str, Any]:
    seed = int(case.params["seed"])
    folder = root / str(seed)
    mission = write_mission(case, campaign_path, folder)
    if sets:
        document = yaml.safe_load(mission.read_text(encoding="utf-8"))
        for key, value in sets.items():
            document = set_dotted(document, key, value)
        mission.write_text(yaml.safe_dump(document, sort_keys=False), encoding="utf-8")
    code, summary = run_with_sitl(
        str(mission),
        folder / "run",
        sensor_noise=True,
        seed=seed,
        duration_s=duration,
        land_at_end=False,
    )
    return {
        "seed": seed,
        "exit": int(code),
        "rmse": summary.get("rmse_m", {}).get("3d"),
        "after10": summary.get("rmse_after_10s_m", {}).get("3d"),
        "final": summary.get("final_error_m"),
        "estimate": summary.get("estimate_rmse_m", {}).get("3d"),
    }


def _fmt(value: float | None, width: int) -> str:
    """A figure to 3 decimals; "-" for one the summary left out (a flight that ended early)."""
    return "-".rjust(width) if value is None else f"{value:{width}.3f}"


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--mission", default="no1", help="the campaign's mission (no1 .. no4)")
    parser.add_argument("--cases", type=int, default=9, help="the first N cases of the mission")
    parser.add_argument("--seeds", default="", help="only these seeds (comma-separated)")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a mission key for every case (dotted; the value as YAML), e.g. controller.mpc.X=1",
    )
    parser.add_argument("--duration", type=float, default=None, help="default: the mission's")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--keep", type=Path, default=None, help="keep the runs in this folder")
    args = parser.parse_args()
    campaign = load_campaign(CAMPAIGN, check_missions=False)
    cases = [c for c in campaign.cases if c.params["mission"] == args.mission][: args.cases]
    if args.seeds:
        wanted = {int(s) for s in args.seeds.split(",")}
        cases = [c for c in campaign.cases if c.params["mission"] == args.mission]
        cases = [c for c in cases if int(c.params["seed"]) in wanted]
    sets = {k: yaml.safe_load(v) for k, v in (item.split("=", 1) for item in args.set)}
    with (
        tempfile.TemporaryDirectory(prefix="paper-") as tmp_dir,
        ProcessPoolExecutor(args.workers) as pool,
    ):
        root = args.keep or Path(tmp_dir)
        futures = [pool.submit(_fly, c, campaign.path, args.duration, root, sets) for c in cases]
        rows = [f.result() for f in futures]
    print("seed    exit  whole run (m)  after 10 s (m)  final (m)  on the estimate (m)")
    columns = (("rmse", 13), ("after10", 14), ("final", 9), ("estimate", 19))
    for r in rows:
        figures = (_fmt(r[key], width) for key, width in columns)
        print(f"{r['seed']:<7} {r['exit']:>4}  " + "  ".join(figures))
    failed = [r["seed"] for r in rows if r["exit"] != 0]
    print(
        f"{len(rows) - len(failed)} of {len(rows)} exit 0" + (f"; not: {failed}" if failed else "")
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
