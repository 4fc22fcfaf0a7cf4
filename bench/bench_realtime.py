"""The helix (No.3) at 1x wall clock in attitude mode on the bundled SITL: tracking on the
truth log and the real-time loop's deadline misses. Takes ~2.5 minutes per run.

    python bench/bench_realtime.py [--duration 100] [--runs 1]

Targets (issue: offboard process): 3D RMSE <= 0.25 m, deadline misses < 0.1 %.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from mission.offboard_run import run_with_sitl


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=100.0)
    parser.add_argument("--runs", type=int, default=1)
    args = parser.parse_args()
    for run in range(args.runs):
        with tempfile.TemporaryDirectory() as tmp:
            code, summary = run_with_sitl("helix", Path(tmp), setpoint_mode="attitude", duration_s=args.duration, lockstep=False)
        timing = summary["timing"]
        lat = timing["telemetry_to_setpoint_ms"]
        print(
            f"run {run + 1}: exit {int(code)}, 3D RMSE {summary['rmse_m']['3d']:.4f} m (target <= 0.25), "
            f"after 10 s {summary['rmse_after_10s_m']['3d']:.4f} m; deadline misses {timing['deadline_misses']} "
            f"of {timing['steps']} steps = {100 * timing['deadline_miss_share']:.3f} % (target < 0.1 %); "
            f"telemetry->setpoint median {lat['median']:.2f} ms, p99 {lat['p99']:.2f} ms"
        )


if __name__ == "__main__":
    main()
