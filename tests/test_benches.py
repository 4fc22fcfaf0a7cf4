"""Every benchmark runs, briefly, and prints its figures (the figures themselves are the
benches' business: timing targets do not belong in tests)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.integration

BENCHES = [
    (["bench_controller.py", "--repeats", "1"], ["median", "ratio", "real-time factor"]),
    (["start_transient_floor.py", "--no-baseline", "--catch-up", "4"], ["whole-run 3D RMSE floor"]),
    (["compare_baseline.py", "--missions", "no4-hover", "--modes", "torque", "--duration", "2"],
     ["| FL-MPC, torque |", "| baseline (px4-position) |"]),
    (["compare_truth_logs.py", "--baseline", "HEAD", "--duration", "2", "--flights", "helix-torque"],
     ["identical  helix-torque"]),
    (["bench_latency.py", "--duration", "2", "--repeats", "1", "--modes", "torque"], ["telemetry->setpoint median"]),
    (["bench_realtime.py", "--duration", "3", "--runs", "1"], ["deadline"]),
    (["bench_run.py", "--mission", "step", "--runs", "1"], ["flmpc run step, median of 1", "ratio to real time"]),
    (["bench_sitl_lockstep.py", "--runs", "1", "--duration", "2", "--streams", "quiet", "--vehicle-only",
      "--spin", "0.001"],
     ["lockstep RTF, quiet streams", "lockstep / alone"]),
    (["bench_vehicle_core.py", "--repeats", "1", "--duration", "1"], ["ms/tick"]),
    (["bench_ardupilot_scripted.py", "--ekf-gps", "1", "--duration", "2"],
     ["exit 0", "start to GUIDED flight", "takeoff overshoot", "estimated against the truth"]),
    (["attitude_body_rates.py", "--duration", "2"],
     ["attitude, body rates sent (type_mask 0): exit 0", "attitude, body rates ignored (type_mask 7): exit 0"]),
    (["bench_sitl_mission.py", "--runs", "1"], ["| waypoint |", "wall time on the wire"]),
    (["soak.py", "--hours", "0.005"], ["soak 18 s simulated", "tracking: first minute"]),
    (["bench_relay.py", "--count", "50", "--repeats", "1"],
     ["relay's added latency", "p99 ratio relay / direct", "stop() with 100 datagrams queued"]),
    (["bench_nmpc.py", "--missions", "no3", "--settings", "process", "--duration", "0.5",
      "--controllers", "flmpc,nmpc-rti,nmpc-rti-osqp,nmpc-ipopt"],
     ["| misses 100 Hz | misses 50 Hz |", "| no3 | process | nmpc-rti |", "| no3 | process | nmpc-rti-osqp |",
      "| no3 | process | nmpc-ipopt |", "cost of the cheapest NMPC variant at equal or better whole-run RMSE"]),
    (["bench_campaign.py", "--duration", "1", "--cases", "2", "--lockstep-cases", "0", "--no-ray"],
     ["cases/min", "workers 2 / workers 1 throughput ratio"]),
    (["bench_sim.py", "--runs", "1", "--duration", "1"], ["speed-up per pair", "same flight to the bit:"]),
]  # fmt: skip


@pytest.mark.parametrize(("args", "expected"), BENCHES, ids=[b[0][0] for b in BENCHES])
def test_that_the_bench_runs_and_prints_its_figures(args: list[str], expected: list[str]) -> None:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run([sys.executable, str(REPO / "bench" / args[0]), *args[1:]], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=240)  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for text in expected:
        assert text in proc.stdout, proc.stdout
