"""The kernel's table of UDP sockets (``/proc/net/udp``, Linux): what a receiving socket
has queued and dropped, read from outside the process that owns it."""

from __future__ import annotations

from typing import NamedTuple


class UdpSocketRow(NamedTuple):
    rx_queue_bytes: int  # received, not yet read by the owner
    drops: int  # datagrams the kernel dropped at this socket (buffer full)


def udp_socket_row(port: int) -> UdpSocketRow | None:
    """The row of the UDP socket bound to ``port`` on IPv4 (None: no such socket)."""
    with open("/proc/net/udp") as table:
        for line in table.read().splitlines()[1:]:
            fields = line.split()
            if int(fields[1].rsplit(":", 1)[1], 16) == port:
                return UdpSocketRow(int(fields[4].split(":")[1], 16), int(fields[-1]))
    return None
