"""``flmpc run --sensor-noise`` reaches the SITL child as its own option."""

from __future__ import annotations

import argparse
from pathlib import Path

from mission.config import load_mission
from mission.sitl_launch import _add_sitl_arguments, build_sitl
from mission.sitl_run import sitl_child


def _sitl_args(cmd: list[str]) -> argparse.Namespace:
    assert cmd[1:3] == ["-m", "mission.sitl_launch"]
    parser = argparse.ArgumentParser()
    _add_sitl_arguments(parser)
    return parser.parse_args(cmd[3:])


def test_that_sensor_noise_is_passed_to_the_sitl_and_turns_the_estimate_on(tmp_path: Path) -> None:
    mission = load_mission("helix-sih")
    noisy, _ = sitl_child(mission, tmp_path / "m.yaml", 14540, tmp_path / "t.csv", lockstep=True,
                          signing_key=None, sensor_noise=True)  # fmt: skip
    quiet, _ = sitl_child(mission, tmp_path / "m.yaml", 14540, tmp_path / "t.csv", lockstep=True,
                          signing_key=None)  # fmt: skip
    assert "--sensor-noise" in noisy and "--sensor-noise" not in quiet
    vehicle, server = build_sitl(_sitl_args(noisy))
    try:
        assert vehicle.sensor_noise
    finally:
        server.close()
        vehicle.close()
