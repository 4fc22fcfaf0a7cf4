"""The bundled SITL as a child process: ``python -m mission.sitl_launch OPTIONS``, started
by exec, or forked from a server that has imported it already.

Each exec'd SITL pays the interpreter's start and its imports again (numpy, pymavlink's
dialect, the vehicle and its controllers: about half a CPU second, as much as the physics
of a short lockstep flight). A process that starts several (a campaign's worker, a test
session) starts the second and later ones from multiprocessing's forkserver instead: a
single-threaded server, started once with the SITL's modules imported, forks each child
with ``mission.sitl_launch.main`` to run. The first SITL of a process is exec'd, so that
``flmpc run`` (one SITL) starts no server it would not use.

A forked child gets what an exec'd one inherits (``SitlLauncher.start`` sends it): the
options, environment, working directory and scheduling (policy, priority, nice value,
CPU affinity) of the caller when it is started, stdout and stderr to the same file, its
own session where asked; ``/proc/PID/cmdline`` is the server's, not the options (which
the exec'd child's command line shows; the signing key is on neither: ``docs/signing.md``).
Either way the caller holds a :class:`SitlChild`: ``pid``, ``poll``, ``wait``,
``send_signal``, ``kill`` and ``returncode`` as ``subprocess.Popen`` has them."""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import subprocess
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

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
FORKSERVER = "forkserver" in multiprocessing.get_all_start_methods()


@dataclass(frozen=True)
class Scheduling:
    """How the operating system schedules a process: what a forked child copies from
    the caller (an exec'd one inherits it), e.g. the SCHED_FIFO of a real-time flight."""

    policy: int
    priority: int
    nice: int
    cpus: frozenset[int]

    @classmethod
    def of_this_process(cls) -> Scheduling:
        return cls(os.sched_getscheduler(0), os.sched_getparam(0).sched_priority,
                   os.getpriority(os.PRIO_PROCESS, 0), frozenset(os.sched_getaffinity(0)))  # fmt: skip

    def apply(self) -> None:
        """Made this process's. A nice value or policy the server may not give (they need
        the privileges the caller had) stays the server's."""
        with contextlib.suppress(PermissionError):
            os.sched_setscheduler(0, self.policy, os.sched_param(self.priority))
        with contextlib.suppress(PermissionError):
            os.setpriority(os.PRIO_PROCESS, 0, self.nice)
        os.sched_setaffinity(0, self.cpus)


@dataclass(frozen=True)
class ForkedStart:
    """What a forked SITL is started with (pickled to the server)."""

    options: tuple[str, ...]
    env: dict[str, str]
    cwd: str
    log_path: str | None  # stdout and stderr appended here; None: the server's
    new_session: bool
    scheduling: Scheduling


def _run_forked(start: ForkedStart) -> None:
    """The forked child: the caller's surroundings, then ``mission.sitl_launch.main``;
    its return value is the exit code."""
    if start.new_session:
        os.setsid()
    start.scheduling.apply()
    os.environ.clear()
    os.environ.update(start.env)
    os.chdir(start.cwd)
    if start.log_path is not None:
        log = os.open(start.log_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        for stream in (1, 2):
            os.dup2(log, stream)
        os.close(log)
    from mission.sitl_launch import main

    sys.argv = [f"python -m {SITL_MODULE}", *start.options]
    sys.exit(main(list(start.options)))


class SitlChild:
    """A SITL child, exec'd (a ``subprocess.Popen``) or forked (a multiprocessing
    ``Process`` of the forkserver), with the ``Popen`` methods its callers use."""

    def __init__(self, process: subprocess.Popen[bytes] | multiprocessing.process.BaseProcess,
                 command: Sequence[str]) -> None:  # fmt: skip
        self._process = process
        self._command = list(command)

    @property
    def forked(self) -> bool:
        return not isinstance(self._process, subprocess.Popen)

    @property
    def pid(self) -> int:
        pid = self._process.pid
        assert pid is not None  # started
        return pid

    @property
    def returncode(self) -> int | None:
        """The exit code, or minus the signal that ended it; None while it runs (or until
        ``poll`` or ``wait`` has seen it end)."""
        if isinstance(self._process, subprocess.Popen):
            return self._process.returncode
        return self._process.exitcode

    def poll(self) -> int | None:
        if isinstance(self._process, subprocess.Popen):
            return self._process.poll()
        return self._process.exitcode

    def wait(self, timeout: float | None = None) -> int:
        """Its exit code once it has ended; ``subprocess.TimeoutExpired`` after
        ``timeout`` s if it has not."""
        if isinstance(self._process, subprocess.Popen):
            return self._process.wait(timeout)
        self._process.join(timeout)
        code = self._process.exitcode
        if code is None:
            raise subprocess.TimeoutExpired(self._command, timeout or 0.0)
        return code

    def send_signal(self, sig: int) -> None:
        """``sig`` to the child, unless it has ended (as ``Popen.send_signal``)."""
        if self.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class SitlLauncher:
    """Starts SITL children: by exec for the first ``exec_first`` of them, forked from
    the forkserver after that (where the platform has one)."""

    def __init__(self, exec_first: int = 1) -> None:
        self.exec_first = exec_first
        self.started = 0
        self._context: Any = None

    def start(self, command: Sequence[str], *, env: Mapping[str, str] | None = None,
              cwd: Path | None = None, log: IO[Any] | None = None,
              new_session: bool = False) -> SitlChild:  # fmt: skip
        """``command``, ``[python, "-m", "mission.sitl_launch", *options]``, with
        ``env`` (default: this process's), in ``cwd`` (default: this one's), stdout
        and stderr to the file ``log`` (default: ours), in a session of its own where
        ``new_session`` (as ``Popen``'s ``start_new_session``)."""
        if list(command[1:3]) != ["-m", SITL_MODULE]:
            raise ValueError(f"not a SITL command line: {list(command)[:3]}")
        environment = dict(os.environ if env is None else env)
        self.started += 1
        if self.started <= self.exec_first or not FORKSERVER:
            popen = subprocess.Popen(list(command), stdout=log, stderr=log, env=environment,
                                     cwd=cwd, start_new_session=new_session)  # fmt: skip
            return SitlChild(popen, command)
        if log is not None:
            log.flush()
        start = ForkedStart(
            options=tuple(command[3:]),
            env=environment,
            cwd=str(cwd or Path.cwd()),
            log_path=None if log is None else str(Path(log.name).resolve()),
            new_session=new_session,
            scheduling=Scheduling.of_this_process(),
        )
        process = self._forkserver().Process(target=_run_forked, args=(start,), daemon=True,
                                             name="flmpc-sitl")  # fmt: skip
        process.start()
        return SitlChild(process, command)

    def _forkserver(self) -> Any:
        if self._context is None:
            context = multiprocessing.get_context("forkserver")
            # "__main__" too: a child would otherwise run this process's main script or
            # module again before its target (multiprocessing's rule for unpickling)
            main = getattr(sys.modules["__main__"].__spec__, "name", None)
            context.set_forkserver_preload(["__main__", *([main] if main else []), *SITL_IMPORTS])
            self._context = context
        return self._context


_default_launcher = SitlLauncher()


def start_sitl_process(command: Sequence[str], **kwargs: Any) -> SitlChild:
    """:meth:`SitlLauncher.start` of the process's own launcher (its first SITL exec'd,
    the later ones forked)."""
    return _default_launcher.start(command, **kwargs)
