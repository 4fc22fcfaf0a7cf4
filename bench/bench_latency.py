"""Telemetry received -> setpoint sent latency of the offboard step (controller + setpoint
+ encode + send), over a lockstep SITL flight: ``python bench/bench_latency.py [S]``."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

from mission.offboard_run import run_with_sitl
from mission.runs import read_run


def main() -> int:
    duration = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        code, _summary = run_with_sitl("helix", out, setpoint_mode="torque", duration_s=duration)
        series, _ = read_run(out)
    lat = 1e3 * np.asarray(series["latency_s"])
    solve = 1e3 * np.asarray(series["solve_time_s"])
    print(f"exit {int(code)}; {lat.size} steps; telemetry->setpoint latency median "
          f"{np.median(lat):.3f} ms, p99 {np.percentile(lat, 99):.3f} ms, max {lat.max():.3f} ms; "
          f"MPC solve median {np.median(solve):.3f} ms")  # fmt: skip
    return int(code)


if __name__ == "__main__":
    sys.exit(main())
