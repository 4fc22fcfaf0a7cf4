"""Waiting for a SITL child's start line (``flmpc sitl: ...`` on its stderr), for the
tests and benches that start one."""

from __future__ import annotations

import time
from pathlib import Path

from mission.sitl_process import SitlChild

# A hang guard for a SITL's start line, far above need: at load 23 on 2 cores a start took
# over 10 s (the interpreter and its imports); an idle one takes about 1 s.
SITL_START_GUARD_S = 60.0
START_LINE = "flmpc sitl:"


def wait_for_start_line(child: SitlChild, log_path: Path, guard_s: float = SITL_START_GUARD_S,
                        poll_s: float = 0.02) -> bool:  # fmt: skip
    """True once ``log_path`` holds the child's start line; False if the child exits
    first or ``guard_s`` (a hang guard) passes."""
    deadline = time.monotonic() + guard_s
    while time.monotonic() < deadline and child.poll() is None:
        if START_LINE in log_path.read_text(errors="replace"):
            return True
        time.sleep(poll_s)
    return START_LINE in log_path.read_text(errors="replace")
