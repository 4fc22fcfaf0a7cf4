"""The FL-MPC against the nonlinear MPC (RTI and IPOPT) and the PX4-style baseline, on the
same missions and through the same MAVLink loop: in lockstep on the bundled SITL
(``flmpc run``), in real time at 100 Hz and 50 Hz (``flmpc run --realtime``), and in
process (``flmpc sim``, no MAVLink) on request. One markdown table, a row per mission,
setting and controller, printed as each flight ends (docs/nmpc.md).

    python bench/bench_nmpc.py [--missions no1,no2,no3,no4,helix-sih,figure-eight]
        [--controllers flmpc,nmpc-rti,nmpc-rti-jit,nmpc-ipopt,px4-position]
        [--settings lockstep,realtime] [--rates 100,50] [--duration S]

Controllers: ``flmpc``; ``nmpc-rti`` (``controller.nmpc.solver: rti``, the QP solver
of the mission's file), ``nmpc-rti-<qp>`` for another (``osqp``, ``qrqp``, ``hpipm``),
a trailing ``-jit`` for ``controller.nmpc.jit``; ``nmpc-ipopt``; ``px4-position`` (the
autopilot's own position loop: no law of ours, so no step cost; over MAVLink only).

Step cost: every control step of the law (``update``: observer, reference, solve, output)
timed in the flight, by this thread's CPU time (what the step needs: it leaves out the
time the process waited for a CPU on a loaded machine) and by the wall clock, median and
p99; the ratio is of the CPU medians to the FL-MPC's in the same mission and setting.
Deadline misses: in lockstep and in process, the share of steps whose cost exceeded the
period of 100 Hz (10 ms) and of 50 Hz (20 ms), CPU / wall (the flight itself runs at the
mission's rate and waits for nobody); in real time, the loop's own count of the periods
it missed at the rate it flew (``timing.deadline_misses``, a share of all periods).
RMSE: the summary's 3D whole-run and after-10-s figures against the true state (the
SITL's truth log over MAVLink). Needs the nmpc extra (``pip install -e '.[nmpc]'``).
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from mission.config import load_mission, mission_path
from mission.sim import run_sim
from mission.sitl_run import run_with_sitl
from offboard.controller import ObservedLaw
from offboard.nmpc_params import NMPC_SOLVERS, QP_SOLVERS

MISSIONS = "no1,no2,no3,no4,helix-sih,figure-eight"
CONTROLLERS = "flmpc,nmpc-rti,nmpc-rti-jit,nmpc-ipopt,px4-position"
BASELINE = "px4-position"
SETTINGS = ("process", "lockstep", "realtime")
# an NMPC variant "at equal RMSE": within this share of the FL-MPC's figure
EQUAL_RMSE_SHARE = 0.01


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

    def figures(self, rates_hz: list[float]) -> dict[str, Any]:
        """Medians and p99 (ms); per rate, the shares of steps over its period (CPU, wall)."""
        if not self.wall:
            return {}
        wall, cpu = np.array(self.wall), np.array(self.cpu)
        over = {
            rate: (float(np.mean(cpu > 1 / rate)), float(np.mean(wall > 1 / rate)))
            for rate in rates_hz
        }
        return {"wall_median_ms": 1e3 * float(np.median(wall)), "wall_p99_ms": 1e3 * float(np.percentile(wall, 99)),
                "cpu_median_ms": 1e3 * float(np.median(cpu)), "cpu_p99_ms": 1e3 * float(np.percentile(cpu, 99)),
                "over_period": over, "steps": len(wall)}  # fmt: skip


@dataclass(frozen=True)
class Variant:
    """A controller of the table: the law flown and its keys in ``controller.nmpc``."""

    name: str
    law: str  # flmpc, nmpc or px4-position
    nmpc: dict[str, Any]

    @staticmethod
    def parse(name: str) -> Variant:
        if name in ("flmpc", BASELINE):
            return Variant(name, name, {})
        parts = name.split("-")
        keys: dict[str, Any] = {}
        if parts[-1] == "jit":
            keys["jit"] = True
            parts = parts[:-1]
        if parts[0] != "nmpc" or len(parts) not in (2, 3) or parts[1] not in NMPC_SOLVERS:
            raise SystemExit(f"bench_nmpc: unknown controller {name!r}")
        keys["solver"] = parts[1]
        if len(parts) == 3:
            if parts[1] != "rti" or parts[2] not in QP_SOLVERS:
                raise SystemExit(
                    f"bench_nmpc: unknown controller {name!r} (QP solvers: {', '.join(QP_SOLVERS)})"
                )
            keys["qp_solver"] = parts[2]
        return Variant(name, "nmpc", keys)


def mission_file(name: str, folder: Path, variant: Variant, rate_hz: float | None) -> Path:
    """The mission with the variant's NMPC keys (and a control rate) in its controller section."""
    document = yaml.safe_load(mission_path(name).read_text(encoding="utf-8"))
    section = document.setdefault("controller", {})
    section.setdefault("nmpc", {}).update(variant.nmpc)
    if rate_hz is not None:
        section["rate_hz"] = rate_hz
    path = folder / f"{name}-{variant.name}-{rate_hz or 'default'}.yaml"
    path.write_text(yaml.safe_dump(document), encoding="utf-8")
    return path


def fly(mission: str, variant: Variant, setting: str, duration: float | None, rate_hz: float | None,
        rates_hz: list[float]) -> dict[str, Any]:  # fmt: skip
    """One flight; its summary with the step timer's figures under ``step``."""
    with tempfile.TemporaryDirectory() as tmp:
        path = mission_file(mission, Path(tmp), variant, rate_hz)
        with StepTimer() as timer:
            if setting == "process":
                summary = run_sim(
                    load_mission(path), duration_s=duration, controller=variant.law
                ).summary
            else:
                code, summary = run_with_sitl(str(path), Path(tmp) / "run", duration_s=duration,
                                              lockstep=setting == "lockstep", controller=variant.law, land_at_end=False)  # fmt: skip
                summary["exit_code"] = int(code)
        summary["step"] = timer.figures(rates_hz)
    return summary


def _cell(value: float | None, digits: str = ".4f") -> str:
    return "-" if value is None or not math.isfinite(value) else format(value, digits)


def _faults(summary: dict[str, Any]) -> str:
    counted = {k: v for k, v in summary.get("faults", {}).items() if v}
    return ", ".join(f"{k} {v}" for k, v in counted.items()) or "0"


def _misses(summary: dict[str, Any], setting: str, rate: float, flown_hz: float | None) -> str:
    if setting == "realtime":
        if rate != flown_hz:
            return "-"
        timing = summary.get("timing", {})
        share = timing.get("deadline_miss_share")
        return "-" if share is None else f"{100 * share:.1f} %"
    over = summary["step"].get("over_period", {}).get(rate)
    return "-" if over is None else f"{100 * over[0]:.1f} / {100 * over[1]:.1f} %"


HEADER = (
    "| mission | setting | controller | RMSE whole run (m) | after 10 s (m) | step CPU (ms, median / p99) "
    "| step wall (ms, median / p99) | CPU / FL-MPC (median) | misses 100 Hz | misses 50 Hz | faults | exit |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|"
)


def row_line(row: dict[str, Any], rates: list[float]) -> str:
    s, step = row["summary"], row["summary"]["step"]
    misses = " | ".join(_misses(s, row["setting"], rate, row["rate_hz"]) for rate in rates)
    return (f"| {row['mission']} | {row['label']} | {row['controller']} | {_cell(row['rmse'])} | "
            f"{_cell(row['rmse_after_10s'], '.5f')} | {_cell(step.get('cpu_median_ms'), '.3f')} / "
            f"{_cell(step.get('cpu_p99_ms'), '.3f')} | {_cell(step.get('wall_median_ms'), '.3f')} / "
            f"{_cell(step.get('wall_p99_ms'), '.3f')} | {_cell(row['ratio'], '.1f')}x | {misses} | "
            f"{_faults(s)} | {s.get('exit_code', '-')} |")  # fmt: skip


def table(missions: list[str], variants: list[Variant], settings: list[str], rates: list[float],
          duration: float | None, say: Callable[[str], None]) -> list[dict[str, Any]]:  # fmt: skip
    """Every flight of the table, in order; each row printed as its flight ends."""
    rows = []
    for mission in missions:
        for setting in settings:
            flown_rates: list[float | None] = list(rates) if setting == "realtime" else [None]
            for rate_hz in flown_rates:
                label = setting if rate_hz is None else f"realtime {rate_hz:g} Hz"
                flmpc_cpu = None
                for variant in variants:
                    if setting == "process" and variant.law == BASELINE:
                        continue  # the baseline is the autopilot's loop: MAVLink only
                    s = fly(mission, variant, setting, duration, rate_hz, rates)
                    cpu = s["step"].get("cpu_median_ms")
                    if variant.name == "flmpc":
                        flmpc_cpu = cpu
                    after = s.get("rmse_after_10s_m") or {}
                    row = {"mission": mission, "setting": setting, "label": label, "rate_hz": rate_hz,
                           "controller": variant.name, "rmse": s.get("rmse_m", {}).get("3d"),
                           "rmse_after_10s": after.get("3d"), "cpu_median_ms": cpu,
                           "ratio": None if cpu is None or flmpc_cpu is None else cpu / flmpc_cpu,
                           "summary": s}  # fmt: skip
                    rows.append(row)
                    say(row_line(row, rates))
    return rows


def cost_ratios(rows: list[dict[str, Any]], key: str) -> list[str]:
    """Per mission and setting: the cheapest NMPC variant (CPU median) whose ``key`` RMSE
    is the FL-MPC's or better (within EQUAL_RMSE_SHARE), as a multiple of the FL-MPC's."""
    lines = []
    groups = list(dict.fromkeys((r["mission"], r["label"]) for r in rows))  # the table's order
    for mission, label in groups:
        group = [r for r in rows if (r["mission"], r["label"]) == (mission, label)]
        flmpc = next((r for r in group if r["controller"] == "flmpc"), None)
        nmpc = [r for r in group if r["controller"].startswith("nmpc") and r["ratio"] is not None]
        if flmpc is None or flmpc[key] is None or not math.isfinite(flmpc[key]) or not nmpc:
            continue  # e.g. no after-10-s figure in a shorter flight
        fit = [
            r for r in nmpc if r[key] is not None and r[key] <= (1 + EQUAL_RMSE_SHARE) * flmpc[key]
        ]
        cheapest = min(nmpc, key=lambda r: r["ratio"])
        if fit:
            best = min(fit, key=lambda r: r["ratio"])
            lines.append(f"{mission} {label}: {best['controller']} {best['ratio']:.1f}x "
                         f"(RMSE {best[key]:.5f} against {flmpc[key]:.5f} m)")  # fmt: skip
        else:
            lines.append(f"{mission} {label}: none at equal or better RMSE (cheapest NMPC "
                         f"{cheapest['controller']} {cheapest['ratio']:.1f}x, RMSE {_cell(cheapest[key], '.5f')} "
                         f"against {flmpc[key]:.5f} m)")  # fmt: skip
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--missions", default=MISSIONS)
    parser.add_argument("--controllers", default=CONTROLLERS, help=f"default {CONTROLLERS}")
    parser.add_argument(
        "--settings", default="lockstep,realtime", help="of process, lockstep, realtime"
    )
    parser.add_argument(
        "--rates", default="100,50", help="Hz: the real-time flights' and the misses' columns"
    )
    parser.add_argument(
        "--duration", type=float, default=None, metavar="S", help="default: the missions'"
    )
    args = parser.parse_args()
    variants = [Variant.parse(name) for name in args.controllers.split(",")]
    settings = args.settings.split(",")
    unknown = [s for s in settings if s not in SETTINGS]
    if unknown:
        raise SystemExit(f"bench_nmpc: unknown settings {unknown} (of {', '.join(SETTINGS)})")
    rates = [float(r) for r in args.rates.split(",")]

    def say(line: str) -> None:
        print(line, flush=True)

    say(f"flights of {args.duration or 'the missions'} s; misses: CPU / wall share of steps over the period "
        "(lockstep, process), the loop's missed periods (real time)")  # fmt: skip
    say(HEADER)
    rows = table(args.missions.split(","), variants, settings, rates, args.duration, say)
    for key, what in (("rmse", "whole-run"), ("rmse_after_10s", "after-10-s")):
        say(f"\ncost of the cheapest NMPC variant at equal or better {what} RMSE, as a multiple of the "
            "FL-MPC's step (CPU median):")  # fmt: skip
        for line in cost_ratios(rows, key) or [
            "no mission with both the FL-MPC and an NMPC variant"
        ]:
            say(f"- {line}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
