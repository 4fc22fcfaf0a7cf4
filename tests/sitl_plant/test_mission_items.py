"""The stored lists' checks and the fence list's shapes (PX4's inclusion / exclusion
rule), without a vehicle."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as ml

from sitl_plant.mission_items import (
    MissionItem,
    MissionResult,
    MissionStore,
    MissionType,
    check_item,
    fence_shapes,
    inside_fence,
)

GLOBAL = ml.MAV_FRAME_GLOBAL_INT
POLY_IN = ml.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
POLY_OUT = ml.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
CIRCLE_IN = ml.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION


def fence_item(seq: int, command: int, north: float, east: float, p1: float) -> MissionItem:
    # 1 deg * 1e-7 per metre in this test's own projection (to_ned below)
    return MissionItem(seq, GLOBAL, command, 0, 1, p1, 0, 0, 0, north * 1e7, east * 1e7, 0, 1)


def to_ned(lat: float, lon: float) -> tuple[float, float]:
    return lat, lon


def square(seq0: int, command: int, half: float, centre=(0.0, 0.0)) -> list[MissionItem]:
    n, e = centre
    corners = [
        (n - half, e - half),
        (n - half, e + half),
        (n + half, e + half),
        (n + half, e - half),
    ]
    return [fence_item(seq0 + i, command, cn, ce, 4) for i, (cn, ce) in enumerate(corners)]


def test_that_a_point_must_be_inside_every_inclusion_and_outside_every_exclusion():
    items = [*square(0, POLY_IN, 50.0), fence_item(4, CIRCLE_IN, 40.0, 0.0, 30.0),
             *square(5, POLY_OUT, 5.0, centre=(30.0, 0.0))]  # fmt: skip
    shapes = fence_shapes(items, to_ned)
    assert [(s.inclusion, len(s.points_ne_m)) for s in shapes] == [(True, 4), (True, 1), (False, 4)]
    assert inside_fence(shapes, 20.0, 0.0)  # in the square and the circle
    assert not inside_fence(shapes, -20.0, 0.0)  # in the square, not in the circle
    assert not inside_fence(shapes, 30.0, 1.0)  # in both, but in the exclusion square
    assert not inside_fence(shapes, 60.0, 0.0)  # in the circle, outside the square
    assert inside_fence((), 1e6, 1e6)  # no fence


def test_that_items_px4_does_not_store_are_refused_with_its_reasons():
    wp = MissionItem(0, ml.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, ml.MAV_CMD_NAV_WAYPOINT, 0, 1,
                     0, 0, 0, 0, 1, 1, 10)  # fmt: skip
    assert check_item(wp, MissionType.MISSION) is MissionResult.ACCEPTED
    local = MissionItem(
        0, ml.MAV_FRAME_LOCAL_NED, ml.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, 1, 1, 1
    )
    assert check_item(local, MissionType.MISSION) is MissionResult.UNSUPPORTED_FRAME
    yaw = MissionItem(0, ml.MAV_FRAME_MISSION, ml.MAV_CMD_CONDITION_YAW, 0, 1, 90, 0, 0, 0, 0, 0, 0)
    assert check_item(yaw, MissionType.MISSION) is MissionResult.UNSUPPORTED
    vertex = fence_item(0, POLY_IN, 0, 0, 2)
    assert check_item(vertex, MissionType.FENCE) is MissionResult.ERROR  # < 3 vertices
    assert check_item(vertex, MissionType.MISSION) is MissionResult.ERROR


def test_that_a_new_mission_bumps_the_version_and_clear_all_empties_every_list():
    store = MissionStore()
    wp = MissionItem(0, ml.MAV_FRAME_GLOBAL_INT, ml.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, 1, 1, 1)
    crc = store.replace(MissionType.MISSION, [wp], 0)
    assert crc != 0 and store.version == 1
    assert store.replace(MissionType.MISSION, [wp], 0) == crc  # same items, same id
    store.replace(MissionType.RALLY, [wp], 0)
    store.clear(MissionType.ALL)
    assert all(
        not store.items(t) for t in (MissionType.MISSION, MissionType.FENCE, MissionType.RALLY)
    )
