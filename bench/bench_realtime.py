"""The helix (No.3) at 1x wall clock in attitude mode on the bundled SITL: tracking on the
truth log and the real-time loop's deadline misses. Takes ~2.5 minutes per run.

    python bench/bench_realtime.py [--duration 100] [--runs 1] [--load N] [--realtime-priority P] [--stall-probe]

Targets (issue: offboard process): 3D RMSE <= 0.25 m, deadline misses < 0.1 %.
With ``--stall-probe`` an idle process beside each flight sleeps 5 ms at a time and
reports when it woke more than 20 ms late: stalls of the machine itself (a shared VM's),
which no process on it escapes, printed beside the misses. It is off by default because
it perturbs what it watches: the start transient it adds to (paired 20 s runs, median
of 3: 0.0609 m with it, 0.0560 m without).
``--load N`` keeps N CPU-bound processes running during the flights (a busy companion
computer); ``--realtime-priority P`` flies under SCHED_FIFO at P, as ``flmpc run
--realtime-priority`` does (root or CAP_SYS_NICE). Compare the two on the same load:

    python bench/bench_realtime.py --duration 20 --load 3
    python bench/bench_realtime.py --duration 20 --load 3 --realtime-priority 10

``--relay FLAGS`` flies through ``flmpc relay`` (its own process, seed 3) with those flags,
as ``tests/integration/test_link_realtime.py`` does; its lossy flight, three times beside
two CPU-bound processes (each run prints the load average at its end):

    python bench/bench_realtime.py --duration 20 --runs 3 --load 2 --realtime-priority 10 \
        --relay "--loss 0.1 --delay-ms 20 --jitter-ms 10"
"""

from __future__ import annotations

import argparse
import functools
import multiprocessing
import multiprocessing.connection
import os
import shlex
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from mission.scheduling import use_realtime_priority
from mission.sitl_run import run_with_sitl
from offboard.outcome import ExitCode
from tests.helpers.ports import free_udp_ports
from tests.helpers.relay_process import RelayProcess


def _burn() -> None:
    while True:
        pass


STALL_S = 0.020
_T = TypeVar("_T")


def _probe(stalls: multiprocessing.connection.Connection) -> None:
    """Sleep 5 ms at a time; send each wake-up more than STALL_S after the last."""
    last = time.monotonic()
    while True:
        time.sleep(0.005)
        now = time.monotonic()
        if now - last > STALL_S:
            stalls.send(now - last)
        last = now


def _stalls_during(flight: Callable[[], _T]) -> tuple[_T, list[float]]:
    """Run ``flight()`` beside the probe; its result and the machine's stalls (s)."""
    receive, send = multiprocessing.Pipe(duplex=False)
    probe = multiprocessing.Process(target=_probe, args=(send,), daemon=True)
    probe.start()
    try:
        result = flight()
    finally:
        probe.terminate()
    stalls: list[float] = []
    while receive.poll():
        stalls.append(receive.recv())
    return result, stalls


def _fly(
    duration_s: float, out_dir: Path, relay_flags: str | None
) -> tuple[ExitCode, dict[str, Any]]:
    """The helix in real time, through a relay process with ``relay_flags`` if given."""
    relays: list[RelayProcess] = []

    def through_relay(offboard_port: int) -> int:
        (listen,) = free_udp_ports(1)
        assert relay_flags is not None
        relays.append(
            RelayProcess(listen, offboard_port, seed=3, flags=tuple(shlex.split(relay_flags)))
        )
        return listen

    try:
        return run_with_sitl("helix", out_dir, setpoint_mode="attitude", duration_s=duration_s, lockstep=False,
                             sitl_api_port=None if relay_flags is None else through_relay, land_at_end=False)  # fmt: skip
    finally:
        for relay in relays:
            relay.stop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=100.0)
    parser.add_argument("--runs", type=int, default=1)
    parser.add_argument(
        "--load", type=int, default=0, metavar="N", help="CPU-bound processes during the flights"
    )
    parser.add_argument(
        "--realtime-priority", type=int, metavar="P", help="SCHED_FIFO priority of the flights"
    )
    parser.add_argument(
        "--stall-probe", action="store_true", help="an idle process beside reports machine stalls"
    )
    parser.add_argument("--relay", metavar="FLAGS", help="through flmpc relay with these flags")
    args = parser.parse_args()
    # the load starts first, at normal priority: it must not inherit the flights' policy
    load = [multiprocessing.Process(target=_burn, daemon=True) for _ in range(args.load)]
    for process in load:
        process.start()
    if args.realtime_priority is not None:
        use_realtime_priority(args.realtime_priority)
    policy = (
        "normal priority"
        if args.realtime_priority is None
        else f"SCHED_FIFO {args.realtime_priority}"
    )
    try:
        for run in range(args.runs):
            with tempfile.TemporaryDirectory() as tmp:
                flight = functools.partial(_fly, args.duration, Path(tmp), args.relay)
                (code, summary), stalls = (
                    _stalls_during(flight) if args.stall_probe else (flight(), [])
                )
            timing = summary["timing"]
            lat = timing["telemetry_to_setpoint_ms"]
            stretches = [periods for _, periods in timing["deadline_miss_events"]]
            print(
                f"run {run + 1} ({policy}, {args.load} CPU-bound processes): exit {int(code)}, 3D RMSE "
                f"{summary['rmse_m']['3d']:.4f} m (target <= 0.25), after 10 s "
                f"{summary['rmse_after_10s_m']['3d']:.4f} m; deadline misses {timing['deadline_misses']} of "
                f"{timing['steps']} steps = {100 * timing['deadline_miss_share']:.3f} % (target < 0.1 %) in "
                f"{len(stretches)} stretches (longest {max(stretches, default=0)} periods); "
                f"telemetry->setpoint median {lat['median']:.2f} ms, p99 {lat['p99']:.2f} ms; "
                f"stale telemetry flown through {timing['stale_telemetry_recovered']}, link losses "
                f"{timing['link_losses']}; load {os.getloadavg()[0]:.1f}"
                + (
                    ""
                    if not args.stall_probe
                    else f"; machine stalls seen by the idle probe (whole run, take-off and landing too): {len(stalls)}, "
                    f"{1e3 * sum(stalls):.0f} ms in all, longest {1e3 * max(stalls, default=0.0):.0f} ms"
                )
            )
    finally:
        for process in load:
            process.terminate()


if __name__ == "__main__":
    main()
