"""--realtime-priority: SCHED_FIFO for the offboard process, or a refusal that names the
option before anything starts."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from mission.cli import main
from mission.runs import HANDOVER_FILE, SERIES_FILE
from mission.scheduling import scheduling_figures, use_realtime_priority
from mission.schema import ConfigError

linux = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SCHED_FIFO: Linux")


@pytest.fixture
def restore_policy():
    policy, param, set_policy = (
        os.sched_getscheduler(0),
        os.sched_getparam(0),
        os.sched_setscheduler,
    )
    yield
    set_policy(0, policy, param)  # the real one: a test may have patched it


@pytest.mark.parametrize("priority", [0, 100, -5])
def test_that_a_priority_out_of_range_is_refused(priority):
    with pytest.raises(ConfigError, match=r"--realtime-priority: got .*, expected 1 to 99"):
        use_realtime_priority(priority)


@linux
def test_that_a_refused_policy_names_the_option_and_what_it_needs(monkeypatch, restore_policy):
    def refuse(*_args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    with pytest.raises(ConfigError, match=r"root or CAP_SYS_NICE"):
        use_realtime_priority(10)


@linux
def test_that_the_command_stops_with_exit_2_before_anything_starts(
    monkeypatch, capsys, restore_policy
):
    monkeypatch.setattr(
        os, "sched_setscheduler", lambda *_: (_ for _ in ()).throw(PermissionError())
    )
    monkeypatch.setattr(
        "mission.offboard_cli.run_with_sitl", lambda *a, **k: pytest.fail("started")
    )
    assert main(["run", "helix", "--realtime", "--realtime-priority", "10"]) == 2
    assert capsys.readouterr().err.startswith(
        "flmpc: --realtime-priority: got 10, expected permission"
    )


def test_that_lockstep_refuses_a_realtime_priority(monkeypatch, capsys):
    monkeypatch.setattr(
        "mission.offboard_cli.run_with_sitl", lambda *a, **k: pytest.fail("started")
    )
    monkeypatch.setattr(
        "mission.offboard_cli.use_realtime_priority", lambda *_: pytest.fail("applied")
    )
    assert main(["run", "helix", "--realtime-priority", "10"]) == 2  # run: lockstep by default
    assert "expected a real-time flight (--realtime), not lockstep" in capsys.readouterr().err


@linux
@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root or CAP_SYS_NICE")
def test_that_the_process_runs_under_sched_fifo_and_the_summary_says_so(restore_policy):
    assert scheduling_figures()["policy"] == "normal"
    use_realtime_priority(7)
    assert os.sched_getscheduler(0) == os.SCHED_FIFO
    assert scheduling_figures() == {"policy": "fifo", "priority": 7}


@linux
@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root or CAP_SYS_NICE")
def test_that_the_figures_child_leaves_the_real_time_priority_it_inherits(tmp_path, restore_policy):
    """``python -m mission.runs RUN_DIR`` (the series and figures, started while the vehicle
    lands) started under SCHED_FIFO writes at normal priority (it prints its policy after)."""
    np.savez(tmp_path / HANDOVER_FILE, t_s=np.arange(3.0), pos_m=np.zeros((3, 3)))
    use_realtime_priority(7)
    as_main = (
        "import os, runpy, sys\n"
        f"sys.argv = ['mission.runs', {str(tmp_path)!r}]\n"
        "try:\n    runpy.run_module('mission.runs', run_name='__main__')\n"
        "except SystemExit as end:\n    print(end.code, os.sched_getscheduler(0))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", as_main], capture_output=True, text=True, check=True
    )
    assert done.stdout.split() == ["0", str(os.SCHED_OTHER)], done.stderr
    assert (tmp_path / SERIES_FILE).read_text().startswith("t_s,pos_m[0]")
