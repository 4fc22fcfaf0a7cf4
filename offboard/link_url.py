"""A link URL's forms and the mavutil device each names, without pymavlink: a mission
file's ``connect:`` is checked where nothing is opened (and the SITL, which reads
airframes and missions, does not load mavutil for it).

``udpin://host:port`` (listen), ``udpout://host:port`` (send first), ``udp://`` (as
MAVSDK: listen; empty host = all interfaces), ``tcp://host:port``,
``serial:///dev/ttyX:baud``.
"""

from __future__ import annotations


def mavutil_address(url: str) -> tuple[str, int | None]:
    """``(device, baud)`` for mavutil from one of our URL forms; ValueError otherwise."""
    forms = "udpin://, udpout://, udp://, tcp:// or serial://"
    scheme, sep, rest = url.partition("://")
    if not sep:
        raise ValueError(f"link URL {url!r}: expected {forms}")
    if scheme == "serial":
        device, _, baud = rest.rpartition(":")
        if not device or not baud.isdigit():
            raise ValueError(f"link URL {url!r}: expected serial:///dev/ttyX:baud")
        return device, int(baud)
    host, _, port = rest.rpartition(":")
    # a listening end may take port 0: the kernel picks a free one (MavLink.local_port)
    lowest = 0 if scheme in ("udpin", "udp") else 1
    if not port.isdigit() or not lowest <= int(port) < 65536:
        raise ValueError(f"link URL {url!r}: expected {scheme}://host:port")
    if scheme in ("udpin", "udp"):
        return f"udpin:{host or '0.0.0.0'}:{port}", None
    if scheme in ("udpout", "tcp"):
        return f"{scheme}:{host or '127.0.0.1'}:{port}", None
    raise ValueError(f"link URL {url!r}: unknown scheme {scheme!r}, expected {forms}")
