"""Compatibility with an independent client: MAVSDK (the native 4.x binding, in process).

MAVSDK >= 4 is no longer the gRPC wrapper: there is no ``System()`` + ``connect()`` and no
``mavsdk_server`` binary; ``Mavsdk(Configuration)`` + ``add_any_connection`` +
``first_autopilot`` replace them (``mavsdk.asyncio`` mirrors the old asyncio API).

The flight follows the order every MAVSDK offboard example uses: connect, wait for
health, arm, take off, stream a first setpoint, start offboard, fly, stop, land. The SITL
runs in real time at ``SPEED`` x (MAVSDK's timeouts are wall-clock; it copes with 2x); the
flight's waits are on the vehicle's clock, which a loaded machine slows.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import AsyncIterator, Callable
from typing import Any, TypeVar

import pytest

pytest.importorskip("mavsdk.asyncio", reason="needs the native MAVSDK binding (mavsdk >= 4)")

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from mission.airframes import load_airframe
from tests.helpers.mavsdk_system import first as first_within
from tests.helpers.mavsdk_system import sim_sleep as vehicle_sleep

pytestmark = [pytest.mark.integration, pytest.mark.compat]

SPEED = 4.0  # simulated seconds per wall second
TAKEOFF_ALT_M = 5.0
HOVER_THRUST = load_airframe("sih-quadx").hover_thrust_normalized
T = TypeVar("T")


async def first(
    stream: AsyncIterator[T], condition: Callable[[T], bool] = lambda _: True, sim_s: float = 10.0
) -> T:
    return await first_within(stream, condition, sim_s, speed=SPEED)


async def sim_sleep(telemetry: TelemetryAsync, sim_s: float) -> None:
    await vehicle_sleep(telemetry, sim_s, speed=SPEED)


async def fly(api_port: int) -> dict[str, Any]:
    report: dict[str, Any] = {"modes": []}
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://0.0.0.0:{api_port}")
        drone = await mavsdk.first_autopilot(timeout_s=10.0)
        assert drone is not None, "no autopilot within 10 s"
        telemetry, action, offboard = (
            TelemetryAsync(drone),
            ActionAsync(drone),
            OffboardAsync(drone),
        )

        async def record_modes() -> None:
            async for mode in telemetry.subscribe_flight_mode():
                if not report["modes"] or report["modes"][-1] != mode:
                    report["modes"].append(mode)

        recorder = asyncio.create_task(record_modes())
        try:
            health = await first(
                telemetry.subscribe_health(),
                lambda h: h.is_armable and h.is_local_position_ok and h.is_global_position_ok
                and h.is_home_position_ok,
                sim_s=20.0,
            )  # fmt: skip
            report["health"] = vars(health)
            home = await first(telemetry.subscribe_home())
            report["home_alt_m"] = home.absolute_altitude_m

            await action.set_takeoff_altitude(TAKEOFF_ALT_M)
            report["takeoff_alt_m"] = await action.get_takeoff_altitude()
            await action.arm()
            await action.takeoff()
            await first(telemetry.subscribe_in_air(), bool, sim_s=10.0)
            await first(
                telemetry.subscribe_position(),
                lambda p: p.relative_altitude_m > TAKEOFF_ALT_M - 0.3,
                sim_s=30.0,
            )
            await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 10.0)
            await sim_sleep(telemetry, 2.0)
            altitudes = []
            async for p in telemetry.subscribe_position():
                altitudes.append(p.relative_altitude_m)
                if len(altitudes) >= 20:
                    break
            report["hold_alt_m"] = altitudes

            yaw_deg = (await first(telemetry.subscribe_attitude_euler())).yaw_deg
            await offboard.set_attitude(Attitude(0.0, 0.0, yaw_deg, HOVER_THRUST))
            await offboard.start()
            report["offboard_mode"] = await first(
                telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 5.0
            )
            await sim_sleep(telemetry, 5.0)
            report["hover_end_alt_m"] = (
                await first(telemetry.subscribe_position())
            ).relative_altitude_m

            tilt = math.radians(10.0)
            await offboard.set_attitude(Attitude(10.0, 0.0, yaw_deg, HOVER_THRUST / math.cos(tilt)))
            await sim_sleep(telemetry, 1.5)
            report["tilt_roll_deg"] = (await first(telemetry.subscribe_attitude_euler())).roll_deg
            await offboard.set_attitude(Attitude(0.0, 0.0, yaw_deg, HOVER_THRUST))
            await sim_sleep(telemetry, 1.0)

            await offboard.stop()
            report["after_stop_mode"] = await first(
                telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 5.0
            )
            await action.land()
            report["land_mode"] = await first(
                telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.LAND, 5.0
            )
            await first(telemetry.subscribe_armed(), lambda armed: not armed, sim_s=40.0)
            report["disarmed"] = True
        finally:
            recorder.cancel()
    return report


def test_mavsdk_flies_takeoff_offboard_attitude_hold_and_land(start_sitl):
    sitl = start_sitl("--speed", str(SPEED))
    started = time.monotonic()
    report = asyncio.run(asyncio.wait_for(fly(sitl.api_port), timeout=150.0))
    report["wall_s"] = time.monotonic() - started
    print("MAVSDK flight report:", report)

    assert all(report["health"].values())
    assert report["takeoff_alt_m"] == pytest.approx(TAKEOFF_ALT_M)
    assert report["home_alt_m"] == pytest.approx(489.4, abs=0.5)
    assert all(abs(a - TAKEOFF_ALT_M) < 0.3 for a in report["hold_alt_m"]), report["hold_alt_m"]
    assert report["offboard_mode"] == FlightMode.OFFBOARD
    assert abs(report["hover_end_alt_m"] - TAKEOFF_ALT_M) < 1.0  # open-loop hover thrust
    assert report["tilt_roll_deg"] == pytest.approx(10.0, abs=2.0)
    assert report["after_stop_mode"] == FlightMode.HOLD
    assert report["land_mode"] == FlightMode.LAND
    assert report["disarmed"]
    modes = report["modes"]
    order = [modes.index(FlightMode.OFFBOARD)]
    order.append(modes.index(FlightMode.HOLD, order[-1]))
    order.append(modes.index(FlightMode.LAND, order[-1]))
    assert order == sorted(order)
    sitl.stop()
    counters = sitl.counters()
    assert counters.get("handler_error", 0) == 0
    assert counters.get("encode_error", 0) == 0
