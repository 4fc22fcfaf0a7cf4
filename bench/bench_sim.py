"""The in-process flight's cost against an earlier commit's, in the same run: CPU
seconds of ``run_sim`` on a mission (default the 100 s helix, No.3), the two trees
flown by turns in fresh interpreters, and whether the two flights are the same to the
bit (every series but the solver's timing, and the summary without its wall-clock keys).

    python bench/bench_sim.py [--baseline REV] [--runs 5] [--mission helix] [--duration S]
                              [--require-identical]

``--baseline`` (default: main before the control step's speed-up of issue 12) is
extracted with ``git archive`` into a temporary directory. On a shared machine the CPU
times move with the other load (printed with them): compare the ratio of the medians,
each pair of runs taken back to back.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BASELINE = "1ed5ab3"  # main before the second speed-up of issue 12 (the control step)

# Run in a fresh interpreter with PYTHONPATH at one tree: one flight, its CPU time and
# a digest of what it flew.
FLIGHT = """
import hashlib, inspect, json, sys, time
from dataclasses import replace
from mission.config import load_mission
from mission.sim import run_sim
mission = load_mission(sys.argv[1])
mission = replace(mission, controller=replace(mission.controller, mpc=replace(
    mission.controller.mpc, solver_time_limit_s=1e10)))  # as a campaign case: no wall budget
duration = float(sys.argv[2]) if sys.argv[2] != "-" else None
case = sys.argv[3] == "case" and "attitude" in inspect.signature(run_sim).parameters
cpu = time.process_time()
result = run_sim(mission, duration_s=duration, **({"attitude": False} if case else {}))
cpu = time.process_time() - cpu
digest = hashlib.sha256()
for name in sorted(result.series):
    if name != "solve_time_s" and sys.argv[3] != "case":
        digest.update(name.encode()); digest.update(result.series[name].tobytes())
summary = {k: v for k, v in result.summary.items()
           if k not in ("wall_s", "real_time_factor", "mpc_solve_ms")}
digest.update(json.dumps(summary, sort_keys=True).encode())
print(json.dumps({"cpu_s": cpu, "sim_s": result.summary["sim_s"], "digest": digest.hexdigest(),
                  "rmse_3d_m": result.summary["rmse_m"]["3d"]}))
"""


def extract(rev: str, folder: Path) -> Path:
    archive = folder / "baseline.tar"
    subprocess.run(["git", "-C", str(ROOT), "archive", "-o", str(archive), rev], check=True)
    tree = folder / "tree"
    with tarfile.open(archive) as tar:
        tar.extractall(tree, filter="data")
    return tree


def fly(tree: Path, mission: str, duration: float | None, case: bool) -> dict[str, float | str]:
    env = dict(os.environ, PYTHONPATH=str(tree))
    args = [sys.executable, "-c", FLIGHT, mission, str(duration) if duration else "-"]
    args.append("case" if case else "sim")
    out = subprocess.run(args, env=env, cwd=tree, capture_output=True, text=True, check=True)
    result: dict[str, float | str] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", default=BASELINE, metavar="REV")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--mission", default="helix")
    parser.add_argument("--duration", type=float, default=None, metavar="S")
    parser.add_argument(
        "--campaign-case",
        action="store_true",
        help="fly as a campaign's case (the summary alone compared)",
    )
    parser.add_argument(
        "--require-identical",
        action="store_true",
        help="exit 1 unless the two trees fly the same flight to the bit",
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="flmpc-bench-sim-") as scratch:
        base_tree = extract(args.baseline, Path(scratch))
        base, new = [], []
        for _ in range(args.runs):
            base.append(fly(base_tree, args.mission, args.duration, args.campaign_case))
            new.append(fly(ROOT, args.mission, args.duration, args.campaign_case))
    base_cpu = [float(r["cpu_s"]) for r in base]
    new_cpu = [float(r["cpu_s"]) for r in new]
    ratios = sorted(b / n for b, n in zip(base_cpu, new_cpu, strict=True))
    sim_s = float(new[0]["sim_s"])
    identical = {r["digest"] for r in base} == {r["digest"] for r in new} and len(
        {r["digest"] for r in new}
    ) == 1
    print(f"{args.mission}, {sim_s:g} s in process, {args.runs} runs each, load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")  # fmt: skip
    for name, cpu in ((f"baseline {args.baseline}", base_cpu), ("this tree", new_cpu)):
        median = statistics.median(cpu)
        print(f"  {name:18s} CPU {median:6.2f} s median (min {min(cpu):.2f}, max {max(cpu):.2f}), "
              f"{sim_s / median:5.1f}x real time")  # fmt: skip
    print(f"  speed-up per pair: median {statistics.median(ratios):.2f}x "
          f"(min {ratios[0]:.2f}, max {ratios[-1]:.2f}); "
          f"ratio of medians {statistics.median(base_cpu) / statistics.median(new_cpu):.2f}x")  # fmt: skip
    compared = "summary" if args.campaign_case else "flight"
    print(f"  same {compared} to the bit: {'yes' if identical else 'NO'} "
          f"(RMSE {base[0]['rmse_3d_m']} / {new[0]['rmse_3d_m']} m)")  # fmt: skip
    # a baseline with another law flies another flight: only a pure speed-up must match
    return 1 if args.require_identical and not identical else 0


if __name__ == "__main__":
    sys.exit(main())
