"""A SITL forked from the launcher's server behaves as an exec'd one: exit codes, signals,
its log, the caller's environment, working directory, session and scheduling; a
launcher in a forked copy of its process starts over; a child outlives its server."""

from __future__ import annotations

import multiprocessing
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from mission.sitl_launch import read_counters_file
from mission.sitl_process import ENDED_UNKNOWN, SITL_MODULE, ForkedSitl, SitlChild, SitlLauncher
from tests.helpers.ports import free_udp_ports
from tests.helpers.sitl_start import wait_for_start_line

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
HOW = ("exec", "fork")


def _command(*options: str) -> list[str]:
    """A SITL's command line: ``options`` after ours, so a ``--duration`` of theirs wins
    over ours, the guard that ends a child a failed assertion left running."""
    (api_port,) = free_udp_ports(1)
    return [sys.executable, "-m", SITL_MODULE, "--no-gcs", "--api-port", str(api_port),
            "--api-local-port", "0", "--duration", "120", *options]  # fmt: skip


def _start(how: str, tmp_path: Path, *options: str, **kwargs: object) -> tuple[SitlChild, Path]:
    """A SITL started ``how`` (a launcher that execs none or all), with its log file."""
    launcher = SitlLauncher(exec_first=1 if how == "exec" else 0)
    log_path = tmp_path / f"{how}.log"
    with log_path.open("w") as log:
        child = launcher.start(_command(*options), log=log, **kwargs)  # type: ignore[arg-type]
    assert isinstance(child, ForkedSitl) is (how == "fork")
    return child, log_path


@pytest.mark.parametrize("how", HOW)
def test_that_a_sitl_stopped_by_sigterm_exits_0_and_writes_its_counters(
    how: str, tmp_path: Path
) -> None:
    counters = tmp_path / f"{how}-counters.json"
    child, log_path = _start(how, tmp_path, "--counters-file", str(counters))
    assert wait_for_start_line(child, log_path), log_path.read_text()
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
    assert wait_for_start_line(child, log_path), log_path.read_text()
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
    assert wait_for_start_line(child, log_path), log_path.read_text()
    assert os.getsid(child.pid) == child.pid  # a session of its own, as start_new_session
    assert child.wait(timeout=60) == 0
    assert (work / "truth.csv").stat().st_size > 0


@pytest.mark.parametrize("how", HOW)
@pytest.mark.usefixtures("realtime_priority")
def test_that_the_child_is_scheduled_as_its_caller_and_the_server_normally(
    how: str, tmp_path: Path
) -> None:
    child, log_path = _start(how, tmp_path)
    assert wait_for_start_line(child, log_path), log_path.read_text()
    try:
        assert os.sched_getscheduler(child.pid) == os.sched_getscheduler(0)
        assert os.sched_getparam(child.pid) == os.sched_getparam(0)
        assert os.sched_getaffinity(child.pid) == os.sched_getaffinity(0)
        if isinstance(child, ForkedSitl):  # the server itself at the normal policy
            assert os.sched_getscheduler(child.server.process.pid) == os.SCHED_OTHER
    finally:
        child.kill()
        child.wait(timeout=30)


def _start_in_forked_copy(launcher: SitlLauncher, results: multiprocessing.queues.Queue) -> None:
    first, second = (launcher.start(_command("--duration", "0.2")) for _ in range(2))
    results.put((isinstance(first, ForkedSitl), isinstance(second, ForkedSitl),
                 first.wait(60), second.wait(60)))  # fmt: skip


def test_that_a_launcher_in_a_forked_copy_of_its_process_starts_its_own_server() -> None:
    """As a campaign's pool worker, forked from a process that had forked SITLs: the
    copy's first SITL exec'd, its second forked from a server of its own."""
    launcher = SitlLauncher(exec_first=1)
    first, second = (launcher.start(_command("--duration", "0.2")) for _ in range(2))
    assert isinstance(second, ForkedSitl) and (first.wait(60), second.wait(60)) == (0, 0)
    context = multiprocessing.get_context("fork")
    results = context.Queue()
    copy = context.Process(target=_start_in_forked_copy, args=(launcher, results))
    copy.start()
    copy.join(120)
    assert copy.exitcode == 0
    assert results.get(timeout=5) == (False, True, 0, 0)
    assert launcher.start(_command("--duration", "0.2")).wait(60) == 0  # ours still serves


def test_that_a_child_whose_server_has_gone_is_still_stopped_and_seen_to_end(
    tmp_path: Path,
) -> None:
    launcher = SitlLauncher(exec_first=0)
    log_path = tmp_path / "sitl.log"
    with log_path.open("w") as log:
        child = launcher.start(_command(), log=log)
    assert wait_for_start_line(child, log_path), log_path.read_text()
    assert launcher._server is not None
    launcher._server.process.kill()
    launcher._server.process.wait(10)
    assert child.poll() is None  # still flying
    child.send_signal(signal.SIGTERM)
    assert child.wait(timeout=30) == ENDED_UNKNOWN  # its status went with the server
    assert "stopped at t =" in log_path.read_text()


def test_that_a_server_that_died_unnoticed_costs_no_start() -> None:
    launcher = SitlLauncher(exec_first=0)
    assert launcher.start(_command("--duration", "0.2")).wait(60) == 0
    assert launcher._server is not None
    launcher._server.process.kill()
    launcher._server.process.wait(10)
    exec_fallback = launcher.start(_command("--duration", "0.2"))
    assert not isinstance(exec_fallback, ForkedSitl) and exec_fallback.wait(60) == 0
    forked_again = launcher.start(_command("--duration", "0.2"))  # from a new server
    assert isinstance(forked_again, ForkedSitl) and forked_again.wait(60) == 0


def test_that_only_a_sitl_command_line_is_started(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="not a SITL command line"):
        SitlLauncher().start([sys.executable, "-m", "mission.cli", "run"])
