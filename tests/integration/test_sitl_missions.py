"""The mission protocol over loopback UDP with pymavlink, against an in-process SITL
server stepped by the test (deterministic: the vehicle only moves on ``tick``): upload
and download of mission, fence and rally lists, PX4's answers to the protocol's edges,
MISSION_START and the items reached in flight."""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as ml

from sitl_plant.mavlink.protocol import WireEvent
from sitl_plant.modes import custom_mode
from tests.helpers.sitl_client import Client, stepped_sitl

pytestmark = pytest.mark.integration

REL = ml.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
MISSION, FENCE, RALLY = 0, 1, 2
AUTO_MISSION = custom_mode(4, 4)
AUTO_RTL = custom_mode(4, 5)


@pytest.fixture
def client() -> Iterator[Client]:
    with stepped_sitl() as c:
        yield c


def wp(c: Client, seq: int, north: float, east: float, alt: float = 10.0, **kw: Any) -> Any:
    lat, lon, _ = c.server.vehicle.lat_lon_alt((north, east, 0.0))
    fields = dict(frame=REL, command=ml.MAV_CMD_NAV_WAYPOINT, p1=0.0, p2=2.0, mission_type=0)
    fields.update(kw)
    return ml.MAVLink_mission_item_int_message(
        1, 1, seq, fields["frame"], fields["command"], 0, 1, fields["p1"], fields["p2"], 0.0,
        math.nan, round(lat * 1e7), round(lon * 1e7), alt, fields["mission_type"],
    )  # fmt: skip


def upload(c: Client, items: list[Any], mission_type: int = MISSION) -> Any:
    """Upload as a ground station does; returns the final MISSION_ACK."""
    c.send(ml.MAVLink_mission_count_message(1, 1, len(items), mission_type))
    for it in items:
        req = c.one("MISSION_REQUEST_INT")
        assert (req.seq, req.mission_type) == (it.seq, mission_type)
        c.send(it)
    return c.one("MISSION_ACK")


def download(c: Client, mission_type: int = MISSION) -> tuple[Any, list[Any]]:
    c.send(ml.MAVLink_mission_request_list_message(1, 1, mission_type))
    count = c.one("MISSION_COUNT")
    items = []
    for seq in range(count.count):
        c.send(ml.MAVLink_mission_request_int_message(1, 1, seq, mission_type))
        items.append(c.one("MISSION_ITEM_INT"))
    c.send(ml.MAVLink_mission_ack_message(1, 1, 0, mission_type))
    return count, items


def test_that_an_uploaded_mission_downloads_as_sent(client):
    c = client
    items = [wp(c, 0, 0, 0), wp(c, 1, 20, 5, 12.5, p1=3.0), wp(c, 2, -4, 9)]
    ack = upload(c, items)
    assert (ack.type, ack.mission_type) == (ml.MAV_MISSION_ACCEPTED, MISSION)
    count, got = download(c)
    assert count.count == 3
    for sent, back in zip(items, got, strict=True):
        assert (back.seq, back.frame, back.command, back.x, back.y) == (
            sent.seq, sent.frame, sent.command, sent.x, sent.y,
        )  # fmt: skip
        assert (back.param1, back.param2, back.z) == pytest.approx(
            (sent.param1, sent.param2, sent.z)
        )
    assert [b.current for b in got] == [1, 0, 0]


def test_that_fence_and_rally_lists_are_kept_apart_and_clear_all_clears_every_list(client):
    c = client
    lat, lon, _ = c.server.vehicle.lat_lon_alt((0.0, 0.0, 0.0))
    circle = ml.MAVLink_mission_item_int_message(
        1, 1, 0, ml.MAV_FRAME_GLOBAL_INT, ml.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 0, 1,
        50.0, 0, 0, 0, round(lat * 1e7), round(lon * 1e7), 0, FENCE,
    )  # fmt: skip
    rally = wp(c, 0, 5, 5, command=ml.MAV_CMD_NAV_RALLY_POINT, mission_type=RALLY)
    assert upload(c, [wp(c, 0, 0, 0), wp(c, 1, 9, 9)]).type == ml.MAV_MISSION_ACCEPTED
    assert upload(c, [circle], FENCE).type == ml.MAV_MISSION_ACCEPTED
    assert upload(c, [rally], RALLY).type == ml.MAV_MISSION_ACCEPTED
    assert [download(c, t)[0].count for t in (MISSION, FENCE, RALLY)] == [2, 1, 1]
    assert download(c, FENCE)[1][0].param1 == 50.0
    c.send(ml.MAVLink_mission_clear_all_message(1, 1, FENCE))
    assert c.one("MISSION_ACK").mission_type == FENCE
    assert [download(c, t)[0].count for t in (MISSION, FENCE, RALLY)] == [2, 0, 1]
    c.send(ml.MAVLink_mission_clear_all_message(1, 1, ml.MAV_MISSION_TYPE_ALL))
    assert c.one("MISSION_ACK").type == ml.MAV_MISSION_ACCEPTED
    assert [download(c, t)[0].count for t in (MISSION, FENCE, RALLY)] == [0, 0, 0]


def test_that_a_count_of_zero_clears_and_too_many_items_is_no_space(client):
    c = client
    upload(c, [wp(c, 0, 0, 0)])
    c.send(ml.MAVLink_mission_count_message(1, 1, 0, MISSION))
    assert c.one("MISSION_ACK").type == ml.MAV_MISSION_ACCEPTED
    assert download(c)[0].count == 0
    c.send(ml.MAVLink_mission_count_message(1, 1, 65, FENCE))
    assert c.one("MISSION_ACK").type == ml.MAV_MISSION_NO_SPACE


@pytest.mark.parametrize(
    ("changes", "result"),
    [
        ({"command": ml.MAV_CMD_CONDITION_YAW, "frame": ml.MAV_FRAME_MISSION},
         ml.MAV_MISSION_UNSUPPORTED),
        ({"frame": ml.MAV_FRAME_LOCAL_NED}, ml.MAV_MISSION_UNSUPPORTED_FRAME),
        ({"command": ml.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION}, ml.MAV_MISSION_ERROR),
    ],
)  # fmt: skip
def test_that_an_item_px4_cannot_store_ends_the_upload_with_its_reason(client, changes, result):
    c = client
    c.send(ml.MAVLink_mission_count_message(1, 1, 2, MISSION))
    c.one("MISSION_REQUEST_INT")
    c.send(wp(c, 0, 0, 0, **changes))
    assert c.one("MISSION_ACK").type == result
    assert c.take("MISSION_REQUEST_INT") == []
    assert download(c)[0].count == 0  # the old list stays


def test_that_a_polygon_of_two_vertices_is_refused(client):
    c = client
    vertex = {"command": ml.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, "p1": 2.0,
              "mission_type": FENCE, "frame": ml.MAV_FRAME_GLOBAL_INT}  # fmt: skip
    c.send(ml.MAVLink_mission_count_message(1, 1, 2, FENCE))
    c.one("MISSION_REQUEST_INT")
    c.send(wp(c, 0, 0, 0, **vertex))
    assert c.one("MISSION_ACK").type == ml.MAV_MISSION_ERROR


def test_that_an_item_out_of_sequence_is_ignored_and_the_request_repeated(client):
    c = client
    c.send(ml.MAVLink_mission_count_message(1, 1, 2, MISSION))
    assert c.one("MISSION_REQUEST_INT").seq == 0
    c.send(wp(c, 1, 5, 5))  # seq 1 before seq 0
    assert c.take("MISSION_ACK", "MISSION_REQUEST_INT") == []
    c.ticks(0.3)  # PX4 asks again after 250 ms
    assert [r.seq for r in c.take("MISSION_REQUEST_INT")] == [0]
    c.send(wp(c, 0, 0, 0))
    assert c.one("MISSION_REQUEST_INT").seq == 1
    c.send(wp(c, 1, 5, 5))
    assert c.one("MISSION_ACK").type == ml.MAV_MISSION_ACCEPTED
    c.send(wp(c, 1, 5, 5))  # the last item again (our ACK lost): the ACK again
    assert c.one("MISSION_ACK").type == ml.MAV_MISSION_ACCEPTED


def test_that_a_stalled_upload_times_out_after_five_seconds(client):
    c = client
    c.send(ml.MAVLink_mission_count_message(1, 1, 3, MISSION))
    c.ticks(5.2)
    texts = [m.text for m in c.take("STATUSTEXT")]
    assert "Operation timeout\t" in texts
    retries = c.take("MISSION_REQUEST_INT")
    assert 1 + 5.0 / 0.25 - 2 <= len(retries) <= 1 + 5.0 / 0.25  # every 250 ms until then
    c.send(ml.MAVLink_mission_count_message(1, 1, 1, MISSION))  # a new transfer may start
    assert c.one("MISSION_REQUEST_INT").seq == 0


def test_that_partial_lists_are_ignored_as_px4_has_no_handler(client):
    c = client
    upload(c, [wp(c, 0, 0, 0), wp(c, 1, 3, 3)])
    before = c.server.counters[WireEvent.IGNORED]
    c.send(ml.MAVLink_mission_write_partial_list_message(1, 1, 1, 1, MISSION))
    assert c.server.counters[WireEvent.IGNORED] == before + 1
    assert c.take("MISSION_ACK", "MISSION_REQUEST_INT", "MISSION_REQUEST") == []


def test_that_mission_start_flies_the_mission_reporting_current_and_reached_items(client):
    c = client
    c.send(ml.MAVLink_command_long_message(1, 1, ml.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0))
    assert c.one("COMMAND_ACK").result == ml.MAV_RESULT_DENIED  # no mission yet
    rtl = ml.MAVLink_mission_item_int_message(
        1, 1, 2, ml.MAV_FRAME_MISSION, ml.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 1, 0, 0, 0, 0, 0, 0, 0,
        MISSION,
    )  # fmt: skip
    upload(c, [wp(c, 0, 0, 0, 5.0), wp(c, 1, 12, 0, 5.0), rtl])
    c.send(ml.MAVLink_command_long_message(1, 1, ml.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0))
    assert c.one("COMMAND_ACK").result == ml.MAV_RESULT_ACCEPTED
    c.ticks(1.5)
    beat = c.take("HEARTBEAT")[-1]
    assert beat.custom_mode == AUTO_MISSION and beat.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED
    reached, currents, rtl_seen = [], [], False
    for _ in range(60):
        c.ticks(1.0)
        reached += [m.seq for m in c.take("MISSION_ITEM_REACHED")]
        currents += [(m.seq, m.mission_state) for m in c.take("MISSION_CURRENT")]
        rtl_seen |= any(m.custom_mode == AUTO_RTL for m in c.take("HEARTBEAT"))
        if not c.server.vehicle.status.armed:
            break
    assert reached == [0, 1, 2]
    assert (1, ml.MISSION_STATE_ACTIVE) in currents
    assert rtl_seen and not c.server.vehicle.status.armed
