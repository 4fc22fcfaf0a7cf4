"""The autopilot's inner-loop lag: identified from steps flown over MAVLink, and the
tracking error with the lag modelled in the controller's setpoints and without it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from mission.cli import main
from mission.config import load_mission
from mission.identify import identify, inner_loop_document
from mission.sitl_run import run_with_sitl
from offboard.process import ExitCode

pytestmark = pytest.mark.integration


def test_that_identify_fits_the_sitl_inner_loop_and_missions_can_use_it(
    start_sitl, tmp_path: Path
) -> None:
    sitl = start_sitl("--lockstep", "--no-gcs")
    code, fit = identify(f"udpin://127.0.0.1:{sitl.api_port}", "sih-quadx", 5.0, tmp_path / "run")
    assert code == 0 and fit is not None
    print({k: round(v, 3) for k, v in fit.figures.items()})
    assert fit.problems == ()
    # The SITL reads setpoints as PX4 does and identify sends them as a flight does (the
    # PX4 profile's type_mask, the controller's rate; rate steps rates-only from 1 s
    # before): PX4 SIH reaches 90 % of a 10 deg step at 0.434 s with body rates ignored
    # (px4-attitude-step.json), of a 60 deg/s rate step at 0.13 s flown rates-only
    # (README; 0.143-0.173 s in px4-rate-step.json). Within 15 %.
    for axis in ("roll", "pitch"):
        assert fit.figures[f"attitude_{axis}_t90_s"] == pytest.approx(0.434, rel=0.15)
        assert 0.85 * 0.13 <= fit.figures[f"rate_{axis}_t90_s"] <= 1.15 * 0.173
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["identify"]["figures"] == pytest.approx(fit.figures, nan_ok=True)
    assert not any(k.startswith("rmse") for k in summary)  # no tracking figures
    assert summary["controller"] == "identify"
    lag_file = tmp_path / "inner-loop.yaml"
    lag_file.write_text(yaml.safe_dump(inner_loop_document(fit.figures, "test")))
    mission_file = tmp_path / "mission.yaml"
    helix_sih = "name: m\nairframe: sih-quadx\nstart: {takeoff_altitude_m: 5.0}\ntrajectory: {kind: helix, ramp_s: 10.0}\n"
    mission_file.write_text(helix_sih + "inner_loop_file: inner-loop.yaml\n")
    mission = load_mission(mission_file)
    assert mission.inner_loop.attitude_time_constant_s == pytest.approx(
        fit.figures["attitude_time_constant_s"], abs=1e-3
    )
    # flown with the file, helix-sih is no worse than with the airframe's inner_loop
    # (15 s here; 100 s: 0.0011 against 0.0012 m, bench/attitude_body_rates.py)
    defaults_file = tmp_path / "defaults.yaml"
    defaults_file.write_text(helix_sih)
    identified = run_with_sitl(
        str(mission_file), tmp_path / "identified", duration_s=15.0, land_at_end=False
    )
    defaults = run_with_sitl(
        str(defaults_file), tmp_path / "defaults", duration_s=15.0, land_at_end=False
    )
    assert identified[0] == defaults[0] == ExitCode.OK
    print(
        f"helix-sih 30 s, identified {identified[1]['rmse_m']['3d']:.5f} m, defaults {defaults[1]['rmse_m']['3d']:.5f} m"
    )
    assert identified[1]["rmse_m"]["3d"] <= defaults[1]["rmse_m"]["3d"]


def test_that_identify_refuses_a_poor_fit_and_writes_no_file(
    start_sitl, tmp_path: Path, capsys
) -> None:
    # an attitude gain a twelfth of PX4's: the 10 deg steps are still short of 90 % when
    # the plan levels again (tau ~2 s)
    sitl = start_sitl(
        "--lockstep", "--no-gcs", "--param", "MC_ROLL_P=0.5", "--param", "MC_PITCH_P=0.5"
    )
    output = tmp_path / "inner-loop.yaml"
    code = main(
        ["identify", "--connect", f"udpin://127.0.0.1:{sitl.api_port}", "--output", str(output)]
    )
    err = capsys.readouterr().err
    assert code == int(ExitCode.FLIGHT_FAILED)
    assert "attitude_roll step: never reached 90 %" in err
    assert "attitude_pitch step: never reached 90 %" in err
    assert f"fit refused, {output} not written" in err
    assert not output.exists()


def _helix_from_hover(tmp_path: Path, model_lag: bool) -> Path:
    path = tmp_path / f"helix-lag-{model_lag}.yaml"
    path.write_text(
        "name: helix-from-hover\nairframe: sih-quadx\nduration_s: 10.0\n"
        "start: {takeoff_altitude_m: 5.0}\ntrajectory: {kind: helix}\n"
        f"setpoint_mode: attitude\ninner_loop: {{model_lag: {str(model_lag).lower()}}}\n"
    )
    return path


def test_that_modelling_the_inner_loop_lag_is_what_makes_attitude_setpoints_track(
    tmp_path: Path,
) -> None:
    with_lag = run_with_sitl(
        str(_helix_from_hover(tmp_path, True)), tmp_path / "lag", land_at_end=False
    )[1]
    without = run_with_sitl(
        str(_helix_from_hover(tmp_path, False)), tmp_path / "nolag", land_at_end=False
    )[1]
    print(
        f"3D RMSE with the lag model {with_lag['rmse_m']['3d']:.4f} m, without {without['rmse_m']['3d']:.4f} m"
    )
    assert with_lag["rmse_m"]["3d"] <= 0.1
    # the default is the better choice (by how much is the docs' figure, not a test's: an
    # option made better must not fail here, only one made better than the default)
    assert with_lag["rmse_m"]["3d"] < without["rmse_m"]["3d"]


def _paper_helix(tmp_path: Path, inner_loop: str) -> Path:
    path = tmp_path / f"paper-helix-{len(inner_loop)}.yaml"
    path.write_text(
        "name: paper-helix\nairframe: paper\nduration_s: 20.0\n"
        f"trajectory: {{kind: helix}}\nsetpoint_mode: rates\n{inner_loop}"
    )
    return path


def test_that_rates_setpoints_track_on_the_paper_airframe_with_its_own_lag(
    tmp_path: Path, capsys
) -> None:
    """paper.yaml carries the lag `flmpc identify` fits on the SITL's loop for it (rate
    0.271 s); with PX4 SIH's 0.06 s the same helix in rates mode runs away until the
    tracking guard ends it."""
    code, own = run_with_sitl(str(_paper_helix(tmp_path, "")), tmp_path / "own", land_at_end=False)
    sih_lag = "inner_loop: {attitude_time_constant_s: 0.19, rate_time_constant_s: 0.06}\n"
    code_sih, wrong = run_with_sitl(
        str(_paper_helix(tmp_path, sih_lag)), tmp_path / "sih", land_at_end=False
    )
    print(f"rates mode, 3D RMSE with the airframe's lag {own['rmse_m']['3d']:.4f} m, with SIH's "
          f"{wrong['rmse_m']['3d']:.4f} m (exit {int(code_sih)})")  # fmt: skip
    assert code == ExitCode.OK
    assert own["rmse_m"]["3d"] <= 0.08  # 0.056 m over these 20 s (0.025 m over 100 s)
    assert code_sih == ExitCode.FLIGHT_FAILED
    assert "safety.max_tracking_error_m" in capsys.readouterr().err  # the guard ended it
    assert wrong["rmse_m"]["3d"] >= 10.0 * own["rmse_m"]["3d"]
