"""MAVSDK (the native 4.x binding) flying the SITL with its manual_control plugin as it
flies PX4 (up, forward, yaw, down to landed and disarmed, in POSCTL and ALTCTL), and its
failure plugin: refused while SYS_FAILURE_EN is 0, then a GPS failure in flight that the
vehicle answers by landing.

The SITL runs in real time at ``SPEED`` x (MAVSDK's timeouts are wall-clock); the sticks
go out every 0.1 / SPEED wall s (0.1 simulated s while the SITL keeps its speed) and
every wait is in simulated seconds.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Iterator
from typing import Any

import pytest

pytest.importorskip("mavsdk.asyncio", reason="needs the native MAVSDK binding (mavsdk >= 4)")

from mavsdk.asyncio import System
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.failure import FailureAsync, FailureError, FailureType, FailureUnit
from mavsdk.asyncio.plugins.manual_control import ManualControlAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from .test_sitl_mavsdk_mission import SPEED, first, landed_and_disarmed, start, track, with_drone

pytestmark = [pytest.mark.integration, pytest.mark.compat]


RC_LOSS_TIMEOUT_S = 5.0  # simulated: 1.25 wall s at SPEED 4


class Sticks:
    """MAVSDK's manual control input, sent every 0.1 / SPEED wall s (x pitch, y roll,
    r yaw in -1..1, z throttle 0..1)."""

    def __init__(self, manual: ManualControlAsync) -> None:
        self.manual = manual
        self.xyzr = (0.0, 0.0, 0.5, 0.0)

    async def run(self) -> None:
        while True:
            await self.manual.set_manual_control_input(*self.xyzr)
            await asyncio.sleep(0.1 / SPEED)


@contextlib.contextmanager
def tasks(*coros: Any) -> Iterator[None]:
    running = [asyncio.ensure_future(c) for c in coros]
    try:
        yield
    finally:
        for task in running:
            task.cancel()


async def fly_sticks(drone: System, altitude_mode: bool) -> dict[str, Any]:
    """Each phase holds its sticks until the vehicle shows the phase's effect (within so
    many simulated seconds), then centres them and waits for the vehicle to settle."""
    telemetry, action = TelemetryAsync(drone), ActionAsync(drone)
    sticks = Sticks(ManualControlAsync(drone))
    path: list[tuple[float, float, float]] = []
    report: dict[str, Any] = {"path": path}

    async def settle() -> tuple[float, float, float]:
        sticks.xyzr = (0.0, 0.0, 0.5, 0.0)
        await first(telemetry.subscribe_velocity_ned(),
                    lambda v: math.hypot(v.north_m_s, v.east_m_s, v.down_m_s) < 0.3, 30.0)  # fmt: skip
        return path[-1]

    async def heading() -> float:
        return float((await first(telemetry.subscribe_heading())).heading_deg)

    # The sticks go out on the wall clock: at SPEED x, PX4's 0.5 s COM_RC_LOSS_T is 0.125 wall
    # s, which a busy machine's scheduling can miss once, and the lost pilot's Hold then
    # RTL would end the flight (it is tests/integration/test_sitl_pilot_and_failures.py's,
    # on the vehicle's clock). Time for a busy machine, set as a user would.
    await ParamAsync(drone).set_param_float("COM_RC_LOSS_T", RC_LOSS_TIMEOUT_S)
    with tasks(sticks.run(), track(telemetry, path)):
        await first(telemetry.subscribe_position())
        if altitude_mode:
            await sticks.manual.start_altitude_control()
        else:
            await sticks.manual.start_position_control()
        report["mode"] = await first(telemetry.subscribe_flight_mode())
        await action.arm()
        sticks.xyzr = (0.0, 0.0, 1.0, 0.0)  # up
        await first(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 6.0, 60.0)
        report["up"] = await settle()
        sticks.xyzr = (0.6, 0.0, 0.5, 0.0)  # forward (north: heading 0)
        north0, start_i = report["up"][0], len(path)
        await first(telemetry.subscribe_position(), lambda _: path[-1][0] > north0 + 8.0, 30.0)
        report["forward"] = await settle()
        report["forward_path"] = path[start_i:]
        heading0 = await heading()
        sticks.xyzr = (0.0, 0.0, 0.5, 0.6)  # yaw right
        await first(telemetry.subscribe_heading(),
                    lambda h: (h.heading_deg - heading0) % 360.0 > 45.0, 10.0)  # fmt: skip
        await settle()
        report["turned_deg"] = (await heading() - heading0) % 360.0
        sticks.xyzr = (0.0, 0.0, 0.0, 0.0)  # down
        report["landed_disarmed"] = await landed_and_disarmed(telemetry, sim_s=60.0)
    return report


@pytest.mark.parametrize("altitude_mode", [False, True], ids=["posctl", "altctl"])
def test_mavsdk_manual_control_flies_up_forward_yaw_and_lands(start_sitl, altitude_mode):
    sitl = start(start_sitl)

    async def flight(drone: System) -> dict[str, Any]:
        return await fly_sticks(drone, altitude_mode)

    report = asyncio.run(asyncio.wait_for(with_drone(sitl, flight), 240.0))
    assert report["mode"] == (FlightMode.ALTCTL if altitude_mode else FlightMode.POSCTL)
    assert report["up"][2] > 6.0
    north, east, up = report["forward"]
    assert north - report["up"][0] > 8.0 and abs(east) < 2.0
    assert all(abs(p[2] - up) < 1.0 for p in report["forward_path"])  # altitude held
    assert 45.0 < report["turned_deg"] < 180.0
    assert report["landed_disarmed"]
    sitl[0].stop()
    assert sitl[0].counters().get("handler_error", 0) == 0


async def inject_gps_failure(drone: System) -> dict[str, Any]:
    telemetry, action = TelemetryAsync(drone), ActionAsync(drone)
    report: dict[str, Any] = {}
    try:
        await FailureAsync(drone).inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 1)
    except FailureError as e:
        report["refused"] = str(e)
    await ParamAsync(drone).set_param_int("SYS_FAILURE_EN", 1)
    report["enabled"] = await ParamAsync(drone).get_param_int("SYS_FAILURE_EN")
    failure = FailureAsync(drone)  # MAVSDK reads SYS_FAILURE_EN when the plugin starts
    await action.set_takeoff_altitude(5.0)
    await action.arm()
    await action.takeoff()
    await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 30.0)
    await failure.inject(FailureUnit.SENSOR_GPS, FailureType.OFF, 0)
    report["mode"] = await first(
        telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.LAND, 30.0
    )
    report["landed_disarmed"] = await landed_and_disarmed(telemetry, sim_s=30.0)
    await failure.inject(FailureUnit.SENSOR_GPS, FailureType.OK, 0)
    return report


def test_mavsdk_failure_plugin_is_refused_then_a_gps_failure_lands_the_vehicle(start_sitl):
    sitl = start(start_sitl)
    report = asyncio.run(asyncio.wait_for(with_drone(sitl, inject_gps_failure), 180.0))
    # refused with SYS_FAILURE_EN 0: by the vehicle (DENIED) or, once MAVSDK has read the
    # parameter (a race with its plugin's start), by MAVSDK itself (DISABLED); the SITL's
    # own answer is test_sitl_pilot_and_failures.py's
    assert report["refused"].split(";")[0] in ("DENIED", "DISABLED"), report["refused"]
    assert report["mode"] == FlightMode.LAND and report["landed_disarmed"]
    sitl[0].stop()
    assert sitl[0].counters().get("handler_error", 0) == 0
