"""The small protocols a ground station expects an answer to: TIMESYNC and PING. Missions
are ``sitl_plant.mavlink.missions``, MAVLink FTP ``ftp``, the log protocol ``log_service``."""

from __future__ import annotations

from typing import Any

from sitl_plant.mavlink.telemetry import Telemetry
from sitl_plant.mavlink.wire import Link, Wire


class Services:
    """Their handlers (``handlers``), ``HEARTBEAT`` among them (heard, nothing to do)."""

    def __init__(self, wire: Wire, telemetry: Telemetry) -> None:
        self._wire = wire
        self._telemetry = telemetry
        self.handlers = {
            "HEARTBEAT": self.on_ignore,
            "TIMESYNC": self.on_timesync,
            "PING": self.on_ping,
        }

    def on_ignore(self, link: Link, msg: Any) -> None:
        pass

    def on_timesync(self, link: Link, msg: Any) -> None:
        if msg.tc1 == 0:  # a request: answer with our (simulated) time in ns
            # never 0, even at boot: a tc1 of 0 is what makes a TIMESYNC a request, and the
            # peer would take our answer for one
            self._wire.send(
                link, link.mav.timesync_encode(max(self._telemetry.t_us * 1000, 1), msg.ts1)
            )

    def on_ping(self, link: Link, msg: Any) -> None:
        if msg.target_system == 0 and msg.target_component == 0:
            reply = link.mav.ping_encode(
                msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
            )
            self._wire.send(link, reply)
