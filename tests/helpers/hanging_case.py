"""A campaign case that hangs without burning CPU: once its mission file is written, it
sleeps. Flying 3,000 s to outlast a timeout cost the suite a core for the whole timeout,
twice."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import mission.campaign_run as campaign_run

HANG_DURATION_S = 3000.0  # a case of this duration_s hangs once this is installed


def install() -> None:
    """Patch this process's campaign worker (a forked pool worker inherits it; Ray's
    workers run it as their ``worker_process_setup_hook``)."""
    write_mission = campaign_run.write_mission

    def hang_on_the_long_case(case: Any, campaign_path: Path, run_dir: Path) -> Path:
        path = write_mission(case, campaign_path, run_dir)
        if case.params["duration_s"] == HANG_DURATION_S:
            threading.Event().wait()  # until the case's timer interrupts it
        return path

    campaign_run.write_mission = hang_on_the_long_case  # type: ignore[assignment]
