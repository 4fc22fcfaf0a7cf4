"""Wall time of ``flmpc run MISSION`` as a user runs it (a fresh process each time: the
imports, the SITL child, the flight in lockstep, the landing, the run directory), split
into its phases from the summary and the stderr lines' arrival times.

    python bench/bench_run.py [--mission helix] [--runs 5] [--setpoint-mode attitude] [--compare-spin]

Printed per run and as medians over the runs: total wall; start-up (process start to
the offboard switch); the offboard flight (``timing.offboard_wall_s``) and its
real-time factor; the rest (hold, landing, summary, run directory). The baseline is
the mission's own duration at 1x wall clock (what a real-time run takes), given as a
ratio; the issue's target for the helix is under 10 s in total. ``--compare-spin`` also
runs the mission with ``--lockstep-spin 0`` (both processes sleep at once while waiting),
alternating with the default runs, and prints the ratio of the medians.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def one_run(
    mission: str, setpoint_mode: str | None, duration_s: float | None, extra: tuple[str, ...] = ()
) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "mission.cli", "run", mission, "--out", str(Path(tmp) / "run"), "--json",
               *extra]  # fmt: skip
        if duration_s is not None:
            cmd += ["--duration", f"{duration_s:g}"]
        if setpoint_mode:
            cmd += ["--setpoint-mode", setpoint_mode]
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert proc.stderr is not None and proc.stdout is not None
        offboard_at = float("nan")
        for line in proc.stderr:
            if "offboard at t =" in line:
                offboard_at = time.perf_counter() - t0
        out = proc.stdout.read()
        proc.wait()
        total = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"flmpc run {mission} exited {proc.returncode}:\n{out}")
    summary = json.loads(out)
    flight = float(summary["timing"]["offboard_wall_s"])
    return {
        "total": total,
        "startup": offboard_at,
        "flight": flight,
        "flight_rtf": float(summary["sim_s"]) / flight,
        "rest": total - offboard_at - flight,
        "sim_s": float(summary["sim_s"]),
        "rmse": float(summary["rmse_m"]["3d"]),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mission", default="helix")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--setpoint-mode", choices=("attitude", "rates", "torque"))
    parser.add_argument(
        "--duration", type=float, metavar="S", help="offboard flight (default: the mission's)"
    )
    parser.add_argument(
        "--compare-spin", action="store_true", help="also run with --lockstep-spin 0"
    )
    args = parser.parse_args()
    runs = []
    sleeping = []
    for k in range(args.runs):
        if args.compare_spin:
            sleeping.append(
                one_run(args.mission, args.setpoint_mode, args.duration, ("--lockstep-spin", "0"))
            )
        r = one_run(args.mission, args.setpoint_mode, args.duration)
        runs.append(r)
        print(f"run {k + 1}: total {r['total']:.2f} s = start-up {r['startup']:.2f} + flight {r['flight']:.2f} "
              f"(RTF {r['flight_rtf']:.1f}) + hold/land/write {r['rest']:.2f}; 3D RMSE {r['rmse']:.4f} m")  # fmt: skip
    med = {key: statistics.median(r[key] for r in runs) for key in runs[0]}
    print(f"flmpc run {args.mission}, median of {len(runs)}: total {med['total']:.2f} s "
          f"(min {min(r['total'] for r in runs):.2f}, max {max(r['total'] for r in runs):.2f}); "
          f"start-up {med['startup']:.2f} s, flight {med['flight']:.2f} s (RTF {med['flight_rtf']:.1f}), "
          f"hold/land/write {med['rest']:.2f} s")  # fmt: skip
    print(
        f"ratio to real time ({med['sim_s']:g} s mission at 1x): {med['sim_s'] / med['total']:.1f}x faster"
    )
    if sleeping:
        base = {key: statistics.median(r[key] for r in sleeping) for key in ("total", "flight")}
        print(f"--lockstep-spin 0 (baseline), median of {len(sleeping)}: total {base['total']:.2f} s, flight "
              f"{base['flight']:.2f} s; ratio baseline / default: total {base['total'] / med['total']:.2f}x, "
              f"flight {base['flight'] / med['flight']:.2f}x")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
