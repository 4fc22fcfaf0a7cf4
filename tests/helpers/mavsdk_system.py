"""The SITL's own system in MAVSDK when other SITLs on the machine may send to the same
port (a port freed by one test and taken by the next still gets another developer's
SITL datagrams): each SITL gets its own system id (``--instance``), and the test takes
the MAVSDK system with that id instead of ``first_autopilot``'s first one."""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator, Callable
from typing import Any, TypeVar

T = TypeVar("T")
HANG_GUARD_FACTOR = 5.0


def instance_for(port: int) -> int:
    """A PX4 instance (system id = instance + 1, 2..201) unlikely to be another SITL's."""
    return 1 + port % 200


async def our_autopilot(mavsdk: Any, system_id: int, timeout_s: float = 30.0) -> Any:
    """The MAVSDK system ``system_id`` once its autopilot is seen (AssertionError after
    ``timeout_s`` wall seconds)."""
    deadline = time.monotonic() + timeout_s
    seen: list[tuple[int, bool]] = []
    while time.monotonic() < deadline:
        seen = []
        for system in await mavsdk.get_systems():
            sysid, autopilot = await system.get_system_id(), await system.has_autopilot()
            if sysid == system_id and autopilot:
                return system
            seen.append((sysid, autopilot))
        await asyncio.sleep(0.1)
    raise AssertionError(
        f"no autopilot with system id {system_id} within {timeout_s} s; (id, autopilot) seen: {seen}"
    )


async def first(
    stream: AsyncIterator[T],
    condition: Callable[[T], bool] = lambda _: True,
    sim_s: float = 10.0,
    *,
    speed: float,
) -> T:
    """The first item of ``stream`` meeting ``condition`` within ``sim_s`` simulated seconds
    of a SITL running at ``speed`` (simulated seconds per wall second), as a hang guard
    ``HANG_GUARD_FACTOR`` times that in wall seconds: a real-time SITL on a loaded machine
    runs behind its speed (at load 20 on 2 cores a 2.5 s wait for HOLD ran out)."""

    async def scan() -> T:
        async for item in stream:
            if condition(item):
                return item
        raise AssertionError("stream ended")

    try:
        return await asyncio.wait_for(scan(), HANG_GUARD_FACTOR * sim_s / speed)
    finally:
        await stream.aclose()  # type: ignore[attr-defined]


async def sim_sleep(telemetry: Any, sim_s: float, *, speed: float) -> None:
    """Wait until ``sim_s`` simulated seconds have passed on the SITL (its ATTITUDE stamps
    are simulated time), however far behind its speed a loaded machine runs it."""
    start_us = (await first(telemetry.subscribe_attitude_euler(), speed=speed)).timestamp_us
    end_us = start_us + round(sim_s * 1e6)
    await first(
        telemetry.subscribe_attitude_euler(),
        lambda angle: angle.timestamp_us >= end_us,
        sim_s + 10.0,
        speed=speed,
    )
