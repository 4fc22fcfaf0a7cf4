"""Cost of the SITL vehicle core per inner-loop tick: ``Vehicle.step`` with no MAVLink.

Two flights on ``--airframe`` (default ``paper``), physics 1 kHz, inner loop 250 Hz,
``Vehicle.step(0.01)`` called ``--duration / 0.01`` times (2 or 3 inner-loop ticks per
call, an outer-loop update every 5 ticks):

- ``offboard-attitude``: armed in OFFBOARD, a SET_ATTITUDE_TARGET before every call
  (hover thrust, a slow +-5 deg roll/pitch sweep and a yaw-rate feed-forward);
- ``loiter``: AUTO.LOITER position hold at 3 m after an automatic takeoff.

The set-up (boot, arming, takeoff) is not timed. Every ``step`` call is timed; the
per-tick figure is the call's time over its tick count. Printed per mode: the median
and p99 per tick over all calls of ``--repeats`` runs (each on a fresh vehicle), the
median run's total, and the speed-up over the baseline below.

Baseline (what the speed-up is relative to; ``paper``, default rates): the code before
the vehicle-core optimisation that moved the control loop to plain floats, measured with
this script on the same machine (2 cores, Python 3.11, numpy 2.4, ``--repeats 10
--duration 10``; ``wall``: median of three runs). The machine was shared with other jobs:
medians were steady (+-5 %), p99 was not.

    wall  offboard-attitude  median 0.204 ms/tick  p99 0.395 ms/tick
          loiter             median 0.267 ms/tick  p99 0.508 ms/tick
    cpu   offboard-attitude  median 0.216 ms/tick  p99 0.368 ms/tick
          loiter             median 0.272 ms/tick  p99 0.573 ms/tick

After it, measured the same way: wall median 0.062 / 0.073 ms/tick (3.3x / 3.7x), p99
0.10 / 0.15 ms/tick.

    python bench/bench_vehicle_core.py [--repeats 5] [--duration 10] [--airframe paper]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from mission.airframes import load_airframe  # noqa: E402
from sitl_plant.modes import MainMode, ModeFlag, NavState  # noqa: E402
from sitl_plant.quat import quat_from_euler_zyx  # noqa: E402
from sitl_plant.vehicle import Vehicle  # noqa: E402

# (median, p99) ms per inner-loop tick before the optimisation, per clock (see the docstring)
BASELINE_MS = {
    "wall": {"offboard-attitude": (0.204, 0.395), "loiter": (0.267, 0.508)},
    "cpu": {"offboard-attitude": (0.216, 0.368), "loiter": (0.272, 0.573)},
}
PERIOD_S = 0.01
CUSTOM = int(ModeFlag.CUSTOM_MODE_ENABLED)


def _attitude_setpoint(vehicle: Vehicle, t_s: float, hover: float) -> None:
    tilt = math.radians(5.0)
    q = quat_from_euler_zyx(tilt * math.sin(1.3 * t_s), tilt * math.cos(0.9 * t_s), 0.0)
    vehicle.set_attitude_target(q, (math.nan, math.nan, 0.1), hover)


def _offboard_vehicle(airframe_name: str) -> tuple[Vehicle, Callable[[float], None]]:
    airframe = load_airframe(airframe_name)
    vehicle = Vehicle(airframe)
    hover = airframe.hover_thrust_normalized
    vehicle.run_until(2.1)
    if not vehicle.command_arm(True).accepted:
        raise RuntimeError("arming refused")
    nan3 = (math.nan, math.nan, math.nan)
    for _ in range(20):
        vehicle.set_attitude_target((1.0, 0.0, 0.0, 0.0), nan3, 1.2 * hover)
        vehicle.step(PERIOD_S)
    if not vehicle.command_set_mode(CUSTOM, MainMode.OFFBOARD, 0).accepted:
        raise RuntimeError("OFFBOARD refused")
    while vehicle.t_s < 5.0:  # climb away from the ground
        vehicle.set_attitude_target((1.0, 0.0, 0.0, 0.0), nan3, 1.2 * hover)
        vehicle.step(PERIOD_S)
    return vehicle, lambda t: _attitude_setpoint(vehicle, t, hover)


def _loiter_vehicle(airframe_name: str) -> tuple[Vehicle, Callable[[float], None]]:
    vehicle = Vehicle(load_airframe(airframe_name))
    vehicle.run_until(2.1)
    if not vehicle.command_arm(True).accepted:
        raise RuntimeError("arming refused")
    if not vehicle.command_takeoff(vehicle.origin.alt_m + 3.0).accepted:
        raise RuntimeError("takeoff refused")
    while vehicle.status.nav_state is not NavState.AUTO_LOITER:
        vehicle.step(0.02)
        if vehicle.t_s > 30.0:
            raise RuntimeError("takeoff did not finish")
    vehicle.step(1.0)
    return vehicle, lambda t: None


MODES: dict[str, Callable[[str], tuple[Vehicle, Callable[[float], None]]]] = {
    "offboard-attitude": _offboard_vehicle,
    "loiter": _loiter_vehicle,
}


CLOCKS: dict[str, Callable[[], float]] = {"wall": time.perf_counter, "cpu": time.thread_time}


def run_once(
    mode: str, airframe: str, duration_s: float, clock: Callable[[], float] = time.perf_counter
) -> tuple[list[float], float]:
    """(seconds per tick of every step call, total seconds) of one timed flight."""
    vehicle, before_step = MODES[mode](airframe)
    per_tick: list[float] = []
    t0 = vehicle.t_s
    total = 0.0
    for k in range(round(duration_s / PERIOD_S)):
        before_step(t0 + k * PERIOD_S)
        t_before = vehicle.t_s
        start = clock()
        vehicle.step(PERIOD_S)
        elapsed = clock() - start
        total += elapsed
        # 10 ms at 250 Hz is 2.5 ticks: the calls alternate between 2 and 3
        ticks = round((vehicle.t_s - t_before) * vehicle.control_rate_hz)
        per_tick.append(elapsed / ticks)
    if mode == "offboard-attitude" and vehicle.status.nav_state is not NavState.OFFBOARD:
        raise RuntimeError(f"left OFFBOARD: {vehicle.status.mode}")
    if mode == "loiter" and vehicle.status.nav_state is not NavState.AUTO_LOITER:
        raise RuntimeError(f"left AUTO.LOITER: {vehicle.status.mode}")
    return per_tick, total


def _percentile(sorted_values: list[float], fraction: float) -> float:
    index = min(len(sorted_values) - 1, max(0, math.ceil(fraction * len(sorted_values)) - 1))
    return sorted_values[index]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run")
    p.add_argument("--airframe", default="paper")
    p.add_argument("--mode", choices=[*MODES, "all"], default="all")
    p.add_argument(
        "--clock",
        choices=CLOCKS,
        default="wall",
        help="wall: perf_counter; cpu: this thread's CPU time (steadier on a loaded machine)",
    )
    args = p.parse_args()
    if args.repeats < 1:
        p.error("--repeats must be >= 1")

    modes = list(MODES) if args.mode == "all" else [args.mode]
    for mode in modes:
        samples: list[float] = []
        totals: list[float] = []
        for _ in range(args.repeats):
            per_tick, total = run_once(mode, args.airframe, args.duration, CLOCKS[args.clock])
            samples += per_tick
            totals.append(total)
        samples.sort()
        median_ms = 1e3 * statistics.median(samples)
        p99_ms = 1e3 * _percentile(samples, 0.99)
        base_median, base_p99 = BASELINE_MS[args.clock][mode]
        print(
            f"{mode:18s} median {median_ms:.4f} ms/tick  p99 {p99_ms:.4f} ms/tick  "
            f"run {statistics.median(totals):.3f} s per {args.duration:g} s simulated  "
            f"speed-up {base_median / median_ms:.2f}x (p99 {base_p99 / p99_ms:.2f}x)",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
