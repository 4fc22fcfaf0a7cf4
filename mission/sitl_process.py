"""The bundled SITL as a child process: ``python -m mission.sitl_launch OPTIONS``, started
by exec, or forked from a server that has imported it already.

Each exec'd SITL pays the interpreter's start and its imports again (numpy, pymavlink's
dialect, the vehicle and its controllers: about half a CPU second, as much as the physics
of a short lockstep flight). A process that starts several (a campaign's worker, a test
session) forks the second and later ones from its fork server instead: a single-threaded
process, started with the SITL's modules imported, that forks a child running
``mission.sitl_launch.main`` for each request and reports its exit status. The first SITL
of a process is exec'd, so that ``flmpc run`` (one SITL) starts no server it would not use.

Not multiprocessing's forkserver: its server is one per interpreter in module globals, so
a process forked after using it (a campaign's pool worker) fails its first start
(``ChildProcessError`` from ``waitpid`` on the parent's server), and each child re-runs
the caller's main script or module first. Here a launcher whose process was forked
starts over (its first SITL exec'd, a server of its own after that).

A forked child gets what an exec'd one inherits: the options, environment, working
directory and scheduling (policy, priority, nice value, CPU affinity) of the caller when it
is started, stdout and stderr where asked, its own session where asked. ``/proc/PID/cmdline``
is the server's, not the options (the exec'd child's shows them; the signing key is on
neither: ``docs/signing.md``). Either way the caller holds a :class:`SitlChild`: ``pid``,
``poll``, ``wait``, ``send_signal``, ``kill`` and ``returncode`` as ``subprocess.Popen``
has them (an exec'd child is one)."""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import importlib
import json
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, NoReturn, Protocol

SITL_MODULE = "mission.sitl_launch"
# What the server imports before it forks (mission.sitl_launch imports them when it runs)
SITL_IMPORTS = (
    SITL_MODULE,
    "mission.airframes",
    "mission.config",
    "offboard.frames",
    "sitl_plant.mavlink.config",
    "sitl_plant.mavlink.server",
    "sitl_plant.vehicle",
    "sitl_plant.wind",
)
FORK_SERVER = (
    hasattr(os, "fork") and hasattr(socket, "SOCK_SEQPACKET") and hasattr(socket, "send_fds")
)
PACKAGE_ROOT = Path(__file__).resolve().parents[1]  # the checkout the launcher runs from


def with_package_root(env: Mapping[str, str]) -> dict[str, str]:
    """``env`` with this checkout first on ``PYTHONPATH``: a SITL child, exec'd or forked,
    runs the code its launcher runs, whatever its working directory or the installed
    package (a second checkout, an install made elsewhere)."""
    paths = (str(PACKAGE_ROOT), env.get("PYTHONPATH"))
    return {**env, "PYTHONPATH": os.pathsep.join(filter(None, paths))}


MESSAGE_MAX = 1 << 20  # a request: options and environment, as JSON
ENDED_UNKNOWN = 1  # the exit code of a child whose server went before it (its status is lost)


class SitlChild(Protocol):
    """A started SITL: ``subprocess.Popen``'s methods that its callers use."""

    @property
    def pid(self) -> int: ...

    @property
    def returncode(self) -> int | None: ...

    def poll(self) -> int | None: ...

    def wait(self, timeout: float | None = None) -> int: ...

    def send_signal(self, sig: int) -> None: ...

    def kill(self) -> None: ...


@dataclass(frozen=True)
class Scheduling:
    """How the operating system schedules a process: what a forked child copies from
    its caller (an exec'd one inherits it), e.g. the SCHED_FIFO of a real-time flight."""

    policy: int
    priority: int
    nice: int
    cpus: tuple[int, ...]

    @classmethod
    def of_this_process(cls) -> Scheduling:
        return cls(os.sched_getscheduler(0), os.sched_getparam(0).sched_priority,
                   os.getpriority(os.PRIO_PROCESS, 0), tuple(sorted(os.sched_getaffinity(0))))  # fmt: skip

    def apply(self) -> None:
        """Made this process's. What the server may not give (a real-time policy or a
        lower nice value need the privileges the caller had) stays the server's."""
        with contextlib.suppress(PermissionError):
            os.sched_setscheduler(0, self.policy, os.sched_param(self.priority))
        with contextlib.suppress(PermissionError):
            os.setpriority(os.PRIO_PROCESS, 0, self.nice)
        os.sched_setaffinity(0, self.cpus)


@dataclass(frozen=True)
class ForkRequest:
    """What a forked SITL is started with (JSON to the server; its stdout and stderr
    travel beside it as file descriptors)."""

    options: list[str]
    env: dict[str, str]
    cwd: str
    new_session: bool
    scheduling: Scheduling

    def encode(self) -> bytes:
        return json.dumps(dataclasses.asdict(self)).encode()

    @classmethod
    def decode(cls, data: bytes) -> ForkRequest:
        fields = json.loads(data)
        fields["scheduling"]["cpus"] = tuple(fields["scheduling"]["cpus"])
        return cls(**{**fields, "scheduling": Scheduling(**fields["scheduling"])})


# ---------------------------------------------------------------------------------------
# The server (its own process: python -c "...serve(FD)")
# ---------------------------------------------------------------------------------------


def serve(fd: int) -> None:
    """Import the SITL, then fork a child for each request on the socket ``fd`` and
    report its pid, later its exit code; return when the launcher closes the socket.
    At the normal policy whatever it inherited: its imports would otherwise hold a core
    from a real-time flight's processes (each child takes its caller's policy)."""
    from mission.scheduling import normal_priority

    normal_priority()
    for name in SITL_IMPORTS:
        importlib.import_module(name)
    link = socket.socket(fileno=fd)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a terminal's Ctrl-C is the caller's
    wake_read, wake_write = os.pipe()
    os.set_blocking(wake_write, False)
    signal.set_wakeup_fd(wake_write)
    signal.signal(signal.SIGCHLD, lambda signum, frame: None)  # wakes the select
    with contextlib.suppress(ConnectionError):  # the launcher has gone: so do we
        while True:
            ready, _, _ = select.select([link.fileno(), wake_read], [], [])
            if wake_read in ready:
                os.read(wake_read, 4096)
            _report_ended(link)
            if link.fileno() in ready:
                data, fds, _, _ = socket.recv_fds(link, MESSAGE_MAX, 2)
                if not data:
                    return
                pid = os.fork()
                if pid == 0:
                    _run_child(
                        ForkRequest.decode(data), fds, (link.fileno(), wake_read, wake_write)
                    )
                for received in fds:
                    os.close(received)
                link.send(json.dumps({"pid": pid}).encode())


def _report_ended(link: socket.socket) -> None:
    while True:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        link.send(json.dumps({"ended": pid, "code": os.waitstatus_to_exitcode(status)}).encode())


def _run_child(request: ForkRequest, fds: list[int], server_fds: tuple[int, ...]) -> NoReturn:
    """The forked child: its caller's surroundings, then ``mission.sitl_launch.main``,
    whose return value is the exit code (an uncaught exception: its traceback, exit 1,
    as an interpreter's)."""
    code = 1
    try:
        signal.set_wakeup_fd(-1)
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        for fd in server_fds:
            os.close(fd)
        if request.new_session:
            os.setsid()
        request.scheduling.apply()
        os.environ.clear()
        os.environ.update(request.env)
        os.chdir(request.cwd)
        devnull = os.open(os.devnull, os.O_RDONLY)
        for source, target in ((devnull, 0), (fds[0], 1), (fds[1], 2)):
            os.dup2(source, target)
        for fd in (devnull, *fds):
            os.close(fd)
        from mission.sitl_launch import main

        sys.argv = [f"python -m {SITL_MODULE}", *request.options]
        code = main(request.options)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        if not isinstance(exc.code, int | None):
            print(exc.code, file=sys.stderr)
    except BaseException:
        traceback.print_exc()
    finally:
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        os._exit(code)


# ---------------------------------------------------------------------------------------
# The launcher's side
# ---------------------------------------------------------------------------------------


class _ServerLink:
    """The server process and the socket to it; exit codes as they are reported."""

    def __init__(self) -> None:
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        env = with_package_root(os.environ)
        self.process = subprocess.Popen(
            [sys.executable, "-c", f"from mission.sitl_process import serve; serve({theirs.fileno()})"],
            pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL, env=env,
        )  # fmt: skip
        theirs.close()
        self.owner_pid = os.getpid()
        self.socket = ours
        self.lock = threading.Lock()
        self.codes: dict[int, int] = {}
        self.gone = False
        atexit.register(self.close)

    def close(self) -> None:
        """The socket closed (the server then returns; children still running go on),
        the server waited for; in this process only, not in a forked copy of it."""
        if os.getpid() == self.owner_pid:
            self.socket.close()
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.process.wait(timeout=5)

    def start(self, request: ForkRequest, out_fd: int, err_fd: int) -> int:
        with self.lock:
            socket.send_fds(self.socket, [request.encode()], [out_fd, err_fd])
            while True:
                message = self._receive(None)
                if message is None:
                    raise ConnectionError("the SITL fork server has gone")
                if "pid" in message:
                    return int(message["pid"])

    def exit_code(self, pid: int, timeout_s: float | None) -> int | None:
        """``pid``'s exit code once reported (``timeout_s``: how long to wait, None for
        as long as it takes); None while it runs."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        with self.lock:
            while pid not in self.codes:
                left = None if deadline is None else max(0.0, deadline - time.monotonic())
                if self.gone:
                    code = _ended_unknown(pid)
                    if code is not None or left == 0.0:
                        return code
                    time.sleep(min(0.05, left or 0.05))
                elif self._receive(left) is None and not self.gone:
                    return None
            return self.codes[pid]

    def _receive(self, timeout_s: float | None) -> dict[str, Any] | None:
        """One message (exit codes recorded), or None after ``timeout_s`` or when the
        server has gone."""
        ready, _, _ = select.select([self.socket], [], [], timeout_s)
        if not ready:
            return None
        data = self.socket.recv(MESSAGE_MAX)
        if not data:
            self.gone = True
            return None
        message: dict[str, Any] = json.loads(data)
        if "ended" in message:
            self.codes[int(message["ended"])] = int(message["code"])
        return message


def _ended_unknown(pid: int) -> int | None:
    """A child whose server has gone: None while it runs, then ``ENDED_UNKNOWN`` (a
    zombie has ended too: an init that does not reap leaves it so)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return ENDED_UNKNOWN
    except OSError:  # no /proc: whether the process exists at all
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return ENDED_UNKNOWN
        return None
    return ENDED_UNKNOWN if state in ("Z", "X") else None


class ForkedSitl:
    """A SITL forked by the server, with ``Popen``'s methods."""

    def __init__(self, server: _ServerLink, pid: int, command: Sequence[str]) -> None:
        self.server = server
        self.pid = pid
        self.command = list(command)
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            self.returncode = self.server.exit_code(self.pid, 0.0)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        """Its exit code once it has ended; ``subprocess.TimeoutExpired`` after
        ``timeout`` s if it has not."""
        if self.returncode is None:
            self.returncode = self.server.exit_code(self.pid, timeout)
        if self.returncode is None:
            raise subprocess.TimeoutExpired(self.command, timeout or 0.0)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        """``sig`` to the child, unless it has ended (as ``Popen.send_signal``)."""
        if self.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class SitlLauncher:
    """Starts SITL children: by exec for the first ``exec_first`` of them, forked from
    the launcher's server after that (where the platform allows it)."""

    def __init__(self, exec_first: int = 1) -> None:
        self.exec_first = exec_first
        self.started = 0
        self._server: _ServerLink | None = None
        self._owner_pid = os.getpid()

    def start(self, command: Sequence[str], *, env: Mapping[str, str] | None = None,
              cwd: Path | None = None, log: IO[Any] | None = None,
              new_session: bool = False) -> SitlChild:  # fmt: skip
        """``command``, ``[python, "-m", "mission.sitl_launch", *options]``, with
        ``env`` (default: this process's), in ``cwd`` (default: this one's), stdout
        and stderr to the file ``log`` (default: ours), in a session of its own where
        ``new_session`` (as ``Popen``'s ``start_new_session``)."""
        if list(command[1:3]) != ["-m", SITL_MODULE]:
            raise ValueError(f"not a SITL command line: {list(command)[:3]}")
        if self._owner_pid != os.getpid():  # a forked copy: the server is the parent's
            self._forget_server()
        environment = with_package_root(os.environ if env is None else env)
        self.started += 1
        if self.started > self.exec_first and FORK_SERVER:
            with contextlib.suppress(OSError):  # a server that died unnoticed: exec this one
                return self._fork(command, environment, cwd, log, new_session)
            if self._server is not None:
                self._server.gone = True
        return subprocess.Popen(list(command), stdout=log, stderr=log, env=environment,
                                cwd=cwd, start_new_session=new_session)  # fmt: skip

    def _fork(self, command: Sequence[str], env: dict[str, str], cwd: Path | None,
              log: IO[Any] | None, new_session: bool) -> ForkedSitl:  # fmt: skip
        if self._server is None or self._server.gone:
            self._server = _ServerLink()
        out_fd, err_fd = 1, 2
        if log is not None:
            log.flush()
            out_fd = err_fd = log.fileno()
        request = ForkRequest(list(command[3:]), env, str(cwd or Path.cwd()), new_session,
                              Scheduling.of_this_process())  # fmt: skip
        return ForkedSitl(self._server, self._server.start(request, out_fd, err_fd), command)

    def _forget_server(self) -> None:
        if self._server is not None:
            self._server.socket.close()  # this process's copy; the parent keeps its own
        self._server = None
        self.started = 0
        self._owner_pid = os.getpid()


_default_launcher = SitlLauncher()


def start_sitl_process(command: Sequence[str], **kwargs: Any) -> SitlChild:
    """:meth:`SitlLauncher.start` of the process's own launcher (its first SITL exec'd,
    the later ones forked)."""
    return _default_launcher.start(command, **kwargs)
