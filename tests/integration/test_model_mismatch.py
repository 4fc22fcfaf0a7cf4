"""A vehicle unlike its airframe file (issue: fly the vehicle you have): the bundled SITL
flies another airframe, or the file's with another mass, while the controller keeps the
mission's; the hover thrust, estimated in flight, makes the law fly it. Lockstep, so the
figures are the same on any machine."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from mission.airframes import load_airframe
from mission.config import MISSIONS_DIR
from mission.sitl_run import run_with_sitl

pytestmark = pytest.mark.integration


def _mission(tmp_path: Path, **keys: object) -> str:
    document = yaml.safe_load((MISSIONS_DIR / "helix-sih.yaml").read_text())
    document.update(keys)
    path = tmp_path / "mission.yaml"
    path.write_text(yaml.safe_dump(document))
    return str(path)


def test_that_helix_sih_flies_the_3_kg_ardupilot_quad_on_the_sih_file(tmp_path: Path) -> None:
    # hover 0.365 against the file's 0.49: the tracking guard ended this at 2-4 s before
    code, summary = run_with_sitl(
        "helix-sih",
        tmp_path / "run",
        duration_s=15.0,
        vehicle_airframe="ardupilot-quad",
        land_at_end=False,
    )
    assert code == 0, summary
    assert summary["vehicle_airframe"] == "ardupilot-quad" and summary["airframe"] == "sih-quadx"
    assert summary["rmse_m"]["3d"] < 0.02
    hover = summary["hover_thrust"]
    truth = load_airframe("ardupilot-quad").hover_thrust_normalized
    assert hover["file"] == pytest.approx(0.4905)
    assert hover["estimated_at_10s"] == pytest.approx(truth, rel=0.03)
    assert hover["estimated"] == pytest.approx(truth, rel=0.03)


def test_that_the_estimate_started_from_the_file_finds_the_vehicles_hover(tmp_path: Path) -> None:
    mission = _mission(tmp_path, controller={"hover_thrust": {"estimate_from": "file"}})
    code, summary = run_with_sitl(
        mission,
        tmp_path / "run",
        duration_s=15.0,
        vehicle_airframe="ardupilot-quad",
        land_at_end=False,
    )
    assert code == 0, summary
    hover = summary["hover_thrust"]
    assert hover["start"] == pytest.approx(0.4905)  # 34 % off the vehicle's
    assert hover["estimated_at_10s"] == pytest.approx(0.3651, rel=0.03)
    assert summary["rmse_after_10s_m"]["3d"] < 0.02


def test_that_a_heavier_vehicle_keeps_room_to_climb(tmp_path: Path) -> None:
    # sih-quadx with 1.5 times its mass hovers at 0.736: the file's tilt box left it no
    # thrust to climb with, and the helix fell behind
    mission = _mission(tmp_path, vehicle_mismatch={"mass_scale": 1.5})
    code, summary = run_with_sitl(mission, tmp_path / "run", duration_s=15.0, land_at_end=False)
    assert code == 0, summary
    assert summary["vehicle_mismatch"]["mass_scale"] == 1.5
    assert summary["rmse_m"]["3d"] < 0.02
    assert (tmp_path / "run" / "vehicle-airframe.yaml").exists()
    written = json.loads((tmp_path / "run" / "summary.json").read_text())  # strict JSON
    assert written["hover_thrust"]["estimated"] == pytest.approx(0.7358, rel=0.03)


@pytest.mark.parametrize("mode", ["attitude", "rates"])
def test_that_motors_three_times_slower_than_the_files_fly(tmp_path: Path, mode: str) -> None:
    # the grid's worst case (python bench/bench_mismatch.py): before the law sent its thrust
    # the motors' lag ahead, the first 15 s flew 0.051 m (attitude) and 0.22 m (rates, the
    # tracking guard by 25 s), the hover estimate drifting +20-45 % over a longer flight
    mission = _mission(tmp_path, vehicle_mismatch={"motor_time_constant_scale": 3.0})
    code, summary = run_with_sitl(
        mission, tmp_path / "run", setpoint_mode=mode, duration_s=15.0, land_at_end=False
    )
    assert code == 0, summary
    assert summary["rmse_m"]["3d"] < 0.02
    truth = load_airframe("sih-quadx").hover_thrust_normalized
    assert summary["hover_thrust"]["estimated_at_10s"] == pytest.approx(truth, rel=0.03)
    assert summary["hover_thrust"]["estimated"] == pytest.approx(truth, rel=0.03)


def test_that_the_matched_vehicles_start_transient_is_faster(tmp_path: Path) -> None:
    # the grid's matched case, 15 s (python bench/bench_mismatch.py --cases matched: 100 s).
    # The switch comes while the take-off still climbs at 0.07 m/s: with the z chain on its
    # own snap weight once the hover thrust has settled (here from the start: the vehicle's
    # MPC_THR_HOVER agrees with the file's) the vertical transient peaks at 0.0090 m, on the
    # x and y chains' 3e-4 at 0.0147 m
    code, summary = run_with_sitl("helix-sih", tmp_path / "run", duration_s=15.0, land_at_end=False)
    assert code == 0, summary
    assert summary["max_error_m"] < 0.012
    assert summary["faults"]["qp_failed"] == 0


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["helix-sih", "--vehicle-airframe", "nope"], "--vehicle-airframe: got 'nope'"),
        (["MISSION"], "vehicle_mismatch.mass_scale: got 0.0, expected a factor from 0.1 to 10"),
    ],
)
def test_that_a_bad_vehicle_is_one_line_and_nothing_starts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], named: str
) -> None:
    from mission.cli import main

    mission = _mission(tmp_path, vehicle_mismatch={"mass_scale": 0.0})
    argv = [
        "run",
        *[mission if a == "MISSION" else a for a in args],
        "--out",
        str(tmp_path / "run"),
    ]
    assert main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and named in lines[0], lines
    assert not (tmp_path / "run").exists()
