"""Every benchmark that flies the bundled SITL over MAVLink runs, briefly, and prints its
figures."""

from __future__ import annotations

import pytest

from tests.helpers.benches import run_bench

pytestmark = pytest.mark.integration

BENCHES = [
    (["compare_baseline.py", "--missions", "no4-hover", "--modes", "torque", "--duration", "2"],
     ["| FL-MPC, torque |", "| baseline (px4-position) |"]),
    (["compare_truth_logs.py", "--baseline", "HEAD", "--duration", "2", "--flights", "helix-torque"],
     ["identical  helix-torque"]),
    (["bench_latency.py", "--duration", "2", "--repeats", "1", "--modes", "torque"], ["telemetry->setpoint median"]),
    (["bench_realtime.py", "--duration", "3", "--runs", "1", "--relay", "--delay-ms 1"],
     ["deadline", "link losses 0"]),
    (["bench_run.py", "--mission", "step", "--runs", "1", "--duration", "3"], ["flmpc run step, median of 1", "ratio to real time"]),
    (["bench_sitl_lockstep.py", "--runs", "1", "--duration", "2", "--streams", "quiet", "--vehicle-only",
      "--spin", "0.001"],
     ["lockstep RTF, quiet streams", "lockstep / alone"]),
    (["attitude_body_rates.py", "--duration", "2"],
     ["attitude, body rates sent (type_mask 0): exit 0", "attitude, body rates ignored (type_mask 7): exit 0"]),
    (["bench_sitl_mission.py", "--runs", "1"], ["| waypoint |", "wall time on the wire"]),
]  # fmt: skip


@pytest.mark.parametrize(("args", "expected"), BENCHES, ids=[b[0][0] for b in BENCHES])
def test_that_the_flying_bench_runs_and_prints_its_figures(
    args: list[str], expected: list[str]
) -> None:
    run_bench(args, expected)
