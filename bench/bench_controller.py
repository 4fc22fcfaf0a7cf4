"""Controller step time and in-process real-time factor on the paper's helix (No.3).

Prints the distribution of one FL-MPC step (state in, thrust and torques out) over every
step of the 100 s helix at 100 Hz (10,001 steps), repeated, and the real-time factor of the
in-process simulation with 1 kHz physics. Baseline in the same run: the unconstrained
closed-form step (solver never called), as a ratio.

    python bench/bench_controller.py [--repeats 3] [--duration 100]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import numpy as np

from mission.config import load_mission
from mission.sim import run_sim

TARGET_MEDIAN_US = 150.0
TARGET_P99_US = 1000.0
TARGET_RTF = 20.0


def step_times_us(fast_path: bool, duration_s: float) -> tuple[np.ndarray, float]:
    """Per-step controller times (us) measured around ``controller.update`` in a full run."""
    import offboard.controller as controller_module

    mission = load_mission("no3")
    mission = dataclasses.replace(
        mission,
        controller=dataclasses.replace(
            mission.controller, mpc=dataclasses.replace(mission.controller.mpc, fast_path=fast_path)
        ),
    )
    original = controller_module.FLMPCController.update
    times: list[float] = []

    def timed(self, state):  # type: ignore[no-untyped-def]
        start = time.perf_counter()
        out = original(self, state)
        times.append(time.perf_counter() - start)
        return out

    controller_module.FLMPCController.update = timed  # type: ignore[method-assign]
    try:
        result = run_sim(mission, duration_s=duration_s)
    finally:
        controller_module.FLMPCController.update = original  # type: ignore[method-assign]
    return 1e6 * np.array(times), result.summary["real_time_factor"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--duration", type=float, default=100.0, metavar="S",
                        help="seconds of the helix flown per run (default 100: the whole mission)")  # fmt: skip
    args = parser.parse_args()
    medians, p99s, rtfs, solver_medians = [], [], [], []
    for _ in range(args.repeats):
        times, rtf = step_times_us(fast_path=True, duration_s=args.duration)
        medians.append(float(np.median(times)))
        p99s.append(float(np.percentile(times, 99)))
        rtfs.append(rtf)
        forced, _ = step_times_us(fast_path=False, duration_s=args.duration)
        solver_medians.append(float(np.median(forced)))
    median, p99, rtf = statistics.median(medians), statistics.median(p99s), statistics.median(rtfs)
    print(f"controller step, helix No.3, {len(times)} steps x {args.repeats} runs")
    print(
        f"  median {median:.1f} us (target <= {TARGET_MEDIAN_US:.0f}), p99 {p99:.1f} us (target <= {TARGET_P99_US:.0f})"
    )
    print(f"  per-run medians {[round(m, 1) for m in medians]}, p99s {[round(p, 1) for p in p99s]}")
    print(
        f"  with OSQP on every step (no fast path): median {statistics.median(solver_medians):.1f} us, "
        f"ratio {statistics.median(solver_medians) / median:.2f}x"
    )
    print(
        f"  reference: a CasADi RTI nonlinear MPC of the same vehicle takes ~1800 us median: ratio {1800.0 / median:.1f}x"
    )
    print(
        f"in-process simulation, 100 s helix, 1 kHz physics: real-time factor {rtf:.1f} (target >= {TARGET_RTF:.0f}), runs {[round(r, 1) for r in rtfs]}"
    )


if __name__ == "__main__":
    main()
