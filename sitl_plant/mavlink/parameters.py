"""The parameter protocol: PARAM_REQUEST_LIST (paced bursts), PARAM_REQUEST_READ and
PARAM_SET, bytewise-encoded as PX4 (an INT32's bytes travel in the float field).

As PX4 v1.18 (``mavlink_parameters.cpp``, PARAM_ERROR since PX4 #25699, in the build of
the reference capture): a PARAM_SET or PARAM_REQUEST_READ of a name (or index) the
vehicle does not have is answered with PARAM_ERROR DOES_NOT_EXIST to the sender, a
PARAM_SET whose ``param_type`` is not INT32 / REAL32 with TYPE_UNSUPPORTED, and one
whose type is not the parameter's with TYPE_MISMATCH; nothing is stored then. PX4
stores any value of the right type, range or not; this vehicle refuses a value outside
the parameter's range (its loops would fly on it) and answers with the value it keeps,
which a client reads as a failed set at once (MAVSDK: ``ParamResult`` in 0.01 s)."""

from __future__ import annotations

import math
import struct
from collections import Counter, deque
from collections.abc import Callable, Iterable
from enum import IntEnum
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as ml
from pymavlink.dialects.v20.common import MAVLink_message as Message

from sitl_plant.mavlink.protocol import ParamValueBytewise, WireEvent, payload
from sitl_plant.mavlink.wire import Link, Wire
from sitl_plant.params import ParamEntry, ParamType

if TYPE_CHECKING:
    from sitl_plant.vehicle import Vehicle


class ParamError(IntEnum):
    """MAV_PARAM_ERROR (pymavlink 2.4.50 lacks the last ones)."""

    DOES_NOT_EXIST = 1
    TYPE_UNSUPPORTED = 6
    TYPE_MISMATCH = 7


def _param_raw(msg: ml.MAVLink_param_set_message) -> bytes:
    """The 4 bytes of PARAM_SET.param_value exactly as sent (first field on the wire)."""
    return (payload(msg) + b"\x00\x00\x00\x00")[:4]


class Parameters:
    """The parameter handlers of one vehicle (``handlers``); a list request is answered
    ``per_pass`` PARAM_VALUEs per link at each ``send_bursts`` (PX4 paces too)."""

    def __init__(
        self,
        vehicle: Vehicle,
        wire: Wire,
        per_pass: int,
        send_statustexts: Callable[[Iterable[tuple[int, str]]], None],
    ) -> None:
        self._vehicle = vehicle
        self._wire = wire
        self._counters: Counter[str] = wire.counters
        self._per_pass = per_pass
        self._send_statustexts = send_statustexts
        self.handlers = {
            "PARAM_REQUEST_LIST": self.on_param_request_list,
            "PARAM_REQUEST_READ": self.on_param_request_read,
            "PARAM_SET": self.on_param_set,
        }

    def pending(self) -> bool:
        """Whether a PARAM_REQUEST_LIST is still being answered on some link."""
        return any(link.param_queue for link in self._wire.links)

    def on_param_request_list(self, link: Link, msg: Any) -> None:
        if not self._wire.for_us(msg.target_system, msg.target_component):
            return
        link.param_queue = deque(range(len(self._vehicle.params)))
        self.send_bursts()

    def send_bursts(self) -> None:
        per_pass = self._per_pass
        for link in self._wire.links:
            queue = link.param_queue
            if not queue:
                continue
            params = self._vehicle.params
            for _ in range(min(per_pass, len(queue))):
                entry = params.entry(params.name_at(queue.popleft()))
                self._wire.send(link, self._param_value(entry))

    def _param_value(self, entry: ParamEntry) -> Message:
        count = len(self._vehicle.params)
        name = entry.name.encode("ascii")
        if entry.param_type == ParamType.INT32:
            raw = struct.pack("<i", int(entry.value))
            return ParamValueBytewise(name, raw, int(entry.param_type), count, entry.index)
        return ml.MAVLink_param_value_message(
            name, float(entry.value), int(entry.param_type), count, entry.index
        )

    def on_param_request_read(self, link: Link, msg: Any) -> None:
        if not self._wire.for_us(msg.target_system, msg.target_component):
            return
        params = self._vehicle.params
        try:
            if msg.param_index >= 0:
                name = params.name_at(msg.param_index)
            else:
                name = msg.param_id
                params.index_of(name)
        except (IndexError, KeyError):
            self._counters[WireEvent.PARAM_UNKNOWN] += 1
            if msg.param_index >= 0:
                self._send_error(link, msg, ParamError.DOES_NOT_EXIST, index=msg.param_index)
            else:
                self._send_error(link, msg, ParamError.DOES_NOT_EXIST, name=msg.param_id)
            return
        self._wire.send(link, self._param_value(params.entry(name)))

    def _send_error(
        self, link: Link, msg: Any, error: ParamError, name: str = "", index: int = -1
    ) -> None:
        """PARAM_ERROR to the sender (by name with index -1, or by index)."""
        reply = ml.MAVLink_param_error_message(
            msg.get_srcSystem(), msg.get_srcComponent(), name.encode("ascii", "replace"),
            index, int(error),
        )  # fmt: skip
        self._wire.send(link, reply)

    def on_param_set(self, link: Link, msg: Any) -> None:
        if not self._wire.for_us(msg.target_system, msg.target_component):
            return
        params = self._vehicle.params
        name = msg.param_id
        if name not in params:
            self._counters[WireEvent.PARAM_UNKNOWN] += 1
            self._send_statustexts([(6, f"[pm] unknown param: {name}")])
            self._send_error(link, msg, ParamError.DOES_NOT_EXIST, name=name)
            return
        if msg.param_type not in (ParamType.INT32, ParamType.REAL32):
            self._counters[WireEvent.PARAM_REFUSED] += 1
            self._send_error(link, msg, ParamError.TYPE_UNSUPPORTED, name=name)
            return
        if msg.param_type != params.param_type(name):
            self._counters[WireEvent.PARAM_REFUSED] += 1
            self._send_error(link, msg, ParamError.TYPE_MISMATCH, name=name)
            return
        raw = _param_raw(msg)
        value: float | int
        if params.param_type(name) == ParamType.INT32:
            value = struct.unpack("<i", raw)[0]  # bytewise, as PX4
            as_float = struct.unpack("<f", raw)[0]
            if (
                params.why_refused(name, value) is not None
                and math.isfinite(as_float)
                and as_float == int(as_float)
                and params.why_refused(name, int(as_float)) is None
            ):
                value = int(as_float)  # a C-cast encoding (MAVProxy's): accept it
        else:
            value = struct.unpack("<f", raw)[0]
        ok, _ = params.set(name, value)
        if not ok:
            self._counters[WireEvent.PARAM_REFUSED] += 1
        # PX4 answers with the value now stored, changed or not, on every link
        reply = self._param_value(params.entry(name))
        for out in self._wire.links:
            self._wire.send(out, reply)
