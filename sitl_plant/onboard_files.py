"""The vehicle's files as a ground station sees them: a read-only tree holding one log
per arming, where a PX4 vehicle keeps its flight logs (``/fs/microsd/log/DATE/TIME``).

A log is the truth log's header and the rows of one arming (``truth_log.ArmedSpan``):
the bytes of the truth log itself, so a downloaded log is the truth log's CSV, cut to
the flight. PX4 names and dates a log by the UTC time it starts; so does this tree, the
vehicle's UTC clock being the wall clock at boot plus the simulated time since.

The MAVLink log protocol (``sitl_plant.mavlink.log_service``) and MAVLink FTP
(``sitl_plant.mavlink.ftp``) both read it; nothing here knows MAVLink.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from typing import TYPE_CHECKING, Union

if TYPE_CHECKING:
    from sitl_plant.truth_log import TruthLogWriter

LOG_DIR = "/fs/microsd/log"


@dataclass(frozen=True)
class LogFile:
    """One flight's log: its path in the tree, its start as UTC seconds, its size now."""

    path: str
    time_utc_s: int
    size_bytes: int
    span_index: int  # which arming of the truth log


@dataclass(frozen=True)
class DirEntry:
    """A name in a directory listing; ``size_bytes`` 0 for a directory."""

    name: str
    is_dir: bool
    size_bytes: int


_Tree = dict[str, Union["_Tree", LogFile]]


def normalise(path: str) -> str:
    """``path`` as an absolute path without a trailing slash ('' and '/' are the root)."""
    parts = [p for p in path.split("/") if p not in ("", ".")]
    return "/" + "/".join(parts)


class OnboardFiles:
    """The tree over ``truth_log`` (None: a vehicle without one, whose log directory is
    empty). ``unix_at_boot_s``: the vehicle's UTC clock (Unix seconds) at simulated
    time 0."""

    def __init__(self, truth_log: TruthLogWriter | None, unix_at_boot_s: float) -> None:
        self._truth_log = truth_log
        self._unix_at_boot_s = float(unix_at_boot_s)
        self._erased = 0  # spans before this index are erased (LOG_ERASE)

    def logs(self) -> list[LogFile]:
        """The logs not erased, oldest first (the last one growing while armed)."""
        if self._truth_log is None:
            return []
        header = self._truth_log.header_bytes
        out: list[LogFile] = []
        taken: set[str] = set()
        spans = self._truth_log.armed_spans
        for index in range(self._erased, len(spans)):
            span = spans[index]
            time_utc_s = int(self._unix_at_boot_s + span.start_t_s)
            path = _log_path(time_utc_s, taken)
            taken.add(path)
            size = header + span.end_byte - span.start_byte
            out.append(LogFile(path, time_utc_s, size, index))
        return out

    def log_bytes(self, log: LogFile) -> bytes:
        """The content of ``log``, cut to its size when it was listed (a growing log
        reads as it was then)."""
        assert self._truth_log is not None  # a LogFile comes from logs()
        span = self._truth_log.armed_spans[log.span_index]
        header = self._truth_log.read_bytes(0, self._truth_log.header_bytes)
        rows = self._truth_log.read_bytes(span.start_byte, span.end_byte)
        return (header + rows)[: log.size_bytes]

    def erase_logs(self) -> None:
        """Every log so far gone (LOG_ERASE); the truth log itself stays on disk."""
        if self._truth_log is not None:
            self._erased = len(self._truth_log.armed_spans)

    def list_dir(self, path: str) -> list[DirEntry] | None:
        """The entries of directory ``path`` in a stable order; None if it is not one."""
        node = self._lookup(path)
        if not isinstance(node, dict):
            return None
        return [
            DirEntry(name, True, 0)
            if isinstance(child, dict)
            else DirEntry(name, False, child.size_bytes)
            for name, child in sorted(node.items())
        ]

    def read_file(self, path: str) -> bytes | None:
        """The content of file ``path``; None if it is not a file."""
        node = self._lookup(path)
        return self.log_bytes(node) if isinstance(node, LogFile) else None

    def is_dir(self, path: str) -> bool:
        return isinstance(self._lookup(path), dict)

    def _lookup(self, path: str) -> _Tree | LogFile | None:
        node: _Tree | LogFile = self._tree()
        for part in filter(None, normalise(path).split("/")):
            if not isinstance(node, dict) or part not in node:
                return None
            node = node[part]
        return node

    def _tree(self) -> _Tree:
        log_dir: _Tree = {}
        for log in self.logs():
            date, name = log.path[len(LOG_DIR) + 1 :].split("/")
            day = log_dir.setdefault(date, {})
            assert isinstance(day, dict)
            day[name] = log
        return {"fs": {"microsd": {"log": log_dir}}}


def _log_path(time_utc_s: int, taken: set[str]) -> str:
    """PX4's ``DATE/HH_MM_SS`` name (``.csv``: the logs are the truth log's CSV); two
    armings in one second get ``_1``, ``_2``, ... after the second."""
    start = dt.datetime.fromtimestamp(time_utc_s, dt.UTC)
    stem = f"{LOG_DIR}/{start:%Y-%m-%d}/{start:%H_%M_%S}"
    path, n = f"{stem}.csv", 0
    while path in taken:
        n += 1
        path = f"{stem}_{n}.csv"
    return path
