"""What starting a SITL child costs, exec'd against forked from the launcher's server
(``mission.sitl_process``): CPU per start and the time until its start line.

    python bench/bench_sitl_start.py [--starts 10] [--rounds 3]

Each round starts ``--starts`` SITLs one after another by exec, then as many forked (a
fresh launcher each round, so its server's own start and imports are in the fork
figure), each flying ``--duration`` s in real time on its own ports and waited for. CPU
is the whole machine's over the batch (``/proc/stat``: a forked SITL is the server's
child, not ours, so our rusage would not see it): run it on an otherwise idle machine.
Printed: per mode the median over rounds of CPU per start, and the median and p90 over
all starts of the time from the call to the start line; the ratios fork / exec.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from mission.sitl_process import SITL_MODULE, SitlLauncher  # noqa: E402
from tests.helpers.ports import free_udp_ports  # noqa: E402
from tests.helpers.sitl_start import wait_for_start_line  # noqa: E402


def machine_cpu_s() -> float:
    """CPU seconds the whole machine has spent (user, nice, system) since boot."""
    fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:4]
    return sum(int(f) for f in fields) / os.sysconf("SC_CLK_TCK")


def batch(how: str, starts: int, duration_s: float, out: Path) -> tuple[float, list[float]]:
    """CPU per start and each start's seconds to its start line."""
    launcher = SitlLauncher(exec_first=starts if how == "exec" else 0)
    latencies = []
    cpu0 = machine_cpu_s()
    for k in range(starts):
        (port,) = free_udp_ports(1)
        log_path = out / f"{how}-{k}.log"
        command = [sys.executable, "-m", SITL_MODULE, "--no-gcs", "--api-port", str(port),
                   "--api-local-port", "0", "--duration", f"{duration_s:g}"]  # fmt: skip
        t0 = time.perf_counter()
        with log_path.open("w") as log:
            child = launcher.start(command, log=log)
        if not wait_for_start_line(child, log_path, poll_s=0.002):
            raise SystemExit(f"{how} SITL did not start ({child.poll()}): {log_path.read_text()}")
        latencies.append(time.perf_counter() - t0)
        if child.wait(60) != 0:
            raise SystemExit(f"{how} SITL exited {child.returncode}: {log_path.read_text()}")
    return (machine_cpu_s() - cpu0) / starts, latencies


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--starts", type=int, default=10)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--duration", type=float, default=0.2, help="each SITL's flight, s")
    args = parser.parse_args()
    cpu: dict[str, list[float]] = {"exec": [], "fork": []}
    latency: dict[str, list[float]] = {"exec": [], "fork": []}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.rounds):
            for how in ("exec", "fork"):
                per_start, latencies = batch(how, args.starts, args.duration, Path(tmp))
                cpu[how].append(per_start)
                latency[how] += latencies
    figures = {}
    for how in ("exec", "fork"):
        ms = sorted(1e3 * t for t in latency[how])
        figures[how] = (
            statistics.median(cpu[how]),
            statistics.median(ms),
            ms[int(0.9 * (len(ms) - 1))],
        )
        print(f"{how}: CPU per start {figures[how][0]:.3f} s (median of {args.rounds} rounds of "
              f"{args.starts}, {args.duration:g} s flights), start line after median "
              f"{figures[how][1]:.0f} ms, p90 {figures[how][2]:.0f} ms")  # fmt: skip
    print(f"fork / exec: CPU per start {figures['fork'][0] / figures['exec'][0]:.2f}, "
          f"start line median {figures['fork'][1] / figures['exec'][1]:.2f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
