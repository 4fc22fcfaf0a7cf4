"""A SITL forked from the forkserver behaves as an exec'd one: exit codes, signals, its
log, the caller's environment, working directory, session and scheduling."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mission.sitl_launch import read_counters_file
from mission.sitl_process import SITL_MODULE, SitlChild, SitlLauncher
from tests.helpers.ports import free_udp_ports

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
HOW = ("exec", "fork")


def _start(how: str, tmp_path: Path, *options: str, **kwargs: object) -> tuple[SitlChild, Path]:
    """A SITL started ``how`` (a launcher that execs none or all), with its log file."""
    launcher = SitlLauncher(exec_first=1 if how == "exec" else 0)
    (api_port,) = free_udp_ports(1)
    log_path = tmp_path / f"{how}.log"
    command = [sys.executable, "-m", SITL_MODULE, "--no-gcs", "--api-port", str(api_port),
               "--api-local-port", "0", *options]  # fmt: skip
    with log_path.open("w") as log:
        child = launcher.start(command, log=log, **kwargs)  # type: ignore[arg-type]
    assert child.forked is (how == "fork")
    return child, log_path


def _wait_for(log_path: Path, text: str, guard_s: float = 60.0) -> None:
    deadline = time.monotonic() + guard_s
    while text not in log_path.read_text(errors="replace"):
        assert time.monotonic() < deadline, f"no {text!r} in {log_path.read_text()}"
        time.sleep(0.02)


@pytest.mark.parametrize("how", HOW)
def test_that_a_sitl_stopped_by_sigterm_exits_0_and_writes_its_counters(
    how: str, tmp_path: Path
) -> None:
    counters = tmp_path / f"{how}-counters.json"
    child, log_path = _start(how, tmp_path, "--counters-file", str(counters))
    _wait_for(log_path, "flmpc sitl:")
    assert child.poll() is None and child.returncode is None
    with pytest.raises(subprocess.TimeoutExpired):
        child.wait(timeout=0.05)
    child.send_signal(signal.SIGTERM)
    assert child.wait(timeout=30) == 0
    assert child.returncode == 0 and child.poll() == 0
    assert "stopped at t =" in log_path.read_text()
    assert read_counters_file(counters) is not None
    child.send_signal(signal.SIGTERM)  # ended: nothing to signal, as Popen


@pytest.mark.parametrize("how", HOW)
def test_that_a_killed_sitl_returns_minus_the_signal(how: str, tmp_path: Path) -> None:
    child, log_path = _start(how, tmp_path)
    _wait_for(log_path, "flmpc sitl:")
    child.kill()
    assert child.wait(timeout=30) == -signal.SIGKILL


@pytest.mark.parametrize("how", HOW)
def test_that_a_bad_option_exits_2_with_argparse_s_message(how: str, tmp_path: Path) -> None:
    child, log_path = _start(how, tmp_path, "--physics-rate", "fast")
    assert child.wait(timeout=30) == 2
    assert "argument --physics-rate: invalid float value: 'fast'" in log_path.read_text()


@pytest.mark.parametrize("how", HOW)
def test_that_the_child_reads_the_environment_it_is_given(how: str, tmp_path: Path) -> None:
    env = dict(os.environ, FLMPC_SITL_SENSOR_NOISE="sometimes")
    child, log_path = _start(how, tmp_path, env=env)
    assert child.wait(timeout=30) == 2
    assert "$FLMPC_SITL_SENSOR_NOISE" in log_path.read_text()
    assert "sometimes" in log_path.read_text()


@pytest.mark.parametrize("how", HOW)
def test_that_the_child_runs_in_the_directory_and_session_it_is_given(
    how: str, tmp_path: Path
) -> None:
    work = tmp_path / "work"
    work.mkdir()
    child, log_path = _start(how, tmp_path, "--truth-log", "truth.csv", "--duration", "0.5",
                             cwd=work, new_session=True)  # fmt: skip
    _wait_for(log_path, "flmpc sitl:")
    assert os.getsid(child.pid) == child.pid  # a session of its own, as start_new_session
    assert child.wait(timeout=60) == 0
    assert (work / "truth.csv").stat().st_size > 0


@pytest.mark.parametrize("how", HOW)
@pytest.mark.usefixtures("realtime_priority")
def test_that_the_child_is_scheduled_as_its_caller(how: str, tmp_path: Path) -> None:
    child, log_path = _start(how, tmp_path)
    _wait_for(log_path, "flmpc sitl:")
    try:
        assert os.sched_getscheduler(child.pid) == os.sched_getscheduler(0)
        assert os.sched_getparam(child.pid) == os.sched_getparam(0)
        assert os.sched_getaffinity(child.pid) == os.sched_getaffinity(0)
    finally:
        child.kill()
        child.wait(timeout=30)


def test_that_only_a_sitl_command_line_is_started(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="not a SITL command line"):
        SitlLauncher().start([sys.executable, "-m", "mission.cli", "run"])
