"""Running a benchmark briefly, as the suite does: each bench prints its figures (the
figures themselves are the benches' business: timing targets do not belong in tests)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def run_bench(args: list[str], expected: list[str]) -> None:
    """``bench/ARGS[0]`` with the rest of ``args``: exit 0, and each of ``expected`` in
    what it printed."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run([sys.executable, str(REPO / "bench" / args[0]), *args[1:]], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=240)  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for text in expected:
        assert text in proc.stdout, proc.stdout
