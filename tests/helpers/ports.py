"""UDP ports for tests that need a port number before anything listens on it.

A port found free by binding port 0 and closing the socket is the kernel's to hand out
again: another test's bind to port 0 can take it before it is used. These ports come
from below the kernel's ephemeral range (32768-60999 on Linux), one block per xdist
worker, so no bind to port 0 and no other worker ever gets them.
"""

from __future__ import annotations

import os
import socket

_PORT_BLOCK = 1500
_FIRST_PORT = 20000 + _PORT_BLOCK * int(
    os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw") or 0
)
_next_port = _FIRST_PORT


def free_udp_ports(count: int) -> list[int]:
    """``count`` distinct UDP ports on 127.0.0.1, free now and not the kernel's to hand out."""
    global _next_port
    ports: list[int] = []
    while len(ports) < count:
        # round the worker's block: a port handed out a block ago is closed by now
        port, _next_port = _next_port, _FIRST_PORT + (_next_port + 1 - _FIRST_PORT) % _PORT_BLOCK
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
        ports.append(port)
    return ports
