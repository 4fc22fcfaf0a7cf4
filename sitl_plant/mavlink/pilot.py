"""MANUAL_CONTROL into the vehicle's sticks, decoded as PX4's MAVLink receiver decodes it
(``handle_message_manual_control``): x pitch, y roll, r yaw in [-1000, 1000] -> [-1, 1];
z throttle 0..1000 -> [-1, 1] zero-centred (PX4's backwards-compatible throttle range);
an axis out of its range stays centred. A target other than 0 or this system is
ignored."""

from __future__ import annotations

from collections import Counter
from typing import TYPE_CHECKING, Any

from sitl_plant.mavlink.protocol import WireEvent
from sitl_plant.mavlink.wire import Link, Wire

if TYPE_CHECKING:
    from sitl_plant.vehicle import Vehicle


def _axis(raw: int) -> float:
    return raw / 1000.0 if -1000 <= raw <= 1000 else 0.0


class Pilot:
    """The MANUAL_CONTROL handler (``handlers``)."""

    def __init__(self, vehicle: Vehicle, wire: Wire) -> None:
        self._vehicle = vehicle
        self._wire = wire
        self._counters: Counter[str] = wire.counters
        self.handlers = {"MANUAL_CONTROL": self.on_manual_control}

    def on_manual_control(self, link: Link, msg: Any) -> None:
        if msg.target not in (0, self._wire.system_id):
            self._counters[WireEvent.NOT_FOR_US] += 1
            return
        pitch, roll, yaw = _axis(msg.x), _axis(msg.y), _axis(msg.r)
        throttle = msg.z / 500.0 - 1.0 if 0 <= msg.z <= 1000 else 0.0
        self._vehicle.set_manual_control(roll, pitch, yaw, throttle)
