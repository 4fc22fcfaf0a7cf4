"""Soak: repeated figure-eights on the bundled SITL in lockstep for a long simulated time
(default one hour), both processes over UDP. Prints resident memory of both processes at
the start and the end of the flight, and the tracking error in the first and the last
minute (on the SITL's truth log).

    python bench/soak.py [--hours 1.0]

Targets (issue: trustworthy under faults): no crash, resident memory growth < 10 MB in
each process, last-minute RMSE within 1.2 times the first minute's (after the ramp).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import yaml

from mission.runs import read_run
from mission.sitl_run import run_with_sitl
from sitl_plant.truth_log import read_truth_log


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status", encoding="ascii") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def sitl_pid() -> int | None:
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                cmd = (entry / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"mission.sitl_launch" in cmd and str(os.getpid()).encode() != entry.name.encode():
                return int(entry.name)
    return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=1.0)
    parser.add_argument(
        "--out", type=Path, help="keep the run directory here (default: a temporary one)"
    )
    args = parser.parse_args()
    duration = 3600.0 * args.hours
    samples: dict[str, list[tuple[float, float]]] = {"offboard": [], "sitl": []}
    done = threading.Event()

    def offboard_flight_over(truth: Path) -> bool:
        """The truth log's last row left OFFBOARD (6) after having been in it."""
        try:
            with truth.open("rb") as handle:
                handle.seek(max(0, truth.stat().st_size - 4096))
                tail = handle.read().decode("ascii", "replace").splitlines()
        except OSError:
            return False
        header = truth.open().readline().strip().split(",") if truth.exists() else []
        if "custom_main" not in header or len(tail) < 2:
            return False
        mode = float(tail[-2].split(",")[header.index("custom_main")])
        seen["offboard"] = seen["offboard"] or mode == 6
        return seen["offboard"] and mode != 6

    seen = {"offboard": False}

    def watch(truth: Path) -> None:
        start = time.monotonic()
        while not done.wait(5.0) and not offboard_flight_over(truth):
            pid = sitl_pid()
            samples["offboard"].append((time.monotonic() - start, rss_mb(os.getpid())))
            if pid is not None:
                samples["sitl"].append((time.monotonic() - start, rss_mb(pid)))

    with tempfile.TemporaryDirectory() as scratch:
        tmp = str(args.out) if args.out is not None else scratch
        Path(tmp).mkdir(parents=True, exist_ok=True)
        mission = Path(tmp) / "soak.yaml"
        mission.write_text(yaml.safe_dump({
            "name": "soak", "airframe": "sih-quadx", "duration_s": duration,
            "trajectory": {"kind": "figure-eight", "amplitude_m": 3.0, "peak_speed_m_s": 2.0, "ramp_s": 5.0},
        }))  # fmt: skip
        watcher = threading.Thread(
            target=watch, args=(Path(tmp) / "run" / "truth.csv",), daemon=True
        )
        watcher.start()
        wall = time.perf_counter()
        code, summary = run_with_sitl(str(mission), Path(tmp) / "run")
        wall = time.perf_counter() - wall
        done.set()
        truth = read_truth_log(Path(tmp) / "run" / "truth.csv")
        series, _ = read_run(Path(tmp) / "run")
    print(f"soak {duration:.0f} s simulated in {wall:.0f} s wall: exit {int(code)}, "
          f"whole-run 3D RMSE {summary['rmse_m']['3d']:.4f} m")  # fmt: skip
    for name, values in samples.items():
        if len(values) >= 2:
            # Growth after warm-up (the first minute of wall time) to the end.
            warm = [v for t, v in values if t >= 60.0] or [values[0][1]]
            print(f"  {name}: resident {warm[0]:.1f} MB after warm-up -> {values[-1][1]:.1f} MB at the end "
                  f"(growth {values[-1][1] - warm[0]:+.1f} MB, target < 10)")  # fmt: skip
    t, error = series["t_s"], series["pos_m"] - series["ref_pos_m"]
    first_window = (t >= 10.0) & (t < 70.0)  # the first minute after the ramp
    last_window = t >= t[-1] - 60.0
    first = float(np.sqrt(np.mean(np.sum(error[first_window] ** 2, axis=1))))
    last = float(np.sqrt(np.mean(np.sum(error[last_window] ** 2, axis=1))))
    if first > 0:
        print(
            f"  tracking: first minute {first:.4f} m, last minute {last:.4f} m, ratio {last / first:.2f} (target <= 1.2)"
        )
    print(f"  truth log rows: {truth['t_s'].size}")


if __name__ == "__main__":
    main()
