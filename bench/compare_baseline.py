"""The FL-MPC against the PX4-style baseline, as a user compares them: ``flmpc run
MISSION`` per setpoint mode and ``flmpc run MISSION --controller px4-position``, in
lockstep on the bundled SITL, judged on its truth log. Lockstep flights are
deterministic, so they run two at a time without changing a figure.

    python bench/compare_baseline.py [--missions no4,no4-hover] [--modes attitude,rates,torque] [--duration S]

Prints one table per mission: whole-run and after-10-s 3D RMSE of each flight and the
baseline's over each FL-MPC flight's (the issue asks for at least 3x whole-run on the
helix in No.4's wind).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

BASELINE = "px4-position"
REPO = Path(__file__).resolve().parents[1]


def fly(mission: str, mode: str | None, duration_s: float | None) -> dict[str, Any]:
    """One ``flmpc run``: mode None is the baseline."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [
            sys.executable,
            "-m",
            "mission.cli",
            "run",
            mission,
            "--json",
            "--no-land",  # the figures are the flight's: the landing adds only wall time
            "--out",
            str(Path(tmp) / "run"),
        ]
        cmd += ["--controller", BASELINE] if mode is None else ["--setpoint-mode", mode]
        if duration_s is not None:
            cmd += ["--duration", f"{duration_s:g}"]
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False, cwd=REPO)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd[2:])}: exit {proc.returncode}\n{proc.stderr}")
    return json.loads(proc.stdout)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--missions", default="no4,no4-hover")
    parser.add_argument("--modes", default="attitude,rates,torque")
    parser.add_argument("--duration", type=float, default=None, metavar="S")
    args = parser.parse_args()
    flights = [
        (m, mode) for m in args.missions.split(",") for mode in (*args.modes.split(","), None)
    ]
    with ThreadPoolExecutor(max_workers=2) as pool:
        summaries = list(pool.map(lambda f: fly(f[0], f[1], args.duration), flights))
    results = dict(zip(flights, summaries, strict=True))
    for mission in args.missions.split(","):
        base = results[(mission, None)]
        print(f"\n{mission}: whole-run and after-10-s 3D RMSE (m), truth log, lockstep")
        print("| flight | whole run | after 10 s | baseline / this, whole run | after 10 s |")
        print("|---|---|---|---|---|")
        for mode in (*args.modes.split(","), None):
            s = results[(mission, mode)]
            name = f"baseline ({BASELINE})" if mode is None else f"FL-MPC, {mode}"
            whole, after = s["rmse_m"]["3d"], s["rmse_after_10s_m"]["3d"]
            base_after = base["rmse_after_10s_m"]["3d"]
            # a flight shorter than 10 s has no after-10-s figure (null in summary.json)
            after_cells = (
                ("-", "-") if after is None else (f"{after:.5f}", f"{base_after / after:.2f}x")
            )
            print(f"| {name} | {whole:.4f} | {after_cells[0]} | {base['rmse_m']['3d'] / whole:.2f}x | "
                  f"{after_cells[1]} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
