"""MAVSDK (the native 4.x binding) flying the SITL as it flies PX4: a mission of take-off,
five waypoints and RTL uploaded with mission_raw and flown in AUTO.MISSION; the mission
plugin's and the geofence plugin's upload / download; go-to and orbit with the action
plugin. Every flight ends landed and disarmed.

The SITL runs in real time at ``SPEED`` x (MAVSDK's timeouts are wall-clock); the waits
are in simulated seconds (the SITL's stamps, or hang guards far above need) and bound
nothing about the machine.
"""

from __future__ import annotations

import asyncio
import itertools
import math
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any, TypeVar

import pytest

pytest.importorskip("mavsdk.asyncio", reason="needs the native MAVSDK binding (mavsdk >= 4)")

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, System
from mavsdk.asyncio.plugins.action import ActionAsync, OrbitYawBehavior
from mavsdk.asyncio.plugins.geofence import (
    Circle,
    FenceType,
    GeofenceAsync,
    GeofenceData,
    Point,
    Polygon,
)
from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan
from mavsdk.asyncio.plugins.mission_raw import MissionItem as RawItem
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from tests.helpers.mavsdk_system import first as first_within
from tests.helpers.mavsdk_system import instance_for, our_autopilot, sim_sleep
from tests.helpers.ports import free_udp_ports

from .conftest import SitlProcess

pytestmark = [pytest.mark.integration, pytest.mark.compat]

SPEED = 4.0  # simulated seconds per wall second
HOME = (47.397743, 8.545594, 489.4)  # the SITL's default (PX4 SIH's)
EARTH_RADIUS_M = 6371000.0
T = TypeVar("T")


def lat_lon(north_m: float, east_m: float) -> tuple[float, float]:
    """The position ``north_m`` / ``east_m`` from home (flat earth, as the SITL)."""
    lat = HOME[0] + math.degrees(north_m / EARTH_RADIUS_M)
    lon = HOME[1] + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(HOME[0]))))
    return lat, lon


def north_east(lat: float, lon: float) -> tuple[float, float]:
    north = math.radians(lat - HOME[0]) * EARTH_RADIUS_M
    east = math.radians(lon - HOME[1]) * EARTH_RADIUS_M * math.cos(math.radians(HOME[0]))
    return north, east


async def first(
    stream: AsyncIterator[T], condition: Callable[[T], bool] = lambda _: True, sim_s: float = 10.0
) -> T:
    return await first_within(stream, condition, sim_s, speed=SPEED)


def start(start_sitl: Callable[..., SitlProcess], *extra: str) -> tuple[SitlProcess, int]:
    """A SITL at ``SPEED`` with a system id of its own (``tests/helpers/mavsdk_system``);
    ``extra``: more ``flmpc sitl`` options."""
    instance = instance_for(free_udp_ports(1)[0])
    args = ("--speed", str(SPEED), "--instance", str(instance), *extra)
    return start_sitl(*args), instance + 1


async def with_drone(
    sitl: tuple[SitlProcess, int], flight: Callable[[System], Awaitable[dict[str, Any]]]
) -> Any:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://0.0.0.0:{sitl[0].api_port}")
        drone = await our_autopilot(mavsdk, sitl[1])
        telemetry = TelemetryAsync(drone)
        await first(
            telemetry.subscribe_health(),
            lambda h: h.is_armable and h.is_global_position_ok and h.is_home_position_ok,
            sim_s=20.0,
        )
        return await flight(drone)


async def track(telemetry: TelemetryAsync, out: list[tuple[float, float, float]]) -> None:
    """Positions (north, east, up) from home, as MAVSDK sees them."""
    async for p in telemetry.subscribe_position():
        out.append((*north_east(p.latitude_deg, p.longitude_deg), p.relative_altitude_m))


async def landed_and_disarmed(telemetry: TelemetryAsync, sim_s: float) -> bool:
    await first(telemetry.subscribe_armed(), lambda armed: not armed, sim_s=sim_s)
    return not await first(telemetry.subscribe_in_air())


WAYPOINTS = [(30.0, 0.0), (30.0, 30.0), (0.0, 30.0), (-20.0, 15.0), (10.0, -10.0)]
ALT_M = 10.0


def raw_mission() -> list[RawItem]:
    rel = 6  # MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    items = [RawItem(0, rel, 22, 1, 1, 0.0, 0.0, 0.0, math.nan, 0, 0, ALT_M, 0)]  # NAV_TAKEOFF
    for seq, (n, e) in enumerate(WAYPOINTS, start=1):
        lat, lon = lat_lon(n, e)
        items.append(RawItem(seq, rel, 16, 0, 1, 0.0, 0.0, 0.0, math.nan,
                             round(lat * 1e7), round(lon * 1e7), ALT_M, 0))  # fmt: skip
    items.append(RawItem(len(items), 2, 20, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0))  # RTL, frame MISSION
    return items


async def fly_raw_mission(drone: System) -> dict[str, Any]:
    telemetry, action, raw = TelemetryAsync(drone), ActionAsync(drone), MissionRawAsync(drone)
    report: dict[str, Any] = {"modes": [], "path": [], "progress": []}
    await raw.clear_mission()
    await raw.upload_mission(raw_mission())
    report["downloaded"] = await raw.download_mission()

    async def modes() -> None:
        async for mode in telemetry.subscribe_flight_mode():
            if not report["modes"] or report["modes"][-1] != mode:
                report["modes"].append(mode)

    async def progress() -> None:
        async for p in raw.subscribe_mission_progress():
            report["progress"].append((p.current, p.total))

    tasks = [
        asyncio.create_task(c) for c in (modes(), progress(), track(telemetry, report["path"]))
    ]
    try:
        await action.arm()
        await raw.start_mission()
        await first(raw.subscribe_mission_progress(), lambda p: p.current >= 3, sim_s=90.0)
        await raw.pause_mission()  # Hold at item 3, then on again from it
        report["paused_mode"] = await first(
            telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 5.0
        )
        report["paused_from"] = len(report["progress"])
        await sim_sleep(telemetry, 4.0, speed=SPEED)
        vel = await first(telemetry.subscribe_velocity_ned())
        report["paused_speed"] = math.hypot(vel.north_m_s, vel.east_m_s)
        report["resumed_from"] = len(report["progress"])
        report["resumed_at"] = report["path"][-1]
        await raw.start_mission()
        report["landed_disarmed"] = await landed_and_disarmed(telemetry, sim_s=200.0)
    finally:
        for task in tasks:
            task.cancel()
    return report


def test_mavsdk_flies_a_raw_mission_of_takeoff_five_waypoints_and_rtl(start_sitl):
    sitl = start(start_sitl)
    report = asyncio.run(asyncio.wait_for(with_drone(sitl, fly_raw_mission), 300.0))
    sent = raw_mission()
    got = report["downloaded"]
    assert [(i.seq, i.command, i.x, i.y) for i in got] == [
        (i.seq, i.command, i.x, i.y) for i in sent
    ]
    modes = report["modes"]
    assert FlightMode.MISSION in modes and FlightMode.RETURN_TO_LAUNCH in modes
    assert modes.index(FlightMode.MISSION) < modes.index(FlightMode.RETURN_TO_LAUNCH)
    assert report["landed_disarmed"]
    path = report["path"]
    for n, e in WAYPOINTS:  # each waypoint passed within NAV_ACC_RAD (10 m), at 10 m
        closest = min(path, key=lambda p: math.hypot(p[0] - n, p[1] - e))
        assert math.hypot(closest[0] - n, closest[1] - e) < 10.0
        assert closest[2] == pytest.approx(ALT_M, abs=1.0)
    assert max(p[2] for p in path) < ALT_M + 1.5
    assert math.hypot(path[-1][0], path[-1][1]) < 1.5  # back home
    assert max(c for c, _ in report["progress"]) >= len(sent) - 1
    assert report["paused_mode"] == FlightMode.HOLD and report["paused_speed"] < 0.5
    paused = [c for c, _ in report["progress"][report["paused_from"] : report["resumed_from"]]]
    after = [c for c, _ in report["progress"][report["resumed_from"] :]]
    # MAVSDK reports changes only: none while paused, then item 3 done (current 4), flown
    # from where the vehicle held, more than NAV_ACC_RAD from it (not skipped, no restart)
    assert set(paused) <= {3} and after[0] == 4 and after == sorted(after)
    n3, e3 = WAYPOINTS[2]
    assert math.hypot(report["resumed_at"][0] - n3, report["resumed_at"][1] - e3) > 10.0
    sitl[0].stop()
    counters = sitl[0].counters()
    assert counters.get("handler_error", 0) == 0 and counters.get("encode_error", 0) == 0


async def plans_and_fences(drone: System) -> dict[str, Any]:
    mission, fence = MissionAsync(drone), GeofenceAsync(drone)
    items = []
    for n, e in WAYPOINTS[:3]:
        lat, lon = lat_lon(n, e)
        items.append(MissionItem(lat, lon, ALT_M, 4.0, True, math.nan, math.nan,
                                 MissionItem.CameraAction.NONE, math.nan, math.nan, 2.0,
                                 math.nan, math.nan, MissionItem.VehicleAction.NONE))  # fmt: skip
    await mission.upload_mission(MissionPlan(items))
    report: dict[str, Any] = {"mission": await mission.download_mission()}
    centre = Point(*lat_lon(0.0, 0.0))
    square = [Point(*lat_lon(n, e)) for n, e in ((-50, -50), (-50, 50), (50, 50), (50, -50))]
    await fence.upload_geofence(GeofenceData(
        [Polygon(square, FenceType.INCLUSION)], [Circle(centre, 80.0, FenceType.INCLUSION)]
    ))  # fmt: skip
    report["fence"] = await fence.download_geofence()
    await fence.clear_geofence()
    report["fence_cleared"] = await fence.download_geofence()
    await mission.clear_mission()
    report["mission_cleared"] = await mission.download_mission()
    return report


def test_mavsdk_mission_and_geofence_plugins_round_trip(start_sitl):
    sitl = start(start_sitl)
    report = asyncio.run(asyncio.wait_for(with_drone(sitl, plans_and_fences), 120.0))
    got = report["mission"].mission_items
    assert len(got) == 3
    for item, (n, e) in zip(got, WAYPOINTS[:3], strict=True):
        assert north_east(item.latitude_deg, item.longitude_deg) == pytest.approx((n, e), abs=0.05)
        assert item.relative_altitude_m == pytest.approx(ALT_M)
        assert item.acceptance_radius_m == pytest.approx(2.0)
    fence = report["fence"]
    assert len(fence.polygons) == 1 and len(fence.polygons[0].points) == 4
    assert len(fence.circles) == 1 and fence.circles[0].radius == pytest.approx(80.0)
    assert report["fence_cleared"].polygons == [] and report["fence_cleared"].circles == []
    assert report["mission_cleared"].mission_items == []


async def goto_and_orbit(drone: System) -> dict[str, Any]:
    telemetry, action = TelemetryAsync(drone), ActionAsync(drone)
    report: dict[str, Any] = {"path": []}
    tracker = asyncio.create_task(track(telemetry, report["path"]))
    try:
        await action.set_takeoff_altitude(5.0)
        await action.arm()
        await action.takeoff()
        await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 30.0)
        await first(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 4.5, 30.0)
        lat, lon = lat_lon(25.0, -15.0)
        await action.goto_location(lat, lon, HOME[2] + 8.0, math.nan)

        def there(p: Any) -> bool:
            n, e = north_east(p.latitude_deg, p.longitude_deg)
            return math.hypot(n - 25.0, e + 15.0) < 0.5 and abs(p.relative_altitude_m - 8.0) < 0.5

        await first(telemetry.subscribe_position(), there, sim_s=40.0)
        report["goto_mode"] = await first(telemetry.subscribe_flight_mode())
        report["goto_reached_at"] = len(report["path"])
        lat, lon = lat_lon(25.0, -5.0)  # 10 m east: the vehicle is on the circle
        await action.do_orbit(10.0, 2.0, OrbitYawBehavior.HOLD_FRONT_TO_CIRCLE_CENTER,
                              lat, lon, HOME[2] + 8.0)  # fmt: skip
        await sim_sleep(telemetry, 10.0, speed=SPEED)
        report["orbit_from"] = len(report["path"])
        await sim_sleep(telemetry, 20.0, speed=SPEED)
        report["orbit_to"] = len(report["path"])
        await action.return_to_launch()
        report["landed_disarmed"] = await landed_and_disarmed(telemetry, sim_s=90.0)
    finally:
        tracker.cancel()
    return report


def test_mavsdk_goto_and_orbit_fly_as_commanded_then_rtl_lands(start_sitl):
    sitl = start(start_sitl)
    report = asyncio.run(asyncio.wait_for(with_drone(sitl, goto_and_orbit), 200.0))
    assert report["goto_mode"] == FlightMode.HOLD
    path = report["path"]
    orbit = path[report["orbit_from"] : report["orbit_to"]]
    radii = [math.hypot(n - 25.0, e + 5.0) for n, e, _ in orbit]
    assert max(abs(r - 10.0) for r in radii) < 1.0
    angles = [math.atan2(e + 5.0, n - 25.0) for n, e, _ in orbit]
    swept = sum(math.remainder(b - a, 2 * math.pi) for a, b in itertools.pairwise(angles))
    assert swept == pytest.approx(2.0 / 10.0 * 20.0, rel=0.25)  # 2 m/s on 10 m, clockwise
    assert report["landed_disarmed"]
    assert math.hypot(path[-1][0], path[-1][1]) < 1.5
