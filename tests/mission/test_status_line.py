"""The live status line: on a terminal only, rewritten in place at most every interval,
with the loop rate measured between lines, and erased before messages."""

import io

from mission.status_line import CLEAR, StatusLine, px4_mode_name
from offboard.process import Progress

OFFBOARD = 6 << 16
LAND = 4 << 16 | 6 << 24


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_that_the_line_shows_time_error_mode_and_the_measured_loop_rate() -> None:
    out, clock = Terminal(), Clock()
    status = StatusLine(out, interval_s=0.25, clock=clock)
    status(Progress(0.0, 0.0, OFFBOARD, 0))
    clock.t = 0.1
    status(Progress(0.1, 0.02, OFFBOARD, 10))  # too soon: nothing
    assert out.getvalue() == ""
    clock.t = 0.5
    status(Progress(12.345, 0.0123, OFFBOARD, 50))
    line = out.getvalue()
    assert line.startswith(CLEAR) and "\n" not in line
    assert "12.35 s" in line and "1.23 cm" in line and "OFFBOARD" in line and "100.0 Hz" in line
    status.clear()
    assert out.getvalue().endswith(CLEAR)


def test_that_nothing_is_written_when_the_stream_is_not_a_terminal() -> None:
    out, clock = io.StringIO(), Clock()
    status = StatusLine(out, clock=clock)
    for k in range(10):
        clock.t = k
        status(Progress(float(k), 0.0, OFFBOARD, k))
    status.clear()
    assert out.getvalue() == ""


def test_that_px4_modes_are_named() -> None:
    assert px4_mode_name(OFFBOARD) == "OFFBOARD"
    assert px4_mode_name(LAND) == "AUTO.LAND"
    assert px4_mode_name(None) == "-"
    assert px4_mode_name(9 << 16) == "mode 9"
