"""Helpers for tests that talk MAVLink to the SITL over loopback UDP.

Every test gets its own UDP ports (``free_udp_ports``), so tests can run in parallel
next to a PX4 or SITL on the default ports. Every wait is bounded.
"""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink picks its dialect

from pymavlink import mavutil

from mission.scheduling import use_realtime_priority
from mission.schema import ConfigError
from mission.sitl_launch import read_counters_file
from mission.sitl_process import SitlChild, start_sitl_process
from tests.helpers.ports import free_udp_ports
from tests.helpers.sitl_start import SITL_START_GUARD_S, wait_for_start_line

REPO = Path(__file__).resolve().parents[2]
GCS_SYSID, GCS_COMPID = 255, 190  # QGroundControl's ids


@dataclass
class SitlProcess:
    """A ``python -m mission.sitl_launch`` child with its four ports."""

    proc: SitlChild
    api_port: int  # where the SITL sends the offboard API link (we listen here)
    gcs_port: int  # where it sends the ground station link (we listen here)
    api_local_port: int
    gcs_local_port: int
    stderr_path: Path
    counters_path: Path
    stopped: bool = False

    def stop(self, timeout_s: float = 10.0) -> str:
        """SIGTERM, wait, and return what the SITL printed (kill if it does not exit)."""
        if not self.stopped:
            self.stopped = True
            if self.proc.poll() is None:
                self.proc.send_signal(signal.SIGTERM)
                try:
                    self.proc.wait(timeout=timeout_s)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait(timeout=5)
        return self.stderr_path.read_text(encoding="utf-8", errors="replace")

    def counters(self) -> dict[str, int]:
        """The counters the SITL wrote when it stopped (``--counters-file``; call ``stop``
        first)."""
        counters = read_counters_file(self.counters_path)
        if counters is None:
            raise AssertionError(f"SITL wrote no counters:\n{self.stop()}")
        return counters


def launch_sitl(
    out_dir: Path, *extra: str, wait_s: float = SITL_START_GUARD_S, name: str = "sitl"
) -> SitlProcess:
    """A SITL on fresh ports (``extra``: more ``flmpc sitl`` options), once it has printed
    its start line (``wait_s`` at most); its stderr goes to ``out_dir/NAME.stderr``. The
    caller stops it (``start_sitl`` does for a test; module fixtures call ``stop``)."""
    api, gcs, api_local, gcs_local = free_udp_ports(4)
    stderr_path = out_dir / f"{name}.stderr"
    counters_path = out_dir / f"{name}-counters.json"
    args = [
        sys.executable, "-m", "mission.sitl_launch",
        "--api-port", str(api), "--gcs-port", str(gcs),
        "--api-local-port", str(api_local), "--gcs-local-port", str(gcs_local),
        "--counters-file", str(counters_path), *extra,
    ]  # fmt: skip
    with stderr_path.open("w") as err:  # the launcher puts this checkout on PYTHONPATH
        proc = start_sitl_process(args, cwd=REPO, log=err)
    sitl = SitlProcess(proc, api, gcs, api_local, gcs_local, stderr_path, counters_path)
    if wait_for_start_line(proc, stderr_path, wait_s):
        return sitl
    raise AssertionError(f"SITL did not start:\n{sitl.stop()}")


REALTIME_TEST_PRIORITY = 10


@pytest.fixture
def realtime_priority(tmp_path_factory: pytest.TempPathFactory) -> Iterator[bool]:
    """The test's real-time flights under SCHED_FIFO, as ``--realtime-priority`` runs
    them, where the system allows it (root here and in CI): the suite's other workers then
    cannot starve the loop, which on a loaded 2-core machine gave 70-120 ms gaps between
    steps and a diverged helix at normal priority. Children started in the test (the SITL,
    the relay, ``flmpc offboard``) inherit it. One such test at a time across the
    workers (a lock file in the directory their temporary directories share), as a
    companion computer flies one: SCHED_FIFO does not time-slice equal priorities, and
    two real-time test files side by side (their start-ups take a second of CPU per
    process at that priority) gave the clean real-time helix 120-160 ms without a step in
    its first second, and it diverged in 2 of 2 runs beside two busy loops; one at a time,
    2 of 2 passed with at most 6.6 ms from sample to setpoint. Yields whether the
    priority was granted."""
    if not hasattr(os, "sched_getscheduler"):
        yield False
        return
    lock_path = tmp_path_factory.getbasetemp().parent / "realtime-flight.lock"
    with lock_path.open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
        try:
            use_realtime_priority(REALTIME_TEST_PRIORITY)
            granted = True
        except ConfigError:
            granted = False
        try:
            yield granted
        finally:
            os.sched_setscheduler(0, policy, param)


@pytest.fixture
def start_sitl(tmp_path: Path) -> Iterator[Callable[..., SitlProcess]]:
    """Factory: ``start_sitl(*extra_args)`` starts a SITL on fresh ports and waits (a hang
    guard: ``SITL_START_GUARD_S``) for its start line; every SITL started is stopped at
    teardown."""
    started: list[SitlProcess] = []

    def start(*extra: str, wait_s: float = SITL_START_GUARD_S) -> SitlProcess:
        sitl = launch_sitl(tmp_path, *extra, wait_s=wait_s, name=f"sitl-{len(started)}")
        started.append(sitl)
        return sitl

    yield start
    for sitl in started:
        sitl.stop()


@dataclass
class Peer:
    """A pymavlink endpoint listening where the SITL sends one of its links."""

    conn: Any
    target_system: int = 1
    target_component: int = 1
    seen: list[Any] = field(default_factory=list)

    @property
    def mav(self) -> Any:
        return self.conn.mav

    def recv(self, timeout_s: float = 0.2) -> Any:
        return self.conn.recv_match(blocking=True, timeout=timeout_s)

    def wait(
        self,
        msg_type: str | Sequence[str],
        timeout_s: float = 5.0,
        condition: Callable[[Any], bool] | None = None,
    ) -> Any:
        """The next message of ``msg_type`` meeting ``condition``; AssertionError after
        ``timeout_s`` (wall)."""
        types = {msg_type} if isinstance(msg_type, str) else set(msg_type)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.conn.recv_match(blocking=True, timeout=min(0.2, deadline - time.monotonic()))
            if msg is None:
                continue
            if msg.get_type() in types and (condition is None or condition(msg)):
                return msg
        raise AssertionError(f"no {sorted(types)} within {timeout_s} s")

    def collect(self, duration_s: float) -> list[Any]:
        """Every message received during ``duration_s`` (wall)."""
        out = []
        deadline = time.monotonic() + duration_s
        while (left := deadline - time.monotonic()) > 0:
            msg = self.conn.recv_match(blocking=True, timeout=min(0.1, left))
            if msg is not None:
                out.append(msg)
        return out

    def command_long(
        self,
        command: int,
        *params: float,
        target_system: int | None = None,
        target_component: int | None = None,
    ) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(
            self.target_system if target_system is None else target_system,
            self.target_component if target_component is None else target_component,
            command, 0, *p,
        )  # fmt: skip

    def command_until_acked(
        self, command: int, *params: float, attempts: int = 8, timeout_s: float = 1.0
    ) -> Any:
        """The COMMAND_ACK for ``command``, resending it (``confirmation`` counting up, as
        the MAVLink command protocol has clients do) when no ACK comes within ``timeout_s``:
        on a lossy link a single ACK may be the packet that is dropped."""
        p = list(params) + [0.0] * (7 - len(params))
        for confirmation in range(attempts):
            self.mav.command_long_send(
                self.target_system, self.target_component, command, confirmation, *p
            )
            try:
                return self.wait("COMMAND_ACK", timeout_s, lambda m: m.command == command)
            except AssertionError:
                continue
        raise AssertionError(f"no COMMAND_ACK for {command} after {attempts} attempts")

    def acks(self, command: int, count: int, timeout_s: float = 3.0) -> list[int]:
        """Results of the next ``count`` COMMAND_ACKs for ``command``."""
        return [
            self.wait("COMMAND_ACK", timeout_s, lambda m: m.command == command).result
            for _ in range(count)
        ]

    def close(self) -> None:
        self.conn.close()


def open_peer(port: int, sysid: int = GCS_SYSID, compid: int = GCS_COMPID) -> Peer:
    """Listen on 127.0.0.1:``port`` as system ``sysid`` / ``compid`` (MAVLink 2)."""
    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=sysid, source_component=compid, dialect="common"
    )
    return Peer(conn)


@pytest.fixture
def peers() -> Iterator[Callable[..., Peer]]:
    """Factory of connected ``Peer``s, all closed at teardown."""
    opened: list[Peer] = []

    def make(port: int, sysid: int = GCS_SYSID, compid: int = GCS_COMPID) -> Peer:
        """A peer on ``port`` that has heard the SITL's first HEARTBEAT (so it knows
        where to answer)."""
        peer = open_peer(port, sysid, compid)
        opened.append(peer)
        peer.wait("HEARTBEAT", timeout_s=30.0)  # a hang guard: the SITL's first one
        return peer

    yield make
    for peer in opened:
        peer.close()
