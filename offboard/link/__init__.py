"""The offboard side's MAVLink link: the only ``offboard`` package that imports pymavlink.

A transport (:mod:`offboard.link.transport`: the connection, the vehicle's ids and
address, signing, decoding into plain events) and the protocol services layered on it,
one module each: commands, parameters, streams, setpoint encoding, time sync.
:class:`MavLink` is all of them over one connection. No pymavlink object leaves the
package.

MAVLink 2 signing (:class:`LinkSigning`, ``docs/signing.md``): everything we send is
signed; every frame received is checked before it is used. Wrongly signed and replayed
frames are always dropped; unsigned ones too unless ``require_signed`` is off. Drops are
counted by reason (``unsigned``, ``bad_signature``, ``replayed``).
"""

from __future__ import annotations

from typing import Any

from offboard.link.messages import (
    MAV_RESULT_ACCEPTED,
    CommandAck,
    Event,
    GlobalPosition,
    Heartbeat,
    LandedState,
    LinkEvent,
    ParamValue,
    StateUpdate,
    StatusText,
    VehicleCommand,
    result_name,
)
from offboard.link.parameters import ParameterService
from offboard.link.setpoint_encoding import SetpointService
from offboard.link.signing import LinkSigning
from offboard.link.streams import STATE_PAIR_STREAMS, UNUSED_STREAMS, StreamService
from offboard.link.timesync import TimeSyncService

__all__ = [
    "MAV_RESULT_ACCEPTED",
    "STATE_PAIR_STREAMS",
    "UNUSED_STREAMS",
    "CommandAck",
    "Event",
    "GlobalPosition",
    "Heartbeat",
    "LandedState",
    "LinkEvent",
    "LinkSigning",
    "MavLink",
    "ParamValue",
    "StateUpdate",
    "StatusText",
    "VehicleCommand",
    "result_name",
]


class MavLink(StreamService, ParameterService, SetpointService, TimeSyncService):
    """One MAVLink connection to one vehicle with every service
    (``MavLink(url, estimator, *, system_id, tlog_path, clock, signing)``)."""

    def link_figures(self) -> dict[str, Any]:
        rtt = sorted(self.timesync_rtt_s)
        signing = self.signing
        return {
            "url": self.url,
            "signing": {
                "enabled": signing is not None,
                "require_signed_telemetry": signing is not None and signing.require_signed,
                "link_id": None if signing is None else signing.link_id,
            },
            "counters": {event.value: self.counters[event] for event in LinkEvent},
            "setpoints_sent": self.sent_setpoints,
            "timesync_rtt_ms_median": 1e3 * rtt[len(rtt) // 2] if rtt else None,
            "timesync_samples": len(rtt),
            "timesync_offset_s": None
            if self.timesync_offset_ns is None
            else self.timesync_offset_ns * 1e-9,
        }
