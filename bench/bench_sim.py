"""The in-process flight's cost against an earlier commit's, in the same run: CPU
seconds of ``run_sim`` on a mission (default the 100 s helix, No.3), the two trees
flown by turns in fresh interpreters, and whether the two flights are the same to the
bit (every series but the solver's timing, and the summary without its wall-clock keys),
and else the largest relative difference of the summary's figures (``--rtol``).

    python bench/bench_sim.py [--baseline REV] [--runs 5] [--mission helix] [--duration S]
                              [--require-identical] [--rtol 1e-6] [--campaign-case]
                              [--gusts SIGMA]

``--baseline`` (default c1df606: main before the compiled RK4 and the mapped MPC of issue
12) is extracted with ``git archive`` into a temporary directory. On a shared machine the CPU
times move with the other load (printed with them): compare the ratio of the medians,
each pair of runs taken back to back. Each flight follows a 0.05 s one in the same
interpreter, which loads what a campaign's worker loads once (numba's compiled RK4).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
BASELINE = "c1df606"  # main before the third speed-up of issue 12 (compiled RK4, mapped MPC)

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
gusts = float(sys.argv[4])
if gusts > 0.0:  # as bench_campaign's cases: gusts of that sigma per axis, seed 1
    mission = replace(mission, wind=replace(mission.wind, gust_sigma_m_s2=(gusts,) * 3, gust_seed=1))
# a campaign's worker flies many cases: a first short flight loads what loads once
run_sim(mission, duration_s=0.05, **({"attitude": False} if case else {}))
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
def leaves(prefix, value):
    if isinstance(value, dict):
        for key, item in value.items():
            yield from leaves(f"{prefix}.{key}" if prefix else key, item)
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        yield prefix, float(value)
print(json.dumps({"cpu_s": cpu, "sim_s": result.summary["sim_s"], "digest": digest.hexdigest(),
                  "rmse_3d_m": result.summary["rmse_m"]["3d"], "figures": dict(leaves("", summary))}))
"""


def extract(rev: str, folder: Path) -> Path:
    archive = folder / "baseline.tar"
    subprocess.run(["git", "-C", str(ROOT), "archive", "-o", str(archive), rev], check=True)
    tree = folder / "tree"
    with tarfile.open(archive) as tar:
        tar.extractall(tree, filter="data")
    return tree


def fly(
    tree: Path, mission: str, duration: float | None, case: bool, gusts: float
) -> dict[str, Any]:
    env = dict(os.environ, PYTHONPATH=str(tree))
    args = [sys.executable, "-c", FLIGHT, mission, str(duration) if duration else "-"]
    args += ["case" if case else "sim", str(gusts)]
    out = subprocess.run(args, env=env, cwd=tree, capture_output=True, text=True, check=True)
    result: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", default=BASELINE, metavar="REV")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--mission", default="helix")
    parser.add_argument("--duration", type=float, default=None, metavar="S")
    parser.add_argument(
        "--gusts",
        type=float,
        default=0.0,
        metavar="SIGMA",
        help="add gusts of SIGMA m/s^2 per axis (seed 1), as bench_campaign's cases (0.05)",
    )
    parser.add_argument(
        "--campaign-case",
        action="store_true",
        help="fly as a campaign's case (the summary alone compared)",
    )
    parser.add_argument(
        "--require-identical",
        action="store_true",
        help="exit 1 unless the two trees' summary figures agree within --rtol",
    )
    parser.add_argument(
        "--rtol",
        type=float,
        default=1e-6,
        help="relative tolerance of the summary figures (default 1e-6: a last-bit change "
        "at a step that the QP solver takes can change its iteration count, ~1e-7 after)",
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="flmpc-bench-sim-") as scratch:
        base_tree = extract(args.baseline, Path(scratch))
        base, new = [], []
        for _ in range(args.runs):
            base.append(fly(base_tree, args.mission, args.duration, args.campaign_case, args.gusts))
            new.append(fly(ROOT, args.mission, args.duration, args.campaign_case, args.gusts))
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
    worst, name = max_relative_difference(base[0]["figures"], new[0]["figures"])
    print(f"  same {compared} to the bit: {'yes' if identical else 'no'} "
          f"(RMSE {base[0]['rmse_3d_m']} / {new[0]['rmse_3d_m']} m)")  # fmt: skip
    within = worst <= args.rtol
    print(f"  summary figures within {args.rtol:g} relative: {'yes' if within else 'NO'} "
          f"(largest difference {worst:.2g}, {name})")  # fmt: skip
    # a baseline with another law flies another flight: only a pure speed-up must match
    return 1 if args.require_identical and not within else 0


def max_relative_difference(a: Any, b: Any) -> tuple[float, str]:
    """The largest relative difference between two flights' summary figures (a figure
    missing on one side counts as infinite), and its name."""
    worst, name = 0.0, "-"
    for key in sorted(set(a) | set(b)):
        if key not in a or key not in b:
            return math.inf, key
        x, y = a[key], b[key]
        scale = max(abs(x), abs(y))
        diff = 0.0 if x == y else abs(x - y) / scale if scale > 0 else math.inf
        if diff > worst:
            worst, name = diff, key
    return worst, name


if __name__ == "__main__":
    sys.exit(main())
