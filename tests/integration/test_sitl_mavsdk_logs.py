"""MAVSDK (the native 4.x binding) reading the SITL's logs as it reads PX4's: after a
flight (take-off, land, disarm), the log_files plugin lists one log and downloads it,
and the ftp plugin lists the log directory and downloads the same file (burst and
plain reads) and finds it identical by CRC. The log is byte for byte the truth log's
rows of the flight. Real time at ``SPEED`` x, as the other MAVSDK tests."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("mavsdk.asyncio", reason="needs the native MAVSDK binding (mavsdk >= 4)")

from mavsdk.asyncio import System
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.ftp import FilesystemEntry, FtpAsync
from mavsdk.asyncio.plugins.log_files import LogFilesAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from sitl_plant.onboard_files import LOG_DIR
from tests.helpers.truth_flights import truth_flights

from .test_sitl_mavsdk_mission import first, landed_and_disarmed, start, with_drone

pytestmark = [pytest.mark.integration, pytest.mark.compat]


async def fly_then_fetch_logs(drone: System, out: Path) -> dict[str, Any]:
    telemetry, action = TelemetryAsync(drone), ActionAsync(drone)
    logs, ftp = LogFilesAsync(drone), FtpAsync(drone)
    report: dict[str, Any] = {}
    await action.set_takeoff_altitude(3.0)
    await action.arm()
    await action.takeoff()
    await first(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 2.5, 30.0)
    await action.land()
    report["landed_disarmed"] = await landed_and_disarmed(telemetry, sim_s=60.0)
    report["entries"] = await logs.get_entries()
    log_path = out / "log_files.csv"
    async for _ in logs.download_log_file(report["entries"][0], str(log_path)):
        pass
    report["log_files"] = log_path.read_bytes()
    days = (await ftp.list_directory(LOG_DIR)).entries
    report["days"] = days
    files = (await ftp.list_directory(f"{LOG_DIR}/{days[0].name}")).entries
    report["files"] = files
    remote = f"{LOG_DIR}/{days[0].name}/{files[0].name}"
    for burst in (True, False):
        local = out / ("burst" if burst else "read")
        local.mkdir()
        async for _ in ftp.download(remote, str(local), burst):
            pass
        report[f"ftp_{local.name}"] = (local / files[0].name).read_bytes()
    report["identical"] = await ftp.are_files_identical(str(log_path), remote)
    return report


def test_mavsdk_downloads_the_flights_log_with_log_files_and_ftp(start_sitl, tmp_path):
    truth = tmp_path / "truth.csv"
    sitl = start(start_sitl, "--truth-log", str(truth))
    report = asyncio.run(
        asyncio.wait_for(
            with_drone(sitl, lambda drone: fly_then_fetch_logs(drone, tmp_path)), 200.0
        )
    )
    assert report["landed_disarmed"]
    sitl[0].stop()
    (flight,) = truth_flights(truth)
    (entry,) = report["entries"]
    assert entry.id == 0 and entry.size_bytes == len(flight)
    assert entry.date.startswith("20") and entry.date.endswith("Z")  # ISO 8601 UTC
    assert report["log_files"] == flight
    assert [d.entry_type for d in report["days"]] == [FilesystemEntry.EntryType.DIRECTORY]
    (file,) = report["files"]
    assert file.entry_type == FilesystemEntry.EntryType.FILE and file.size_bytes == len(flight)
    assert file.name.endswith(".csv")
    assert report["ftp_burst"] == flight and report["ftp_read"] == flight
    assert report["identical"] is True
    counters = sitl[0].counters()
    assert counters.get("handler_error", 0) == 0 and counters.get("encode_error", 0) == 0
