"""What an offboard run shows and keeps while it flies: the status line on a terminal,
the run directory kept current in flight (:mod:`mission.live_record`), the time series
written by a child process while the vehicle lands, and at the end the summary beside
them."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from mission.live_record import LiveRecord
from mission.runs import SeriesWriter, write_run, write_summary
from mission.status_line import StatusLine
from offboard.process import OffboardProcess, Progress


class RunRecord:
    """Attach with :meth:`attach` once the process exists; ``after_step`` and
    ``flight_ended`` are its callbacks, ``close`` ends the flight's part, ``write`` the
    run directory's last file. Without a run directory only the status line is kept."""

    def __init__(self, out_dir: Path | None) -> None:
        self.out_dir = out_dir
        self.status = StatusLine(sys.stderr)
        self._live: LiveRecord | None = None
        self._series: SeriesWriter | None = None
        self._process: OffboardProcess | None = None
        if out_dir is not None:
            out_dir.mkdir(parents=True, exist_ok=True)

    @property
    def watched(self) -> bool:
        """Whether a step has anything to call (a terminal or a run directory)."""
        return self.status.enabled or self.out_dir is not None

    def say(self, text: str) -> None:
        """One line on stderr, clear of the status line."""
        self.status.clear()
        print(f"flmpc: {text}", file=sys.stderr, flush=True)

    def attach(self, process: OffboardProcess, base: dict[str, Any]) -> None:
        """Follow ``process``; ``base`` is what every partial summary carries."""
        self._process = process
        if self.out_dir is not None:
            summary_base = lambda: {**base, "autopilot": process.profile.name}  # noqa: E731
            phase = lambda: process.phase.value  # noqa: E731
            self._live = LiveRecord(self.out_dir, process.log, summary_base, phase)

    def after_step(self, step: Progress) -> None:
        if self.status.enabled:
            self.status(step)
        if self._live is not None:
            self._live.update()

    def flight_ended(self) -> None:
        """The series is complete: drawn by a child process while the vehicle lands."""
        self._close_live()
        process = self._process
        if self.out_dir is not None and process is not None and process.log.steps:
            self._series = SeriesWriter(self.out_dir, process.log.series())

    def close(self) -> None:
        self.status.clear()
        self._close_live()

    def write(self, summary: dict[str, Any]) -> None:
        """The summary, after the series (waited for, or written here if no child did)."""
        if self.out_dir is None:
            return
        process = self._process
        if self._series is not None:
            self._series.finish()
            write_summary(self.out_dir, summary)
        elif process is not None and process.log.steps:
            write_run(self.out_dir, process.log.series(), summary)
        else:
            write_summary(self.out_dir, summary)

    def _close_live(self) -> None:
        if self._live is not None:
            self._live.close()
