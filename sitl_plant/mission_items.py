"""Mission, fence and rally lists as PX4's dataman keeps them, and the geofence they
define. Pure data: the MAVLink transfer is ``sitl_plant.mavlink.missions``, the flying
``sitl_plant.navigator``.

An item is stored in its wire form (``MISSION_ITEM_INT``'s fields), so that a download
returns what was uploaded. What PX4 v1.18's ``parse_mavlink_mission_item`` accepts, and
so this module: global frames (``GLOBAL``, ``GLOBAL_RELATIVE_ALT`` and their ``_INT``
forms) for the items with a position, ``MAV_FRAME_MISSION`` for the others (DO_* and
CONDITION_*, RTL); another frame is ``MAV_MISSION_UNSUPPORTED_FRAME``, another command
``MAV_MISSION_UNSUPPORTED``; a fence item in a mission (or the reverse) is
``MAV_MISSION_ERROR``; a polygon of fewer than 3 vertices too.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import IntEnum

from pymavlink.dialects.v20 import common as ml


class MissionType(IntEnum):
    """MAV_MISSION_TYPE."""

    MISSION = 0
    FENCE = 1
    RALLY = 2
    ALL = 255


class MissionResult(IntEnum):
    """MAV_MISSION_RESULT (MISSION_ACK.type)."""

    ACCEPTED = 0
    ERROR = 1
    UNSUPPORTED_FRAME = 2
    UNSUPPORTED = 3
    NO_SPACE = 4
    INVALID = 5
    INVALID_PARAM1 = 6
    OPERATION_CANCELLED = 15


# PX4's dataman sizes (DM_KEY_*_MAX): the mission size is a build option (500 on SITL)
MAX_ITEMS = {MissionType.MISSION: 500, MissionType.FENCE: 64, MissionType.RALLY: 32}

GLOBAL_FRAMES = frozenset(
    {
        ml.MAV_FRAME_GLOBAL,
        ml.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        ml.MAV_FRAME_GLOBAL_INT,
        ml.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    }
)
RELATIVE_FRAMES = frozenset(
    {ml.MAV_FRAME_GLOBAL_RELATIVE_ALT, ml.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
)

# the commands PX4 accepts with a position (global frame) ...
POSITION_COMMANDS = frozenset(
    {
        ml.MAV_CMD_NAV_WAYPOINT,
        ml.MAV_CMD_NAV_LOITER_UNLIM,
        ml.MAV_CMD_NAV_LOITER_TIME,
        ml.MAV_CMD_NAV_LAND,
        ml.MAV_CMD_NAV_TAKEOFF,
        ml.MAV_CMD_NAV_LOITER_TO_ALT,
        ml.MAV_CMD_DO_SET_ROI_LOCATION,
        ml.MAV_CMD_DO_SET_ROI,
        ml.MAV_CMD_NAV_VTOL_TAKEOFF,
        ml.MAV_CMD_NAV_VTOL_LAND,
        ml.MAV_CMD_CONDITION_GATE,
        ml.MAV_CMD_NAV_FENCE_RETURN_POINT,
        ml.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        ml.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
        ml.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
        ml.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
        ml.MAV_CMD_NAV_RALLY_POINT,
        ml.MAV_CMD_COMPONENT_ARM_DISARM,
    }
)
# ... and in MAV_FRAME_MISSION (the ones a quadcopter SITL can mean something by)
MISSION_FRAME_COMMANDS = frozenset(
    {
        ml.MAV_CMD_DO_JUMP,
        ml.MAV_CMD_DO_SET_ROI,
        ml.MAV_CMD_DO_CHANGE_SPEED,
        ml.MAV_CMD_DO_SET_HOME,
        ml.MAV_CMD_DO_LAND_START,
        ml.MAV_CMD_NAV_DELAY,
        ml.MAV_CMD_NAV_RETURN_TO_LAUNCH,
        ml.MAV_CMD_DO_SET_ROI_NONE,
        ml.MAV_CMD_CONDITION_DELAY,
        ml.MAV_CMD_CONDITION_DISTANCE,
        ml.MAV_CMD_DO_MOUNT_CONTROL,
        ml.MAV_CMD_IMAGE_START_CAPTURE,
        ml.MAV_CMD_IMAGE_STOP_CAPTURE,
        ml.MAV_CMD_VIDEO_START_CAPTURE,
        ml.MAV_CMD_VIDEO_STOP_CAPTURE,
        ml.MAV_CMD_DO_SET_CAM_TRIGG_DIST,
        ml.MAV_CMD_DO_SET_ACTUATOR,
        ml.MAV_CMD_COMPONENT_ARM_DISARM,
    }
)
FENCE_COMMANDS = frozenset(
    {
        ml.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        ml.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
        ml.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
        ml.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
        ml.MAV_CMD_NAV_FENCE_RETURN_POINT,
    }
)


@dataclass(frozen=True)
class MissionItem:
    """One MISSION_ITEM_INT as stored: ``x`` / ``y`` are degrees * 1e7 in a global frame
    (a float-mode MISSION_ITEM's degrees are scaled on arrival), raw values in
    ``MAV_FRAME_MISSION``; ``z`` m (AMSL or relative to home, by the frame)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: float
    y: float
    z: float
    mission_type: int = MissionType.MISSION

    @property
    def is_global(self) -> bool:
        return self.frame in GLOBAL_FRAMES

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7

    def altitude_amsl_m(self, home_alt_m: float) -> float:
        """The item's altitude AMSL (m): ``z`` plus home's in a relative frame."""
        return self.z + home_alt_m if self.frame in RELATIVE_FRAMES else self.z


def check_item(item: MissionItem, mission_type: MissionType) -> MissionResult:
    """What PX4 answers an item of a list of ``mission_type`` with (ACCEPTED to store it)."""
    if item.is_global:
        if item.command not in POSITION_COMMANDS:
            return MissionResult.UNSUPPORTED
        if item.command == ml.MAV_CMD_DO_SET_ROI and int(item.param1) not in (
            ml.MAV_ROI_LOCATION,
            ml.MAV_ROI_NONE,
        ):
            return MissionResult.INVALID_PARAM1
    elif item.frame == ml.MAV_FRAME_MISSION:
        if item.command not in MISSION_FRAME_COMMANDS:
            return MissionResult.UNSUPPORTED
    else:
        return MissionResult.UNSUPPORTED_FRAME
    fence_item = item.command in FENCE_COMMANDS or item.command == ml.MAV_CMD_NAV_RALLY_POINT
    if mission_type is MissionType.MISSION and fence_item:
        return MissionResult.ERROR
    polygon = item.command in (
        ml.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        ml.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
    )
    if mission_type is MissionType.FENCE and polygon and round(item.param1) < 3:
        return MissionResult.ERROR  # PX4: "Fence: too few vertices"
    return MissionResult.ACCEPTED


def items_crc32(items: Sequence[MissionItem]) -> int:
    """The list's opaque id (MISSION_ACK / MISSION_COUNT ``opaque_id``): a CRC-32 over each
    item's frame, command, autocontinue and seven parameters, as PX4 computes it (the
    float-mode fields; a client only compares it with an earlier one)."""
    crc = 0
    for it in items:
        raw = struct.pack(
            "<BHB7f", it.frame, it.command, it.autocontinue, it.param1, it.param2, it.param3,
            it.param4, it.x, it.y, it.z,
        )  # fmt: skip
        crc = zlib.crc32(raw, crc)
    return crc


@dataclass(frozen=True)
class ItemList:
    """One stored list and its opaque id."""

    items: tuple[MissionItem, ...] = ()
    crc32: int = 0


class MissionStore:
    """The three lists (``lists[MissionType]``) and the mission's current item.
    ``version`` counts replacements of the mission list (the navigator restarts on one)."""

    def __init__(self) -> None:
        self.lists: dict[MissionType, ItemList] = {t: ItemList() for t in MAX_ITEMS}
        self.current_seq = 0
        self.version = 0

    def items(self, mission_type: MissionType) -> tuple[MissionItem, ...]:
        return self.lists[mission_type].items

    def replace(self, mission_type: MissionType, items: Sequence[MissionItem], current: int) -> int:
        """Store a complete upload; returns its opaque id."""
        crc = items_crc32(items)
        self.lists[mission_type] = ItemList(tuple(items), crc)
        if mission_type is MissionType.MISSION:
            self.current_seq = max(current, 0)
            self.version += 1
        return crc

    def clear(self, mission_type: MissionType) -> None:
        types = list(MAX_ITEMS) if mission_type is MissionType.ALL else [mission_type]
        for t in types:
            self.replace(t, (), 0)


# ---------------------------------------------------------------------------------------
# The geofence of a fence list
# ---------------------------------------------------------------------------------------

ToNed = Callable[[float, float], tuple[float, float]]  # (lat, lon) deg -> (north, east) m


@dataclass(frozen=True)
class FenceShape:
    """A circle (``radius_m`` > 0, one point: its centre) or a polygon (NED xy vertices)."""

    inclusion: bool
    points_ne_m: tuple[tuple[float, float], ...]
    radius_m: float = 0.0

    def contains(self, north_m: float, east_m: float) -> bool:
        if self.radius_m > 0.0:
            cn, ce = self.points_ne_m[0]
            return math.hypot(north_m - cn, east_m - ce) <= self.radius_m
        inside = False  # even-odd rule
        pts = self.points_ne_m
        j = len(pts) - 1
        for i in range(len(pts)):
            (ni, ei), (nj, ej) = pts[i], pts[j]
            if (ei > east_m) != (ej > east_m):
                n_cross = ni + (east_m - ei) * (nj - ni) / (ej - ei)
                if north_m < n_cross:
                    inside = not inside
            j = i
        return inside


def fence_shapes(items: Sequence[MissionItem], to_ned: ToNed) -> tuple[FenceShape, ...]:
    """The circles and polygons of a fence list (a polygon is ``param1`` consecutive
    vertex items; return points are not shapes)."""
    shapes: list[FenceShape] = []
    i = 0
    while i < len(items):
        it = items[i]
        cmd = it.command
        if cmd in (ml.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, ml.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION):
            inclusion = cmd == ml.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
            centre = to_ned(it.lat_deg, it.lon_deg)
            shapes.append(FenceShape(inclusion, (centre,), radius_m=float(it.param1)))
            i += 1
        elif cmd in (
            ml.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
            ml.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
        ):
            count = max(round(it.param1), 1)
            vertices = items[i : i + count]
            points = tuple(to_ned(v.lat_deg, v.lon_deg) for v in vertices)
            inclusion = cmd == ml.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
            shapes.append(FenceShape(inclusion, points))
            i += count
        else:
            i += 1
    return tuple(shapes)


def inside_fence(shapes: Sequence[FenceShape], north_m: float, east_m: float) -> bool:
    """PX4's rule (``Geofence::isInsidePolygonOrCircle``): inside every inclusion shape
    and outside every exclusion shape."""
    return all(s.contains(north_m, east_m) == s.inclusion for s in shapes)
