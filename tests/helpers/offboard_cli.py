"""``flmpc offboard`` in its own process, as a user deploys it, for the real-time flights
that go through ``flmpc relay``: the offboard loop in the test's interpreter shares its GIL
with the pytest-xdist worker's own threads (normal priority, preemptible on a loaded
machine while they hold it) and its collector with the worker's heap. CI saw such a
flight stall 1.04 s between the switch to OFFBOARD and the first step (the vehicle's
offboard-loss failsafe is 1 s; exit 6 one step in)."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from mission.config import MISSIONS_DIR
from mission.metrics import TrackingFigures, tracking_figures
from mission.report import truth_at_steps
from mission.runs import Array, read_series
from offboard.outcome import ExitCode
from sitl_plant.truth_log import read_truth_log

WALL_GUARD_S = 300.0  # a hung flight, not a bound on its speed


@dataclass(frozen=True)
class CliFlight:
    """What ``flmpc offboard --json --out DIR`` left: its exit code, the summary it printed
    and the run directory's time series (offboard time, from its first step)."""

    code: ExitCode
    summary: dict[str, Any]
    series: dict[str, Array]
    stderr: str

    @property
    def offboard_t0_s(self) -> float:
        """The vehicle time of the first step's sample."""
        return float(self.summary["timing"]["offboard_t0_s"])

    def truth_figures(self, truth_path: Path) -> TrackingFigures:
        """The tracking figures against the vehicle's TRUE position (its truth log,
        interpolated to the steps' sample times) instead of the estimate it sent."""
        t = self.series["t_s"]
        pos = truth_at_steps(read_truth_log(truth_path), self.offboard_t0_s, t, "pos_ned_m")
        return tracking_figures(t, pos, self.series["ref_pos_m"])


def mission_file(tmp_path: Path, name: str, overrides: dict[str, Any]) -> Path:
    """The bundled mission ``name`` with ``overrides`` (sections merged key by key) as a
    file of its own, for what a user would write in theirs."""
    mission = yaml.safe_load((MISSIONS_DIR / f"{name}.yaml").read_text(encoding="utf-8"))
    for section, keys in overrides.items():
        mission[section] = {**mission.get(section, {}), **keys}
    path = tmp_path / f"{name}-amended.yaml"
    path.write_text(yaml.safe_dump(mission), encoding="utf-8")
    return path


def fly_offboard_cli(mission: str | Path, port: int, out_dir: Path, *flags: str) -> CliFlight:
    """``flmpc offboard MISSION --connect udpin://127.0.0.1:PORT --realtime --json --out
    OUT_DIR FLAGS`` to its end; it inherits this thread's scheduling (the
    ``realtime_priority`` fixture's)."""
    done = subprocess.run(
        [sys.executable, "-m", "mission.cli", "offboard", str(mission), "--connect",
         f"udpin://127.0.0.1:{port}", "--realtime", "--json", "--out", str(out_dir), *flags],
        capture_output=True, text=True, timeout=WALL_GUARD_S, check=False,
    )  # fmt: skip
    try:
        summary = json.loads(done.stdout)
    except json.JSONDecodeError as exc:
        raise AssertionError(f"exit {done.returncode}, no JSON summary:\n{done.stderr}") from exc
    return CliFlight(ExitCode(done.returncode), summary, read_series(out_dir), done.stderr)
