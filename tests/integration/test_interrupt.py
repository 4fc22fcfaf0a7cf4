"""Ctrl-C mid-flight: the offboard process ends offboard cleanly; the vehicle ends holding
or landing and disarmed, never armed without setpoints or a mode that flies it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mission.runs import read_run
from sitl_plant.truth_log import read_truth_log

from .conftest import REPO

pytestmark = pytest.mark.integration
PX4_OFFBOARD, PX4_AUTO = 6, 4


@pytest.mark.parametrize(("stop", "stderr_to"), [(signal.SIGINT, "pipe"), (signal.SIGTERM, "file")])
def test_that_ctrl_c_or_sigterm_mid_flight_holds_lands_disarms_and_says_so(
    tmp_path: Path, stop: signal.Signals, stderr_to: str
) -> None:
    out = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    err_file = (tmp_path / "stderr.txt").open("w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "mission.cli", "run", "helix-sih", "--out", str(out)],
        cwd=REPO, env=env, stdout=subprocess.PIPE, text=True,
        stderr=subprocess.PIPE if stderr_to == "pipe" else err_file,
    )  # fmt: skip
    truth = out / "truth.csv"
    deadline = time.monotonic() + 90.0
    interrupted_at = None
    while time.monotonic() < deadline and proc.poll() is None:
        if truth.exists() and truth.stat().st_size > 0:
            data = read_truth_log(truth)
            offboard = np.flatnonzero(data["custom_main"] == PX4_OFFBOARD)
            if offboard.size and data["t_s"][-1] - data["t_s"][offboard[0]] > 3.0:
                interrupted_at = float(data["t_s"][-1])
                proc.send_signal(stop)
                break
        time.sleep(0.1)
    assert interrupted_at is not None, "the flight never reached OFFBOARD"
    _, err = proc.communicate(timeout=120)
    err_file.close()
    if stderr_to == "file":
        err = (tmp_path / "stderr.txt").read_text()
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    # one line says what the process does, stderr not a terminal here (no status line)
    plan = [line for line in err.splitlines() if line.startswith(f"flmpc: {stop.name}:")]
    assert plan == [f"flmpc: {stop.name}: ending the flight: AUTO.LOITER, then NAV_LAND, "
                    "waiting for the touchdown and the disarm (exit 130)"], err  # fmt: skip
    assert [
        line for line in err.splitlines() if "end of offboard at" in line and "disarmed" in line
    ]
    data = read_truth_log(truth)
    after = data["t_s"] > interrupted_at
    main_mode, sub_mode = data["custom_main"][after], data["custom_sub"][after]
    left = np.flatnonzero(main_mode != PX4_OFFBOARD)
    assert left.size, "still in OFFBOARD after the interrupt"
    # offboard ended at once: the vehicle left OFFBOARD right after the last setpoint of
    # the law (in lockstep the truth file, read above, lags the vehicle by its buffer)
    series, summary = read_run(out)
    last_setpoint_s = summary["timing"]["offboard_t0_s"] + float(series["t_s"][-1])
    assert interrupted_at <= last_setpoint_s
    assert -0.02 <= data["t_s"][after][left[0]] - last_setpoint_s <= 0.1
    modes = set(zip(main_mode[left[0] :].astype(int), sub_mode[left[0] :].astype(int), strict=True))
    assert modes <= {(PX4_AUTO, 3), (PX4_AUTO, 6)}, modes  # only HOLD or LAND after it
    assert (PX4_AUTO, 6) in modes  # and it landed
    assert data["armed"][-1] == 0
