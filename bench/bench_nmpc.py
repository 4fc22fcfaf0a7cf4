"""The FL-MPC against the nonlinear MPC (RTI and IPOPT) and the PX4-style baseline, on the
same missions and through the same loop: in process (``flmpc sim``), in lockstep on the
bundled SITL (``flmpc run``), and in real time at 100 Hz and 50 Hz (``flmpc run
--realtime``) for the deadline misses.

    python bench/bench_nmpc.py [--missions no1,no2,no3,no4,helix-sih,figure-eight]
        [--duration S] [--settings process,lockstep] [--realtime-missions helix-sih]
        [--realtime-duration S] [--rates 100,50]

Step cost: every control step of the law (``update``: observer, reference, solve, output)
timed in the flight itself, wall clock and this thread's CPU time (the CPU time does not
count the time the process waited for a CPU on a loaded machine), median and p99, and
each as a ratio to the FL-MPC's in the same setting and mission. The baseline has no law
of ours (the autopilot's position loop flies it): no step cost, and it flies over
MAVLink only. RMSE is the 3D whole-run and after-10-s figure of the summary (true state;
truth log over MAVLink). Needs the nmpc extra (``pip install -e '.[nmpc]'``).
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from mission.config import load_mission, mission_path
from mission.offboard_run import run_with_sitl
from mission.sim import run_sim
from offboard.controller import ObservedLaw

LAWS = ("flmpc", "nmpc-rti", "nmpc-ipopt")
BASELINE = "px4-position"


class StepTimer:
    """Times every ``ObservedLaw.update`` while it is installed (wall and thread CPU, s)."""

    def __init__(self) -> None:
        self.wall: list[float] = []
        self.cpu: list[float] = []

    def __enter__(self) -> StepTimer:
        original = ObservedLaw.update
        self._original = original
        timer = self

        def timed(law: ObservedLaw, state: Any, measured: Any = None) -> Any:
            wall, cpu = time.perf_counter(), time.thread_time()
            out = original(law, state, measured)
            timer.cpu.append(time.thread_time() - cpu)
            timer.wall.append(time.perf_counter() - wall)
            return out

        ObservedLaw.update = timed  # type: ignore[method-assign]
        return self

    def __exit__(self, *exc: object) -> None:
        ObservedLaw.update = self._original  # type: ignore[method-assign]

    def figures(self) -> dict[str, float]:
        if not self.wall:
            return {}
        wall, cpu = 1e3 * np.array(self.wall), 1e3 * np.array(self.cpu)
        return {"wall_median_ms": float(np.median(wall)), "wall_p99_ms": float(np.percentile(wall, 99)),
                "cpu_median_ms": float(np.median(cpu)), "cpu_p99_ms": float(np.percentile(cpu, 99))}  # fmt: skip


def mission_file(name: str, folder: Path, controller: str, rate_hz: float | None) -> Path:
    """The mission with the NMPC's solver (and a control rate) set in its controller keys."""
    document = yaml.safe_load(mission_path(name).read_text(encoding="utf-8"))
    section = document.setdefault("controller", {})
    if controller.startswith("nmpc-"):
        section.setdefault("nmpc", {})["solver"] = controller.removeprefix("nmpc-")
    if rate_hz is not None:
        section["rate_hz"] = rate_hz
    path = folder / f"{name}-{controller}-{rate_hz or 'default'}.yaml"
    path.write_text(yaml.safe_dump(document), encoding="utf-8")
    return path


def fly(mission: str, controller: str, setting: str, duration: float | None, rate_hz: float | None = None) -> dict[str, Any]:  # fmt: skip
    """One flight; the summary with the step timer's figures under ``step``."""
    with tempfile.TemporaryDirectory() as tmp:
        path = mission_file(mission, Path(tmp), controller, rate_hz)
        law = "nmpc" if controller.startswith("nmpc-") else controller
        with StepTimer() as timer:
            if setting == "process":
                summary = run_sim(load_mission(path), duration_s=duration, controller=law).summary
            else:
                code, summary = run_with_sitl(str(path), Path(tmp) / "run", duration_s=duration,
                                              lockstep=setting == "lockstep", controller=law)  # fmt: skip
                summary["exit_code"] = int(code)
        summary["step"] = timer.figures()
    return summary


def _cell(value: float | None, digits: str = ".4f") -> str:
    return "-" if value is None or not math.isfinite(value) else format(value, digits)


def _faults(summary: dict[str, Any]) -> str:
    counted = {k: v for k, v in summary.get("faults", {}).items() if v}
    return ", ".join(f"{k} {v}" for k, v in counted.items()) or "0"


def tracking_table(missions: list[str], settings: list[str], duration: float | None,
                   say: Callable[[str], None]) -> list[dict[str, Any]]:  # fmt: skip
    rows = []
    for mission in missions:
        for setting in settings:
            controllers = [*LAWS, BASELINE] if setting != "process" else list(LAWS)
            flights = {c: fly(mission, c, setting, duration) for c in controllers}
            base = flights["flmpc"]["step"]
            for controller, s in flights.items():
                step = s["step"]
                after = s.get("rmse_after_10s_m", {}) or {}
                row = {
                    "mission": mission, "setting": setting, "controller": controller,
                    "rmse": s.get("rmse_m", {}).get("3d"), "rmse_after_10s": after.get("3d"),
                    **step,
                    "median_ratio": step["cpu_median_ms"] / base["cpu_median_ms"] if step else None,
                    "p99_ratio": step["cpu_p99_ms"] / base["cpu_p99_ms"] if step else None,
                    "faults": _faults(s),
                }  # fmt: skip
                rows.append(row)
                say(f"| {mission} | {setting} | {controller} | {_cell(row['rmse'])} | "
                    f"{_cell(row['rmse_after_10s'], '.5f')} | {_cell(step.get('wall_median_ms'), '.3f')} / "
                    f"{_cell(step.get('wall_p99_ms'), '.3f')} | {_cell(step.get('cpu_median_ms'), '.3f')} / "
                    f"{_cell(step.get('cpu_p99_ms'), '.3f')} | {_cell(row['median_ratio'], '.1f')}x / "
                    f"{_cell(row['p99_ratio'], '.1f')}x | {row['faults']} |")  # fmt: skip
    return rows


def realtime_table(missions: list[str], rates: list[float], duration: float | None,
                   say: Callable[[str], None]) -> None:  # fmt: skip
    for mission in missions:
        for rate in rates:
            for controller in (*LAWS, BASELINE):
                s = fly(mission, controller, "realtime", duration, rate)
                timing = s.get("timing", {})
                step = s["step"]
                say(f"| {mission} | {rate:g} Hz | {controller} | {timing.get('deadline_misses', '-')} of "
                    f"{timing.get('steps', '-')} ({100 * timing.get('deadline_miss_share', math.nan):.2f} %) | "
                    f"{_cell(s.get('rmse_m', {}).get('3d'))} | {_cell(step.get('wall_median_ms'), '.3f')} / "
                    f"{_cell(step.get('wall_p99_ms'), '.3f')} | {_faults(s)} | {s.get('exit_code')} |")  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--missions", default="no1,no2,no3,no4,helix-sih,figure-eight")
    parser.add_argument("--settings", default="process,lockstep")
    parser.add_argument(
        "--duration", type=float, default=None, metavar="S", help="default: the missions'"
    )
    parser.add_argument("--realtime-missions", default="helix-sih", help="'' for none")
    parser.add_argument("--realtime-duration", type=float, default=20.0, metavar="S")
    parser.add_argument("--rates", default="100,50")
    args = parser.parse_args()

    def say(line: str) -> None:
        print(line, flush=True)

    say("tracking (3D RMSE, m) and step cost (ms, wall and CPU: median / p99; ratio of the CPU "
        "figures to the FL-MPC's in the same mission and setting)")  # fmt: skip
    say("| mission | setting | controller | RMSE whole run | after 10 s | step wall | step CPU | "
        "CPU / FL-MPC | faults |")  # fmt: skip
    say("|---|---|---|---|---|---|---|---|---|")
    rows = tracking_table(args.missions.split(","), args.settings.split(","), args.duration, say)
    best: dict[str, float] = {}
    for row in rows:
        if row["controller"].startswith("nmpc") and row["median_ratio"] is not None:
            flmpc = next(r for r in rows if r["controller"] == "flmpc" and r["mission"] == row["mission"]
                         and r["setting"] == row["setting"])  # fmt: skip
            if (
                row["rmse"] is not None
                and flmpc["rmse"] is not None
                and row["rmse"] <= flmpc["rmse"]
            ):
                key = f"{row['mission']} {row['setting']}"
                best[key] = min(best.get(key, math.inf), row["median_ratio"])
    say("cost ratio of the cheapest NMPC variant at equal or better RMSE to the FL-MPC (CPU median): "
        + (", ".join(f"{k} {v:.1f}x" for k, v in best.items()) or "none at equal or better RMSE"))  # fmt: skip
    realtime = [m for m in args.realtime_missions.split(",") if m]
    if realtime:
        say("\nreal time on the bundled SITL (flmpc run --realtime): deadline misses, 3D RMSE (m), "
            "step wall time (ms, median / p99), faults (late solves: qp_time_budget), exit code")  # fmt: skip
        say("| mission | rate | controller | deadline misses | RMSE | step wall | faults | exit |")
        say("|---|---|---|---|---|---|---|---|")
        realtime_table(
            realtime, [float(r) for r in args.rates.split(",")], args.realtime_duration, say
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
