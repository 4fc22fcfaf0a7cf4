"""The live one-line status of ``flmpc offboard`` / ``flmpc run`` on a terminal: vehicle
(trajectory) time, tracking error, the vehicle's flight mode, the control loop's rate.
Rewritten in place at most ``interval_s`` apart; silent when the stream is not a
terminal (pipes, logs and tests get only the ``flmpc:`` lines)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TextIO

from offboard.process import Progress

# PX4 custom_mode: main mode << 16 | sub mode << 24
PX4_MAIN = {
    1: "MANUAL",
    2: "ALTCTL",
    3: "POSCTL",
    4: "AUTO",
    5: "ACRO",
    6: "OFFBOARD",
    7: "STABILIZED",
}
PX4_AUTO = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW"}
CLEAR = "\r\x1b[K"  # carriage return, erase the line


def px4_mode_name(custom_mode: int | None) -> str:
    if custom_mode is None:
        return "-"
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    name = PX4_MAIN.get(main, f"mode {main}")
    return f"AUTO.{PX4_AUTO.get(sub, sub)}" if main == 4 else name


class StatusLine:
    def __init__(
        self, stream: TextIO, interval_s: float = 0.25, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.stream = stream
        self.enabled = bool(getattr(stream, "isatty", lambda: False)())
        self.interval_s = interval_s
        self.clock = clock
        self._shown = False
        self._last: tuple[float, int] | None = None  # wall time and steps at the last line

    def __call__(self, progress: Progress) -> None:
        if not self.enabled:
            return
        now = self.clock()
        if self._last is None:
            self._last = (now, progress.steps)
            return
        wall, steps = self._last
        if now - wall < self.interval_s:
            return
        rate = (progress.steps - steps) / (now - wall)
        self._last = (now, progress.steps)
        self.stream.write(
            f"{CLEAR}t {progress.t_s:8.2f} s   error {100.0 * progress.error_m:7.2f} cm   "
            f"{px4_mode_name(progress.custom_mode):<13} loop {rate:6.1f} Hz"
        )
        self.stream.flush()
        self._shown = True

    def clear(self) -> None:
        """Erase the line (before a message, and at the end)."""
        if self._shown:
            self.stream.write(CLEAR)
            self.stream.flush()
            self._shown = False
