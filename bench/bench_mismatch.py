"""The model-mismatch grid: helix-sih flown on vehicles unlike the controller's sih-quadx
file, each mismatch alone, lockstep on the bundled SITL (deterministic: the figures are
the same on any machine; only the wall time is not).

Cases: the vehicle's mass x0.5 / x0.75 / x1.25 / x1.5 (hover thrust 0.245-0.736 of its
maximum on sih-quadx's rotors) and the 3 kg ArduPilot-like quad (``ardupilot-quad``,
hover 0.365); inertia x0.5 / x2; the inner loop x0.5 / x2 against the controller's model
(the controller's time constants set to x2 / x0.5 of the vehicle's); the motor time
constant x0.5 / x3; and the matched vehicle. Each in attitude and rates setpoints, and
with the PX4-style baseline (``--controller px4-position``) beside it.

Prints one row per flight (whole-run and after-10-s 3D RMSE against the truth, maximum
error, exit code, the hover thrust estimate 10 s into offboard against the vehicle's), then
the grid's table (FL-MPC attitude and rates, the baseline beside them, the hover estimate's
error at 10 s, whether the FL-MPC is at least as good), the worst and median per mode, the
matched case against its target and the 3 kg ArduPilot-like quad's headline figures.

    python bench/bench_mismatch.py                 # the whole grid, 100 s flights
    python bench/bench_mismatch.py --duration 40 --workers 2 --cases mass-1.5 ardupilot-quad
    python bench/bench_mismatch.py --cases motor-3 motor-3.5 motor-4 motor-6 --no-baseline
                                                   # the motor lag's margin
    python bench/bench_mismatch.py --estimate-from file   # the estimate started from the file
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mission.airframes import load_airframe, write_vehicle_airframe
from mission.config import MISSIONS_DIR, load_mission
from mission.sitl_run import run_with_sitl

MISSION = "helix-sih"
# beyond the grid: how slow a motor the law stands (python bench/bench_mismatch.py --cases
# motor-3.5 motor-4 motor-6)
MARGIN_MOTOR_FACTORS = (3.5, 4.0, 6.0)
MARGIN_CASES = {f"motor-{factor:g}" for factor in MARGIN_MOTOR_FACTORS}
INNER = load_mission(MISSION).inner_loop
CASES: dict[str, dict[str, Any]] = {
    "matched": {},
    "mass-0.5": {"vehicle_mismatch": {"mass_scale": 0.5}},
    "mass-0.75": {"vehicle_mismatch": {"mass_scale": 0.75}},
    "mass-1.25": {"vehicle_mismatch": {"mass_scale": 1.25}},
    "mass-1.5": {"vehicle_mismatch": {"mass_scale": 1.5}},
    "ardupilot-quad": {"vehicle_airframe": "ardupilot-quad"},
    "inertia-0.5": {"vehicle_mismatch": {"inertia_scale": 0.5}},
    "inertia-2": {"vehicle_mismatch": {"inertia_scale": 2.0}},
    # the vehicle's loop x0.5 (x2) against the controller's model: the model x2 (x0.5)
    **{
        f"inner-loop-{vehicle:g}": {
            "inner_loop": {
                "attitude_time_constant_s": INNER.attitude_time_constant_s / vehicle,
                "rate_time_constant_s": INNER.rate_time_constant_s / vehicle,
            }
        }
        for vehicle in (0.5, 2.0)
    },
    **{
        f"motor-{factor:g}": {"vehicle_mismatch": {"motor_time_constant_scale": factor}}
        for factor in (0.5, 3.0, *MARGIN_MOTOR_FACTORS)
    },
}
GRID = [case for case in CASES if case not in MARGIN_CASES]  # the issue's grid
HEADLINE = "ardupilot-quad"  # whole run <= 0.10 m, after 10 s <= 0.02 m, exit 0
MATCHED_TARGET_M = 0.0007  # the matched case's whole-run figure before the grid's fixes
MODES = ("attitude", "rates", "torque")
BASELINE = ("px4-position", "attitude")  # the vehicle's own cascade: the mode is not the law's


def _mission_file(case: str, estimate_from: str, folder: Path) -> Path:
    document = yaml.safe_load((MISSIONS_DIR / f"{MISSION}.yaml").read_text())
    document["name"] = f"{MISSION}-{case}"
    document.update(CASES[case])
    if estimate_from != "vehicle":
        document["controller"] = {"hover_thrust": {"estimate_from": estimate_from}}
    path = folder / f"{case}.yaml"
    path.write_text(yaml.safe_dump(document))
    return path


def _vehicle_hover(mission_file: Path, folder: Path) -> float:
    vehicle = write_vehicle_airframe(load_mission(mission_file), folder)
    return load_airframe(vehicle).hover_thrust_normalized


def fly(job: tuple[str, str, str, float, str, str]) -> dict[str, Any]:
    case, controller, mode, duration, estimate_from, root = job
    folder = Path(root) / f"{case}-{controller}-{mode}"
    folder.mkdir(parents=True, exist_ok=True)
    mission = _mission_file(case, estimate_from, folder)
    code, summary = run_with_sitl(
        str(mission),
        folder / "run",
        setpoint_mode=mode,
        duration_s=duration,
        controller=controller,
        land_at_end=False,
    )
    hover = summary.get("hover_thrust") or {}
    truth = _vehicle_hover(mission, folder)
    at_10 = hover.get("estimated_at_10s")
    return {
        "case": case,
        "controller": controller,
        "mode": mode,
        "exit": int(code),
        "rmse": summary.get("rmse_m", {}).get("3d"),
        "after10": summary.get("rmse_after_10s_m", {}).get("3d"),
        "max": summary.get("max_error_m"),
        "hover_error": None if at_10 is None or controller != "flmpc" else at_10 / truth - 1.0,
        "wall_s": summary.get("wall_s"),
    }


def _fmt(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--duration", type=float, default=100.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--cases", nargs="*", choices=list(CASES), default=GRID)
    parser.add_argument("--estimate-from", choices=("vehicle", "file"), default="vehicle")
    parser.add_argument("--no-baseline", action="store_true")
    parser.add_argument(
        "--modes", nargs="*", choices=MODES, default=["attitude", "rates"],
        help="the FL-MPC's setpoint modes (torque: the bundled SITL's actuator setpoints)",
    )  # fmt: skip
    args = parser.parse_args()
    flights = [("flmpc", mode) for mode in args.modes]
    if not args.no_baseline:
        flights.append(BASELINE)
    with tempfile.TemporaryDirectory() as root:
        jobs = [
            (c, ctl, m, args.duration, args.estimate_from, root)
            for c in args.cases
            for ctl, m in flights
        ]
        with ProcessPoolExecutor(args.workers) as pool:
            rows = list(pool.map(fly, jobs))
    print(
        f"{MISSION}, {args.duration:g} s, lockstep, estimate from {args.estimate_from}; 3D RMSE against the truth"
    )
    print(
        f"{'case':16} {'controller':13} {'mode':9} {'exit':>4} {'rmse m':>9} {'after10':>9} {'max m':>8} {'hover@10s':>9}"
    )
    for r in rows:
        hover = "-" if r["hover_error"] is None else f"{100 * r['hover_error']:+.2f}%"
        print(f"{r['case']:16} {r['controller']:13} {r['mode']:9} {r['exit']:>4} {_fmt(r['rmse'], '9.4f')} "
              f"{_fmt(r['after10'], '9.4f')} {_fmt(r['max'], '8.3f')} {hover:>9}")  # fmt: skip
    _print_grid(rows, args.cases, args.modes)
    return 0


def _find(
    rows: list[dict[str, Any]], case: str, controller: str, mode: str
) -> dict[str, Any] | None:
    return next(
        (r for r in rows if (r["case"], r["controller"], r["mode"]) == (case, controller, mode)),
        None,
    )


def _judged(row: dict[str, Any] | None) -> str:
    if row is None:
        return "-"
    failed = "" if row["exit"] == 0 else f" exit {row['exit']}"
    return f"{_fmt(row['rmse'], '.4f')}{failed}"


def _print_grid(rows: list[dict[str, Any]], cases: list[str], modes: list[str]) -> None:
    """The table of docs/results.md: one row per case, the baseline beside the FL-MPC, the
    hover estimate's error 10 s into offboard; then the issue's figures."""
    print()
    print(
        f"{'case':16} "
        + " ".join(f"{m:>14}" for m in modes)
        + f" {'baseline':>14} {'hover@10s':>9}  FL-MPC <= baseline"
    )
    for case in cases:
        own = [_find(rows, case, "flmpc", m) for m in modes]
        base = _find(rows, case, *BASELINE)
        hover = max(
            (abs(r["hover_error"]) for r in own if r and r["hover_error"] is not None), default=None
        )
        better = (
            "-"
            if base is None or base["rmse"] is None
            else ", ".join(
                f"{m} {'yes' if r and r['exit'] == 0 and r['rmse'] is not None and r['rmse'] <= base['rmse'] else 'NO'}"
                for m, r in zip(modes, own, strict=True)
            )
        )
        print(
            f"{case:16} " + " ".join(f"{_judged(r):>14}" for r in own) + f" {_judged(base):>14} "
            f"{_fmt(None if hover is None else 100 * hover, '8.2f')}%  {better}"
        )
    for mode in modes:
        own = [
            r
            for r in rows
            if r["controller"] == "flmpc" and r["mode"] == mode and r["case"] in GRID
        ]
        figures = [r["rmse"] for r in own if r["rmse"] is not None]
        failed = [r["case"] for r in own if r["exit"] != 0]
        hover = max(
            (abs(r["hover_error"]) for r in own if r["hover_error"] is not None), default=None
        )
        if figures:
            print(
                f"FL-MPC {mode}, grid: worst {max(figures):.4f} m (<= 0.15), median "
                f"{statistics.median(figures):.4f} m (<= 0.05), non-zero exits {failed or 'none'}, "
                f"worst hover estimate at 10 s {_fmt(None if hover is None else 100 * hover, '.2f')} % (<= 3)"
            )
        matched = _find(rows, "matched", "flmpc", mode)
        if matched:
            print(
                f"  matched, {mode}: {_judged(matched)} m whole run (target <= {MATCHED_TARGET_M} m), "
                f"after 10 s {_fmt(matched['after10'], '.4f')} m"
            )
        head = _find(rows, HEADLINE, "flmpc", mode)
        if head:
            print(
                f"  {HEADLINE} headline, {mode}: exit {head['exit']}, whole run {_fmt(head['rmse'], '.4f')} m "
                f"(<= 0.10), after 10 s {_fmt(head['after10'], '.4f')} m (<= 0.02)"
            )
    margin = [c for c in cases if c in MARGIN_CASES or c.startswith("motor-")]
    for mode in modes:
        survived = [
            c
            for c in margin
            if (r := _find(rows, c, "flmpc", mode))
            and r["exit"] == 0
            and r["rmse"] is not None
            and r["rmse"] <= 0.15
        ]
        if survived:
            print(f"  motor lag, {mode}: flies (exit 0, <= 0.15 m) {', '.join(survived)}")


if __name__ == "__main__":
    raise SystemExit(main())
