"""End to end over loopback UDP: the bundled SITL (subprocess, lockstep) and the offboard
process, judged on the SITL's truth log."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mission.schema import ConfigError
from mission.sitl_run import run_with_sitl

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def helix_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[int, dict, Path]:
    out = tmp_path_factory.mktemp("helix")
    # Torque mode: the paper airframe's inertia (1.25 kg m^2) is beyond what the SITL's
    # PX4-tuned attitude/rate loops follow; see the report on attitude/rates modes.
    code, summary = run_with_sitl("helix", out, setpoint_mode="torque", duration_s=8.0)
    return int(code), summary, out


def test_that_a_short_helix_on_the_sitl_tracks_within_decimetres(helix_run):
    code, summary, out = helix_run
    assert code == 0
    assert summary["telemetry_source"] == "truth"
    assert summary["rmse_m"]["3d"] < 0.3
    assert summary["timing"]["steps"] >= 700
    assert (out / "mavlink.tlog").stat().st_size > 10_000
    assert (out / "truth.csv").exists()
    stored = json.loads((out / "summary.json").read_text())
    for key in ("rmse_m", "rmse_after_10s_m", "mission", "control_rate_hz", "faults", "link"):
        assert key in stored
    # the SITL's MPC_THR_HOVER is its airframe's: read, and it agrees with the model
    hover = summary["hover_thrust"]
    assert hover["param"] == "MPC_THR_HOVER"
    assert hover["vehicle"] == pytest.approx(hover["file"], rel=1e-6)


def test_that_flmpc_report_reads_the_finished_run(helix_run, capsys):
    from mission.cli import EXIT_NO_FIGURES, main

    _, _, out = helix_run
    try:  # the README's install has no plot extra: the table still, and its own exit code
        import matplotlib  # noqa: F401

        with_figures = True
    except ImportError:
        with_figures = False
    assert main(["report", str(out)]) == (0 if with_figures else EXIT_NO_FIGURES)
    assert "RMSE" in capsys.readouterr().out


def test_that_a_bad_mission_file_exits_2(tmp_path, capsys):
    import argparse

    from mission.cli import main
    from mission.offboard_cli import run_run_command

    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\ntrajectory: {kind: nope}\n")
    with pytest.raises(ConfigError):
        run_run_command(
            argparse.Namespace(
                mission=str(bad),
                out=tmp_path / "o",
                json=False,
                setpoint_mode=None,
                duration=None,
                lockstep=None,
            )
        )
    # Through the CLI once the lead registers the parsers; until then, main's handling.
    import mission.cli as cli

    parser = cli.build_parser()
    if "run" in parser._subparsers._group_actions[0].choices:  # type: ignore[union-attr]
        assert main(["run", str(bad)]) == 2


def test_that_no_land_leaves_the_vehicle_holding_armed_where_the_trajectory_ended(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import csv

    from mission.cli import main

    out = tmp_path / "run"
    assert main(["run", "helix-sih", "--duration", "4", "--no-land", "--out", str(out)]) == 0
    assert "not landing (--no-land): the vehicle holds, armed" in capsys.readouterr().err
    with (out / "truth.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    last = rows[-1]
    assert last["armed"] == "1" and last["nav_state"] == "4"  # AUTO.LOITER
    # left at once where the helix ended (no hold_s wait: no landing follows), holding
    # its height, not descending
    offboard = [r for r in rows if r["nav_state"] == "14"]
    end_down_m = float(offboard[-1]["pos_d_m"])
    assert float(last["pos_d_m"]) == pytest.approx(end_down_m, abs=0.3)
    assert float(last["vel_d_m_s"]) < 0.1  # NED: not descending (still climbing as the helix)
    assert float(last["t_s"]) - float(offboard[-1]["t_s"]) < 1.5
