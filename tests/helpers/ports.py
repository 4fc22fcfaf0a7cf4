"""UDP ports for tests that need a port number before anything listens on it.

A port found free by binding port 0 and closing the socket is the kernel's to hand out
again: another test's bind to port 0 can take it before it is used. These ports come
from below the kernel's ephemeral range (32768-60999 on Linux), one block per test
process, so no bind to port 0 and no other process ever gets them. A process claims its
block with a lock file it holds for its life: xdist workers, and the workers of another
pytest session on the same machine, each get a block of their own (with blocks fixed by
worker index, two sessions' ``gw0`` shared one, and one's SITL talked to the other's).
"""

from __future__ import annotations

import fcntl
import socket
import tempfile
from pathlib import Path
from typing import IO

_PORT_BLOCK = 500
_BLOCKS = 13  # 26000-32499: below the ephemeral range
_FIRST_PORT = 26000
_claim: tuple[IO[str], int] | None = None  # the held lock file and the block's first port
_next_port = 0


def _claimed_first_port() -> int:
    """The first port of this process's block, claimed on first use."""
    global _claim, _next_port
    if _claim is None:
        for block in range(_BLOCKS):
            handle = (Path(tempfile.gettempdir()) / f"flmpc-test-ports-{block}.lock").open("w")
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                handle.close()
                continue
            _claim = (handle, _FIRST_PORT + block * _PORT_BLOCK)
            _next_port = _claim[1]
            break
        else:
            raise RuntimeError(f"all {_BLOCKS} test port blocks are held by other processes")
    return _claim[1]


def free_udp_ports(count: int) -> list[int]:
    """``count`` distinct UDP ports on 127.0.0.1, free now and not the kernel's to hand out."""
    global _next_port
    first = _claimed_first_port()
    ports: list[int] = []
    while len(ports) < count:
        # round the process's block: a port handed out a block ago is closed by now
        port, _next_port = _next_port, first + (_next_port + 1 - first) % _PORT_BLOCK
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
        ports.append(port)
    return ports
