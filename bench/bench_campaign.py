"""Campaign throughput: cases per minute in process and in lockstep, ``--workers 2``
against ``--workers 1``, Ray's overhead per case, and the driver's memory against the
number of cases.

    python bench/bench_campaign.py [--duration 100] [--cases 8] [--lockstep-cases 4] [--no-ray]
                                   [--overhead-cases 40] [--memory-cases 40 400]

Each measurement flies a fresh campaign of distinct cases (the helix, No.3, with gusts
of a different seed per case) in a temporary directory through ``run_campaign``, as
``flmpc campaign`` does. Wall time is the whole campaign (pool start included). Ray runs
the in-process campaign on a local Ray of as many CPUs as workers (``ray.init`` timed
apart) and its table is compared with the pool's, timing columns aside; flights of 0.1 s
on both engines give each engine's cost per case (a case's worker time, workers x wall /
cases, less its own ``case_wall_s``). The memory
figure is the driver's peak of traced Python allocations (tracemalloc) over a campaign of
0.1 s flights, for two campaign sizes. On a shared machine the figures move with the
other load: the load average is printed with them.
"""

from __future__ import annotations

import argparse
import csv
import io
import os
import resource
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path
from typing import Any

import yaml

from mission.campaign import load_campaign
from mission.campaign_run import is_volatile, run_campaign


def campaign_file(folder: Path, name: str, duration_s: float, cases: int, flight: str) -> Path:
    doc = {
        "name": name, "mission": "helix",
        "fixed": {"duration_s": duration_s, "flight": flight, "wind.gust_sigma_m_s2": [0.05, 0.05, 0.05]},
        "monte_carlo": {"draws": cases, "seed": 1, "dimensions": {
            "seed": {"kind": "integers", "low": 0, "high": 10**9}}},
    }  # fmt: skip
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


# out dir name -> CPU seconds per case (the pool's workers and their children, reaped)
CPU: dict[str, float] = {}


def fly(path: Path, out: Path, **kwargs: Any) -> tuple[float, int]:
    campaign = load_campaign(path)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    outcome = run_campaign(campaign, out, progress_stream=io.StringIO(), **kwargs)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    CPU[out.name] = cpu / len(campaign.cases)
    assert outcome.flown == len(campaign.cases), outcome
    return wall, outcome.counts["ok"]


def steady_rows(out: Path) -> list[dict[str, str]]:
    with (out / "results.csv").open(newline="", encoding="utf-8") as handle:
        return [
            {k: v for k, v in row.items() if not is_volatile(k)} for row in csv.DictReader(handle)
        ]


def dispatch_s(out: Path, wall_s: float, workers: int) -> float:
    """What an engine adds to each case: the worker time a case holds (``workers x wall /
    cases``) less the time the case itself took in its worker (``case_wall_s``)."""
    with (out / "results.csv").open(newline="", encoding="utf-8") as handle:
        inside = [float(row["case_wall_s"]) for row in csv.DictReader(handle)]
    return workers * wall_s / len(inside) - sum(inside) / len(inside)


def per_minute(cases: int, wall_s: float) -> float:
    return 60.0 * cases / wall_s


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--duration", type=float, default=100.0, help="simulated seconds per case")
    parser.add_argument("--cases", type=int, default=8, help="cases per in-process measurement")
    parser.add_argument(
        "--lockstep-cases", type=int, default=4, help="cases per lockstep measurement (0: none)"
    )
    parser.add_argument("--no-ray", action="store_true", help="leave Ray out")
    parser.add_argument("--overhead-cases", type=int, default=40,
                        help="cases of 0.1 s flown on the pool and on Ray (0: none)")  # fmt: skip
    parser.add_argument("--memory-cases", type=int, nargs=2, default=None, metavar=("N1", "N2"),
                        help="also measure the driver's memory over campaigns of N1 and N2 0.1 s cases")  # fmt: skip
    args = parser.parse_args()
    print(
        f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}, cores: {os.cpu_count()}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        sim = campaign_file(root, "sim", args.duration, args.cases, "sim")
        w1, ok1 = fly(sim, root / "w1", workers=1)
        w2, ok2 = fly(sim, root / "w2", workers=2)
        print(f"in process, {args.duration:g} s helix, {args.cases} cases: --workers 1 {w1:.1f} s "
              f"({per_minute(args.cases, w1):.1f} cases/min), --workers 2 {w2:.1f} s "
              f"({per_minute(args.cases, w2):.1f} cases/min); ok {ok1}, {ok2}")  # fmt: skip
        print(f"workers 2 / workers 1 throughput ratio: {w1 / w2:.2f}x")
        print(f"CPU per case (workers and their children): --workers 1 {CPU['w1']:.2f} s, "
              f"--workers 2 {CPU['w2']:.2f} s")  # fmt: skip
        print(
            f"1000 in-process cases at --workers 2, estimated: {1000 / per_minute(args.cases, w2):.1f} min"
        )
        if args.lockstep_cases:
            lock = campaign_file(root, "lock", args.duration, args.lockstep_cases, "lockstep")
            l1, _ = fly(lock, root / "l1", workers=1)
            l2, ok = fly(lock, root / "l2", workers=2)
            print(f"lockstep, {args.duration:g} s helix, {args.lockstep_cases} cases: --workers 1 {l1:.1f} s "
                  f"({per_minute(args.lockstep_cases, l1):.1f} cases/min), --workers 2 {l2:.1f} s "
                  f"({per_minute(args.lockstep_cases, l2):.1f} cases/min, ratio {l1 / l2:.2f}x); ok {ok}; "
                  f"CPU per case {CPU['l1']:.2f} s, {CPU['l2']:.2f} s")  # fmt: skip
        if not args.no_ray:
            try:
                import ray
            except ImportError:
                print("ray: not installed (pip install -e '.[ray]'), left out")
            else:
                t0 = time.perf_counter()
                ray.init(
                    num_cpus=2, include_dashboard=False, logging_level="ERROR", log_to_driver=False
                )
                init = time.perf_counter() - t0
                try:
                    wr, ok_ray = fly(sim, root / "ray", ray_address="local")
                    if args.overhead_cases:  # flights of 0.1 s: the engines' own cost per case
                        tiny = campaign_file(root, "tiny", 0.1, args.overhead_cases, "sim")
                        tr, _ = fly(tiny, root / "tiny-ray", ray_address="local")
                finally:
                    ray.shutdown()
                if args.overhead_cases:
                    tp, _ = fly(tiny, root / "tiny-pool", workers=2)
                    n = args.overhead_cases
                    print(f"{n} cases of 0.1 s (the controller's set-up is most of a case), 2 workers: "
                          f"pool {1e3 * tp / n:.0f} ms per case, Ray {1e3 * tr / n:.0f} ms per case; added "
                          f"by the engine per case: pool {1e3 * dispatch_s(root / 'tiny-pool', tp, 2):.0f} ms, "
                          f"Ray {1e3 * dispatch_s(root / 'tiny-ray', tr, 2):.0f} ms")  # fmt: skip
                same = steady_rows(root / "ray") == steady_rows(root / "w2")
                print(f"ray local (2 CPUs), {args.cases} cases: {wr:.1f} s ({per_minute(args.cases, wr):.1f} "
                      f"cases/min), ray.init {init:.1f} s; added by the engine per case: Ray "
                      f"{dispatch_s(root / 'ray', wr, 2):.2f} s, pool {dispatch_s(root / 'w2', w2, 2):.2f} s "
                      f"(worker time less the case's own); table equals the pool's "
                      f"(timing columns aside): {same}; ok {ok_ray}")  # fmt: skip
        if args.memory_cases:
            for n in args.memory_cases:
                tiny = campaign_file(root, f"mem{n}", 0.1, n, "sim")
                tracemalloc.start()
                fly(tiny, root / f"mem{n}", workers=2)
                _, peak = tracemalloc.get_traced_memory()
                tracemalloc.stop()
                print(f"driver memory, {n} cases of 0.1 s: peak traced {peak / 1e6:.2f} MB "
                      f"({peak / n / 1e3:.1f} kB per case)")  # fmt: skip
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
