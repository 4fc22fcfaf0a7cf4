"""The MAVLink mission protocol as PX4 v1.18's ``MavlinkMissionManager`` runs it, for the
mission, fence and rally lists (``mission_type``):

- upload: MISSION_COUNT -> MISSION_REQUEST_INT (MISSION_REQUEST after a float-mode
  item) for each seq -> MISSION_ACK ACCEPTED with the list's opaque id once the last item
  is stored. A count of 0 clears the list (ACCEPTED at once); a count above the list's
  size is NO_SPACE; an item out of sequence is ignored (its request is re-sent after
  250 ms); an item PX4 cannot store ends the transfer with its reason
  (``mission_items.check_item``); the last item again after the ACK gets the ACK again;
  a MISSION_COUNT again before the first item restarts, after it is ERROR ("Busy");
- download: MISSION_REQUEST_LIST -> MISSION_COUNT (with the opaque id) ->
  MISSION_REQUEST_INT / MISSION_REQUEST for each seq, answered with MISSION_ITEM_INT /
  MISSION_ITEM (the current item flagged) -> the client's MISSION_ACK; a request for
  the item before the expected one is answered again, another is ERROR;
- MISSION_CLEAR_ALL (ALL clears the three), MISSION_SET_CURRENT, and 5 s without a
  message ends a transfer ("Operation timeout");
- MISSION_WRITE_PARTIAL_LIST and MISSION_REQUEST_PARTIAL_LIST have no handler in PX4:
  ignored here too;
- MISSION_ITEM_REACHED when the navigator reaches an item, MISSION_CURRENT when the
  current item changes (and at 1 Hz, as a telemetry stream).

One transfer at a time over both links, as PX4's ``_transfer_in_progress``. Times are
the vehicle's (simulated) microseconds.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable
from enum import Enum
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as ml

from sitl_plant import nav_commands
from sitl_plant.mavlink.telemetry import Telemetry
from sitl_plant.mavlink.wire import Link, Wire
from sitl_plant.mission_items import (
    GLOBAL_FRAMES,
    MAX_ITEMS,
    MissionItem,
    MissionResult,
    MissionType,
    check_item,
)

if TYPE_CHECKING:
    from sitl_plant.vehicle import Vehicle

RETRY_US = 250_000  # PX4's MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT
TIMEOUT_US = 5_000_000  # PX4's MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT


class _State(Enum):
    IDLE = "idle"
    GETLIST = "getlist"  # receiving an upload
    SENDLIST = "sendlist"  # sending a download


def item_from_message(msg: Any) -> MissionItem:
    """A MISSION_ITEM_INT or MISSION_ITEM as stored (a float item's degrees scaled)."""
    x, y = msg.x, msg.y
    if msg.get_type() == "MISSION_ITEM" and msg.frame in GLOBAL_FRAMES:
        x, y = x * 1e7, y * 1e7
    return MissionItem(
        msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1,
        msg.param2, msg.param3, msg.param4, float(x), float(y), msg.z,
        getattr(msg, "mission_type", 0),
    )  # fmt: skip


class Missions:
    """The mission protocol's handlers (``handlers``) for one vehicle; ``after_step``
    once per vehicle step (retries, timeouts, MISSION_ITEM_REACHED, MISSION_CURRENT)."""

    def __init__(
        self,
        vehicle: Vehicle,
        wire: Wire,
        telemetry: Telemetry,
        send_statustexts: Callable[[Iterable[tuple[int, str]]], None],
    ) -> None:
        self._vehicle = vehicle
        self._nav = vehicle.navigator
        self._wire = wire
        self._counters: Counter[str] = wire.counters
        self._telemetry = telemetry
        self._send_statustexts = send_statustexts
        self._state = _State.IDLE
        self._type = MissionType.MISSION
        self._int_mode = True
        self._partner: tuple[Link, int, int] | None = None
        self._seq = 0  # the transfer's next seq
        self._count = 0
        self._received: list[MissionItem] = []
        self._current = -1  # the upload's item flagged current
        self._last_crc = 0  # the last upload's opaque id (for a repeated last item)
        self._last_sent_us = -1
        self._last_recv_us = -1
        self._current_sent: tuple[int, int] | None = None
        self.handlers = {
            "MISSION_COUNT": self.on_mission_count,
            "MISSION_ITEM_INT": self.on_mission_item,
            "MISSION_ITEM": self.on_mission_item,
            "MISSION_REQUEST_LIST": self.on_mission_request_list,
            "MISSION_REQUEST_INT": self.on_mission_request,
            "MISSION_REQUEST": self.on_mission_request,
            "MISSION_ACK": self.on_mission_ack,
            "MISSION_CLEAR_ALL": self.on_mission_clear_all,
            "MISSION_SET_CURRENT": self.on_mission_set_current,
        }

    # -- helpers ----------------------------------------------------------------------

    @property
    def _now_us(self) -> int:
        return self._telemetry.t_us

    def _critical(self, text: str) -> None:
        self._send_statustexts([(2, text + "\t")])

    def _is_partner(self, link: Link, msg: Any) -> bool:
        p = self._partner
        return (
            p is not None
            and p[0] is link
            and (p[1], p[2])
            == (
                msg.get_srcSystem(),
                msg.get_srcComponent(),
            )
        )

    def _ack(self, link: Link, sysid: int, compid: int, result: int, opaque_id: int = 0) -> None:
        msg = ml.MAVLink_mission_ack_message(sysid, compid, int(result), int(self._type))
        msg.opaque_id = opaque_id  # MAVLink 2 extension pymavlink 2.4.50 does not pack
        self._wire.send(link, msg)

    def _ack_partner(self, result: int, opaque_id: int = 0) -> None:
        assert self._partner is not None
        link, sysid, compid = self._partner
        self._ack(link, sysid, compid, result, opaque_id)

    def _idle(self) -> None:
        self._state = _State.IDLE

    def _request(self) -> None:
        assert self._partner is not None
        link, sysid, compid = self._partner
        t = int(self._type)
        if self._int_mode:
            msg = ml.MAVLink_mission_request_int_message(sysid, compid, self._seq, t)
        else:
            msg = ml.MAVLink_mission_request_message(sysid, compid, self._seq, t)
        self._last_sent_us = self._now_us
        self._wire.send(link, msg)

    def _heard(self) -> None:
        self._last_recv_us = self._now_us

    # -- upload -----------------------------------------------------------------------

    def on_mission_count(self, link: Link, msg: Any) -> None:
        if not self._wire.for_us(msg.target_system, msg.target_component):
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if self._state is _State.GETLIST:
            self._heard()
            if not self._is_partner(link, msg):
                self._ack(link, *src, MissionResult.ERROR)
            elif self._seq == 0:
                self._request()  # our first request was lost: again
            else:
                self._critical("WPM: REJ. CMD: Busy")
                self._ack_partner(MissionResult.ERROR)
            return
        if self._state is not _State.IDLE:
            self._critical("WPM: IGN MISSION_COUNT: Busy")
            self._ack(link, *src, MissionResult.ERROR)
            return
        self._heard()
        self._partner = (link, *src)
        try:
            self._type = MissionType(getattr(msg, "mission_type", 0))
        except ValueError:
            self._ack(link, *src, MissionResult.INVALID)
            return
        if self._type not in MAX_ITEMS:
            self._ack(link, *src, MissionResult.INVALID)
            return
        if msg.count > MAX_ITEMS[self._type]:
            self._ack(link, *src, MissionResult.NO_SPACE)
            return
        if msg.count == 0:
            self._nav.store.clear(self._type)
            self._ack(link, *src, MissionResult.ACCEPTED)
            return
        self._state = _State.GETLIST
        self._seq, self._count = 0, msg.count
        self._received, self._current = [], -1
        self._request()

    def on_mission_item(self, link: Link, msg: Any) -> None:
        if not self._wire.for_us(msg.target_system, msg.target_component):
            return
        if not self._is_partner(link, msg):
            self._critical("REJ. MIS ITEM: partner id mismatch")
            return
        self._int_mode = msg.get_type() == "MISSION_ITEM_INT"
        if getattr(msg, "mission_type", 0) != self._type:
            self._ack_partner(MissionResult.ERROR)
            return
        if self._state is _State.IDLE:
            if self._seq == msg.seq + 1:  # the last item again: our ACK was lost
                self._ack_partner(MissionResult.ACCEPTED, self._last_crc)
            else:
                self._critical("IGN MISSION_ITEM: No transfer")
                self._ack_partner(MissionResult.ERROR)
            return
        if self._state is not _State.GETLIST:
            self._critical("IGN MISSION_ITEM: Busy")
            self._ack_partner(MissionResult.ERROR)
            return
        self._heard()
        if msg.seq != self._seq:
            return  # out of sequence: ignored (the request is re-sent)
        item = item_from_message(msg)
        result = check_item(item, self._type)
        if result is not MissionResult.ACCEPTED:
            if result is not MissionResult.ERROR:
                self._critical("IGN MISSION_ITEM: Invalid item")
            self._ack_partner(result)
            self._idle()
            return
        self._received.append(item)
        if msg.current:
            self._current = msg.seq
        self._seq = msg.seq + 1
        if self._seq < self._count:
            self._request()
            return
        self._idle()
        self._last_crc = self._nav.store.replace(self._type, self._received, self._current)
        self._ack_partner(MissionResult.ACCEPTED, self._last_crc)

    # -- download ---------------------------------------------------------------------

    def on_mission_request_list(self, link: Link, msg: Any) -> None:
        if not self._wire.for_us(msg.target_system, msg.target_component):
            return
        mission_type = getattr(msg, "mission_type", 0)
        if self._state is _State.SENDLIST and self._seq == self._count:
            self._idle()  # all sent, the client's ACK lost: a new request may start
        same = self._state is _State.SENDLIST and self._is_partner(link, msg)
        if not (self._state is _State.IDLE or (same and mission_type == self._type)):
            self._send_statustexts([(6, "Mission download request ignored, already active\t")])
            return
        if mission_type not in {int(t) for t in MAX_ITEMS}:
            return
        self._heard()
        self._state = _State.SENDLIST
        self._type = MissionType(mission_type)
        self._partner = (link, msg.get_srcSystem(), msg.get_srcComponent())
        stored = self._nav.store.lists[self._type]
        self._seq, self._count = 0, len(stored.items)
        reply = ml.MAVLink_mission_count_message(
            msg.get_srcSystem(), msg.get_srcComponent(), self._count, mission_type
        )
        reply.opaque_id = stored.crc32
        self._last_sent_us = self._now_us
        self._wire.send(link, reply)

    def on_mission_request(self, link: Link, msg: Any) -> None:
        if not self._wire.for_us(msg.target_system, msg.target_component):
            return
        self._int_mode = msg.get_type() == "MISSION_REQUEST_INT"
        if not self._is_partner(link, msg):
            if self._state is not _State.IDLE:
                self._critical("WPM: REJ. CMD: partner id mismatch")
            return
        if self._state is _State.IDLE:
            return  # PX4: silently (some OSDs ask without a transfer)
        if self._state is not _State.SENDLIST:
            self._critical("WPM: REJ. CMD: Busy")
            return
        if getattr(msg, "mission_type", 0) != self._type:
            return
        self._heard()
        items = self._nav.store.items(self._type)
        if msg.seq == self._seq and self._seq < self._count:
            self._seq += 1
        elif msg.seq != self._seq - 1 or msg.seq >= len(items):
            self._idle()
            self._ack_partner(MissionResult.ERROR)
            self._critical("WPM: REJ. CMD: Req. WP was unexpected")
            return
        self._send_item(link, msg, items[msg.seq])

    def _send_item(self, link: Link, msg: Any, it: MissionItem) -> None:
        current = int(self._type is MissionType.MISSION and it.seq == self._nav.store.current_seq)
        args = (
            msg.get_srcSystem(), msg.get_srcComponent(), it.seq, it.frame, it.command, current,
            it.autocontinue, it.param1, it.param2, it.param3, it.param4,
        )  # fmt: skip
        if self._int_mode:
            out: Any = ml.MAVLink_mission_item_int_message(
                *args, round(it.x), round(it.y), it.z, int(self._type)
            )
        else:
            scale = 1e-7 if it.frame in GLOBAL_FRAMES else 1.0
            out = ml.MAVLink_mission_item_message(
                *args, it.x * scale, it.y * scale, it.z, int(self._type)
            )
        self._last_sent_us = self._now_us
        self._wire.send(link, out)

    def on_mission_ack(self, link: Link, msg: Any) -> None:
        if not self._wire.for_us(msg.target_system, msg.target_component):
            return
        if not self._is_partner(link, msg):
            self._critical("REJ. WP CMD: partner id mismatch")
            return
        mission_type = getattr(msg, "mission_type", 0)
        if self._state is _State.SENDLIST and mission_type == self._type:
            self._heard()
            self._idle()
        elif self._state is _State.GETLIST:
            if msg.type == MissionResult.UNSUPPORTED:
                self._int_mode = not self._int_mode  # the other encoding, then
                self._request()
            elif msg.type == MissionResult.OPERATION_CANCELLED:
                self._idle()

    # -- the rest ---------------------------------------------------------------------

    def on_mission_clear_all(self, link: Link, msg: Any) -> None:
        if not self._wire.for_us(msg.target_system, msg.target_component):
            return
        if self._state is not _State.IDLE:
            self._critical("WPM: IGN CLEAR CMD: Busy")
            return
        mission_type = getattr(msg, "mission_type", 0)
        try:
            kind = MissionType(mission_type)
        except ValueError:
            return  # PX4: "mission type not handled", no answer
        self._type = kind
        self._nav.store.clear(kind)
        self._ack(link, msg.get_srcSystem(), msg.get_srcComponent(), MissionResult.ACCEPTED)

    def on_mission_set_current(self, link: Link, msg: Any) -> None:
        if not self._wire.for_us(msg.target_system, msg.target_component):
            return
        if self._state is not _State.IDLE:
            self._critical("WPM: IGN WP CURR CMD: Busy")
            return
        if nav_commands.set_mission_current(self._vehicle, float(msg.seq)).accepted:
            self._send_current()
        else:
            self._critical("WPM: WP CURR CMD: Not in list")

    def msg_mission_current(self) -> Any:
        """MISSION_CURRENT now (the telemetry stream's encoder too)."""
        seq, total, state, mode = self._nav.mission_current(self._vehicle.nav_state)
        return ml.MAVLink_mission_current_message(seq, total, int(state), int(mode))

    def _send_current(self) -> None:
        msg = self.msg_mission_current()
        self._current_sent = (msg.seq, msg.mission_state)
        self._wire.send_all(msg)

    def after_step(self) -> None:
        """Retries and timeouts, MISSION_ITEM_REACHED, MISSION_CURRENT on a change."""
        now = self._now_us
        if self._state is _State.GETLIST and now - self._last_sent_us > RETRY_US:
            self._request()
        elif self._state is not _State.IDLE and now - self._last_recv_us > TIMEOUT_US:
            self._critical("Operation timeout")
            self._idle()
        for seq in self._nav.pop_reached():
            self._wire.send_all(ml.MAVLink_mission_item_reached_message(seq))
        seq, _, state, _ = self._nav.mission_current(self._vehicle.nav_state)
        if self._current_sent is not None and self._current_sent != (seq, state):
            self._send_current()
        elif self._current_sent is None:
            self._current_sent = (seq, state)
