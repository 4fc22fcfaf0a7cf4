"""Every benchmark that flies in process, measures one part alone, or flies ArduPilot's
scripted stand-in runs, briefly, and prints its figures; those that fly the bundled SITL
are in test_bench_flights.py (two files, so that two of the suite's workers share them)."""

from __future__ import annotations

import pytest

from tests.helpers.benches import run_bench

pytestmark = pytest.mark.integration

BENCHES = [
    (["bench_controller.py", "--repeats", "1", "--duration", "10"], ["median", "ratio", "real-time factor"]),
    (["start_transient_floor.py", "--no-baseline"], ["whole-run 3D RMSE floor"]),
    (["bench_vehicle_core.py", "--repeats", "1", "--duration", "1"], ["ms/tick"]),
    (["bench_ardupilot_scripted.py", "--ekf-gps", "1", "--duration", "2"],
     ["exit 0", "start to GUIDED flight", "takeoff overshoot", "estimated against the truth"]),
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
    (["bench_sitl_start.py", "--starts", "2", "--rounds", "1"], ["exec: CPU per start", "fork / exec: CPU per start"]),
]  # fmt: skip
# the optional extra a bench needs (nmpc, bench): without it the bench says so, and its test skips
NEEDS = {"bench_nmpc.py": "casadi", "start_transient_floor.py": "clarabel"}


@pytest.mark.parametrize(("args", "expected"), BENCHES, ids=[b[0][0] for b in BENCHES])
def test_that_the_bench_runs_and_prints_its_figures(args: list[str], expected: list[str]) -> None:
    if args[0] in NEEDS:
        pytest.importorskip(NEEDS[args[0]])
    run_bench(args, expected)
