"""A ground station's socket on an in-process SITL server that the test steps itself
(lockstep period, no waiting for a peer): deterministic protocol tests over loopback UDP."""

from __future__ import annotations

import contextlib
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as ml

from mission.airframes import load_airframe
from sitl_plant.mavlink.config import SitlWireConfig
from sitl_plant.mavlink.server import SitlServer
from sitl_plant.vehicle import Vehicle


class Client:
    """A ground station's socket where the SITL sends its api link; ``send`` hands a
    message to the server and lets it answer; ``take`` reads what came back."""

    def __init__(self, server: SitlServer, sock: socket.socket) -> None:
        self.server = server
        self.sock = sock
        self.mav = ml.MAVLink(None, 255, 190)
        self.parser = ml.MAVLink(None)
        self.addr = ("127.0.0.1", server.local_ports["api"])
        self.inbox: list[Any] = []

    def send(self, msg: Any) -> None:
        self.sock.sendto(msg.pack(self.mav), self.addr)
        assert self.server.poll(2.0) > 0

    def _drain(self) -> None:
        self.sock.setblocking(False)
        try:
            while True:
                data = self.sock.recv(65535)
                self.inbox.extend(self.parser.parse_buffer(data) or [])
        except BlockingIOError:
            pass

    def take(self, *types: str) -> list[Any]:
        """The messages of ``types`` received so far (removed from the inbox)."""
        self._drain()
        wanted = [m for m in self.inbox if m.get_type() in types]
        self.inbox = [m for m in self.inbox if m.get_type() not in types]
        return wanted

    def one(self, msg_type: str) -> Any:
        got = self.take(msg_type)
        assert len(got) == 1, f"{msg_type}: {got}"
        return got[0]

    def ticks(self, seconds: float) -> None:
        """Advance the vehicle, reading as it sends (the socket buffer would overflow)."""
        for _ in range(round(seconds / 0.01)):
            self.server.tick(10_000)
            self._drain()


@contextlib.contextmanager
def stepped_sitl(
    boot_s: float = 3.0, truth_log: Path | None = None, params: dict[str, float] | None = None
) -> Iterator[Client]:
    """A ``Client`` of a fresh sih-quadx SITL (``params``: parameter overrides) stepped
    ``boot_s`` (home set by 2 s), writing ``truth_log`` if given."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        config = SitlWireConfig(
            api_port=sock.getsockname()[1], gcs_enabled=False, api_local_port=0,
            lockstep=True, lockstep_period_s=0.01,
        )  # fmt: skip
        vehicle = Vehicle(load_airframe("sih-quadx"), truth_log_path=truth_log, params=params)
        with vehicle, SitlServer(vehicle, config) as server:
            client = Client(server, sock)
            client.ticks(boot_s)
            client.take("HEARTBEAT")
            yield client
