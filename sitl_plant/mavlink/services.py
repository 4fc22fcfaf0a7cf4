"""The small protocols a ground station expects an answer to: TIMESYNC, PING and MAVLink
FTP (every request NAKed). Missions are ``sitl_plant.mavlink.missions``."""

from __future__ import annotations

import struct
from collections import Counter
from typing import Any

from sitl_plant.mavlink.protocol import WireEvent
from sitl_plant.mavlink.telemetry import Telemetry
from sitl_plant.mavlink.wire import Link, Wire


class Services:
    """Their handlers (``handlers``), ``HEARTBEAT`` among them (heard, nothing to do)."""

    def __init__(self, wire: Wire, telemetry: Telemetry) -> None:
        self._wire = wire
        self._counters: Counter[str] = wire.counters
        self._telemetry = telemetry
        self.handlers = {
            "HEARTBEAT": self.on_ignore,
            "TIMESYNC": self.on_timesync,
            "PING": self.on_ping,
            "FILE_TRANSFER_PROTOCOL": self.on_file_transfer_protocol,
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

    def on_file_transfer_protocol(self, link: Link, msg: Any) -> None:
        """MAVLink FTP: no file system here; every request gets a NAK (FileNotFound)."""
        if msg.target_system not in (0, self._wire.system_id):
            self._counters[WireEvent.NOT_FOR_US] += 1
            return
        req = bytes(msg.payload)
        seq, session, opcode = struct.unpack_from("<HBB", req.ljust(4, b"\x00"))
        if opcode in (128, 129):  # an ACK / NAK is not a request
            return
        nak = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, 129, 1, opcode, 0, 0, 0)
        payload = list(nak + bytes([10])) + [0] * (251 - len(nak) - 1)
        reply = link.mav.file_transfer_protocol_encode(
            0, msg.get_srcSystem(), msg.get_srcComponent(), payload
        )
        self._wire.send(link, reply)
