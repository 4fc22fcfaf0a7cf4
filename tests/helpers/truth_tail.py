"""Following a SITL's truth log as it is written: when has the vehicle flown in OFFBOARD
for so many simulated seconds (the moment a test injects a fault at), whatever the wall
clock did meanwhile."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

PX4_OFFBOARD = 6  # PX4's main mode (custom_main in the truth log)


class TruthTail:
    """The vehicle time and PX4 main mode of the truth log's rows, read as they are
    appended (each look parses only the new rows: the whole log, parsed each look in the
    interpreter the real-time flight runs in, took a third of its GIL 12 s in)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._offset = 0
        self._columns: tuple[int, int] | None = None
        self.first_offboard_s: float | None = None
        self.last_s: float | None = None

    def update(self) -> None:
        if not self.path.exists():
            return
        with self.path.open("rb") as log:
            log.seek(self._offset)
            chunk = log.read()
        complete = chunk[: chunk.rfind(b"\n") + 1]  # a row being written waits for the next look
        self._offset += len(complete)
        for line in complete.decode().splitlines():
            cells = line.split(",")
            if self._columns is None:
                self._columns = (cells.index("t_s"), cells.index("custom_main"))
                continue
            t_s, main = float(cells[self._columns[0]]), int(float(cells[self._columns[1]]))
            self.last_s = t_s
            if main == PX4_OFFBOARD and self.first_offboard_s is None:
                self.first_offboard_s = t_s

    def offboard_for(self, seconds: float) -> float | None:
        """The vehicle time now if OFFBOARD began more than ``seconds`` ago, else None."""
        self.update()
        first, last = self.first_offboard_s, self.last_s
        return last if first is not None and last is not None and last - first > seconds else None

    def wait_offboard_for(
        self, seconds: float, pause: Callable[[], object], hang_guard_s: float
    ) -> float | None:
        """The vehicle time once the log shows ``seconds`` of OFFBOARD, looking again after
        each ``pause()``; None after ``hang_guard_s`` of wall time (a guard against a hung
        flight, not a bound on its speed)."""
        deadline = time.monotonic() + hang_guard_s
        while time.monotonic() < deadline:
            t_s = self.offboard_for(seconds)
            if t_s is not None:
                return t_s
            pause()
        return None
