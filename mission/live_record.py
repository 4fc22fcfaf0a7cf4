"""The run directory kept current while the vehicle flies: ``timeseries.csv`` appended
and ``summary.json`` replaced (atomically) about once a second of wall time, so that a
process killed in flight (SIGKILL: no handler runs) leaves the flight so far. The
summary then says ``"partial": true`` with the phase, the steps and the tracking figures
so far; the run's end writes both files whole, without ``"partial"``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np

from mission.runs import SERIES_FILE, write_series_rows, write_summary
from offboard.flight_log import FlightLog

LIVE_PERIOD_S = 1.0


class LiveRecord:
    """``update()`` after each step (cheap unless a period has passed); ``close()`` when
    the flight's series is complete. ``base`` gives what every summary carries (the
    mission's keys, the autopilot); ``phase`` the process's phase now."""

    def __init__(
        self,
        run_dir: Path,
        log: FlightLog,
        base: Callable[[], dict[str, Any]],
        phase: Callable[[], str],
        *,
        clock: Callable[[], float] = time.monotonic,
        period_s: float = LIVE_PERIOD_S,
    ) -> None:
        self.run_dir = run_dir
        self.log = log
        self.base = base
        self.phase = phase
        self.clock = clock
        self.period_s = period_s
        self._due: float | None = clock() + period_s
        self._written = 0  # steps in timeseries.csv
        self._handle: IO[str] | None = None
        self._sum_sq = np.zeros(3)
        self._max_error_m = 0.0
        self._last_t_s = math.nan

    def update(self) -> None:
        if self._due is not None and self.clock() >= self._due:
            self._due = self.clock() + self.period_s
            self.flush()

    def flush(self) -> None:
        """The new rows appended (flushed to the OS) and the summary so far replaced."""
        if self.log.steps > self._written:
            rows = self.log.series(self._written)
            if self._handle is None:
                self._handle = (self.run_dir / SERIES_FILE).open("w", newline="", encoding="utf-8")
                write_series_rows(self._handle, rows, header=True)
            else:
                write_series_rows(self._handle, rows, header=False)
            self._handle.flush()
            error = rows["pos_m"] - rows["ref_pos_m"]
            self._sum_sq += np.sum(error**2, axis=0)
            self._max_error_m = max(self._max_error_m, float(np.max(np.linalg.norm(error, axis=1))))
            self._last_t_s = float(rows["t_s"][-1])
            self._written = self.log.steps
        write_summary(self.run_dir, self.summary())

    def summary(self) -> dict[str, Any]:
        n = max(1, self._written)
        per_axis = np.sqrt(self._sum_sq / n)
        return {
            **self.base(),
            "partial": True,
            "phase": self.phase(),
            "steps": self._written,
            "sim_s": self._last_t_s,
            "rmse_m": {
                "x": float(per_axis[0]),
                "y": float(per_axis[1]),
                "z": float(per_axis[2]),
                "3d": float(np.sqrt(self._sum_sq.sum() / n)),
            },
            "max_error_m": self._max_error_m if self._written else math.nan,
        }

    def close(self) -> None:
        """The last rows and summary, then no more writes (the run's end owns the files)."""
        if self._due is None:
            return
        self.flush()
        self._due = None
        if self._handle is not None:
            self._handle.close()
            self._handle = None
