"""Run directories: time series (CSV), ``summary.json`` and, with the plot extra, the
paper's figures (per-axis position against reference, 3D path, disturbance estimate).

``SeriesWriter`` writes the series and draws the figures in a child process
(``python -m mission.runs RUN_DIR``) while the caller goes on: ``flmpc run`` starts it
when the flight ends, so the figures are drawn on the idle core while the vehicle lands.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
SERIES_FILE = "timeseries.csv"
SUMMARY_FILE = "summary.json"
HANDOVER_FILE = ".series.npz"  # the series handed to the child, removed by it
WRITER_TIMEOUT_S = 120.0


def _columns(series: dict[str, Array]) -> tuple[list[str], Array]:
    names: list[str] = []
    blocks: list[Array] = []
    for name, values in series.items():
        block = values.reshape(values.shape[0], -1).astype(float)
        if block.shape[1] == 1:
            names.append(name)
        else:
            names.extend(f"{name}[{i}]" for i in range(block.shape[1]))
        blocks.append(block)
    return names, np.hstack(blocks)


def write_series(run_dir: Path, series: dict[str, Array]) -> list[Path]:
    """``timeseries.csv`` and the figures; returns the files written."""
    run_dir.mkdir(parents=True, exist_ok=True)
    series_path = run_dir / SERIES_FILE
    with series_path.open("w", newline="", encoding="utf-8") as handle:
        write_series_rows(handle, series, header=True)
    return [series_path, *draw_figures(run_dir, series)]


def write_series_rows(handle: Any, series: dict[str, Array], *, header: bool) -> None:
    """The rows of ``series`` as CSV on an open text file, after the header if asked."""
    names, table = _columns(series)
    writer = csv.writer(handle)
    if header:
        writer.writerow(names)
    writer.writerows([f"{v:.9g}" for v in row] for row in table)


def summary_json(summary: dict[str, Any]) -> str:
    """A summary as strict JSON: a figure that does not exist (NaN: a flight that ended
    before 10 s has no after-10-s error) is ``null``, never the ``NaN`` JSON has no word for."""
    return json.dumps(_finite_or_null(summary), indent=2, default=_json_default, allow_nan=False)


def _finite_or_null(value: Any) -> Any:
    if isinstance(value, dict):
        return {key: _finite_or_null(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_finite_or_null(item) for item in value]
    if isinstance(value, np.ndarray):
        return _finite_or_null(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_summary(run_dir: Path, summary: dict[str, Any]) -> Path:
    """``summary.json``, replaced at once (a reader, or a process killed meanwhile, finds
    the old or the new file, never half of one)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    summary_path = run_dir / SUMMARY_FILE
    part = summary_path.with_name(summary_path.name + ".part")
    part.write_text(summary_json(summary) + "\n", encoding="utf-8")
    os.replace(part, summary_path)
    return summary_path


def write_run(run_dir: Path, series: dict[str, Array], summary: dict[str, Any]) -> list[Path]:
    """Write a run; returns the files written (figures only where matplotlib is present)."""
    return [*write_series(run_dir, series), write_summary(run_dir, summary)]


def figures_installed() -> bool:
    """Whether the plot extra is there to draw figures with (looked up, not imported)."""
    return importlib.util.find_spec("matplotlib") is not None


class SeriesWriter:
    """``write_series`` in a child process, started now; ``finish`` waits for it. If the
    child cannot start or fails, ``finish`` writes the series here instead: the run
    directory is complete either way. Without the plot extra there are no figures to
    draw meanwhile, and ``finish`` writes the series here (a child's start-up would cost
    more CPU than the file)."""

    def __init__(self, run_dir: Path, series: dict[str, Array]) -> None:
        self.run_dir = run_dir
        self.series = series
        self._child: subprocess.Popen[bytes] | None = None
        if not figures_installed():
            return
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
            np.savez(run_dir / HANDOVER_FILE, **series)  # type: ignore[arg-type]
            # its own session: a terminal's Ctrl-C (the landing goes on) does not kill it
            self._child = subprocess.Popen(
                [sys.executable, "-m", "mission.runs", str(run_dir)],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                start_new_session=True,
            )  # fmt: skip
        except OSError:
            self._child = None

    def finish(self) -> None:
        child, self._child = self._child, None
        ok = False
        if child is not None:
            try:
                _, err = child.communicate(timeout=WRITER_TIMEOUT_S)
                ok = child.returncode == 0
                if not ok and err:
                    print(
                        f"flmpc: series writer: {err.decode(errors='replace').strip()}",
                        file=sys.stderr,
                    )
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()
        (self.run_dir / HANDOVER_FILE).unlink(missing_ok=True)
        if not ok:
            write_series(self.run_dir, self.series)


def _write_handed_over(run_dir: Path) -> int:
    handover = run_dir / HANDOVER_FILE
    with np.load(handover) as data:
        series = {name: data[name] for name in data.files}
    write_series(run_dir, series)
    handover.unlink(missing_ok=True)
    return 0


def _json_default(value: Any) -> Any:
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def read_run(run_dir: Path) -> tuple[dict[str, Array], dict[str, Any]]:
    """The series and summary of a run directory; a missing or broken one raises ValueError."""
    return read_series(run_dir), read_summary(run_dir)


def read_summary(run_dir: Path) -> dict[str, Any]:
    """``summary.json`` of a run directory; ValueError if missing or broken."""
    try:
        summary = json.loads((run_dir / SUMMARY_FILE).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{run_dir}: not a readable run directory ({exc})") from exc
    if not isinstance(summary, dict):
        raise ValueError(f"{run_dir}: {SUMMARY_FILE} is not an object")
    return summary


def read_series(run_dir: Path) -> dict[str, Array]:
    """``timeseries.csv`` of a run directory as columns (``name[i]`` columns joined into
    one (N, k) array); ValueError if missing, empty or not numbers."""
    try:
        with (run_dir / SERIES_FILE).open(newline="", encoding="utf-8") as handle:
            rows = list(csv.reader(handle))
    except OSError as exc:
        raise ValueError(f"{run_dir}: not a readable run directory ({exc})") from exc
    if not rows:
        raise ValueError(f"{run_dir}: {SERIES_FILE} is empty")
    header, body = rows[0], np.array(rows[1:], dtype=float).reshape(len(rows) - 1, len(rows[0]))
    series: dict[str, Array] = {}
    for index, name in enumerate(header):
        base = name.split("[", 1)[0]
        series.setdefault(base, np.empty((body.shape[0], 0)))
        series[base] = np.hstack([series[base], body[:, index : index + 1]])
    return {k: (v[:, 0] if v.shape[1] == 1 else v) for k, v in series.items()}


def draw_figures(run_dir: Path, series: dict[str, Array]) -> list[Path]:
    """The paper's figures as PNG (each axis and the 3-D path against the reference, the
    disturbance estimate where there is one); nothing (an empty list) without matplotlib.
    ``flmpc report`` draws these and the rest (``mission.report``)."""
    from mission import report

    run = report.Run(run_dir.name, series, {}, series.get("wind_m_s2"), None)
    try:
        return report.draw_report(run_dir, run, files=report.PAPER_FIGURES)[0]
    except report.PlotExtraMissing:
        return []


if __name__ == "__main__":
    from mission.scheduling import normal_priority

    normal_priority()  # the figures are not the control loop
    sys.exit(_write_handed_over(Path(sys.argv[1])))
