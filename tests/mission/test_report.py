"""``flmpc report``: the figures of a run directory, what it says when columns, files or
the plot extra are missing."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from mission import report, runs
from mission.cli import EXIT_BAD_INPUT, EXIT_NO_FIGURES, main
from sitl_plant.truth_log import TruthLogWriter

pytest.importorskip("matplotlib")

ALL_FIGURES = {
    "tracking_error.png", "attitude.png", "thrust_torque.png", "disturbance.png",
    "timing.png", "position.png", "path3d.png",
}  # fmt: skip


def sim_series(steps: int = 200) -> dict[str, np.ndarray]:
    """The columns of a ``flmpc sim --out`` run: a circle with a constant wind."""
    t = np.arange(steps) * 0.05
    ref = np.column_stack([np.cos(t), np.sin(t), 0.1 * t])
    pos = ref + 0.01 * np.exp(-t)[:, None]
    euler = np.column_stack([0.01 * np.sin(t), 0.01 * np.cos(t), 0 * t])
    return {
        "t_s": t, "pos_m": pos, "vel_m_s": 0 * pos, "ref_pos_m": ref,
        "d_hat_m_s2": np.tile([0.1, -0.05, 0.0], (steps, 1)) * (1 - np.exp(-t))[:, None],
        "wind_m_s2": np.tile([0.1, -0.05, 0.0], (steps, 1)), "thrust_n": 19.6 + 0 * t,
        "torque_n_m": 0.01 * euler, "V": np.zeros((steps, 4)), "solve_time_s": 1e-4 + 0 * t,
        "used_solver": 1 + 0 * t, "euler_rad": euler, "att_ref_euler_rad": euler + 1e-3,
    }  # fmt: skip


def write(run_dir: Path, series: dict[str, np.ndarray], **summary: object) -> Path:
    """A run directory as a run of the bundled mission no3 on the paper airframe leaves
    it (the bounds come from the two files)."""
    summary = {"mission": "no3", "airframe": "paper", **summary}
    runs.write_run(run_dir, series, summary)
    return run_dir


def draw(run_dir: Path) -> tuple[list[Path], list[str]]:
    run, notes = report.read_run_dir(run_dir)
    assert notes == []
    return report.draw_report(run_dir, run)


def test_that_every_figure_is_written_for_a_sim_run(tmp_path):
    written, notes = draw(write(tmp_path, sim_series(), control_rate_hz=20.0))
    assert {p.name for p in written} == ALL_FIGURES and notes == []
    assert all(p.stat().st_size > 10_000 for p in written)


def lines(fig) -> list[int]:
    return [len(ax.get_lines()) for ax in fig.axes]


def test_that_the_figures_have_the_axes_titles_and_lines_a_reader_expects(tmp_path):
    plt = report.import_pyplot()
    run, _ = report.read_run_dir(write(tmp_path, sim_series(), control_rate_hz=20.0))
    fig = report.tracking_error(plt, run)
    (ax,) = fig.axes
    assert ax.get_yscale() == "log" and ax.get_title() == "no3: tracking error per axis"
    assert [ln.get_label() for ln in ax.get_lines()] == ["|e_x|", "|e_y|", "|e_z|", "|e|"]
    expected = 0.01 * np.exp(-run.series["t_s"])  # the CSV keeps nine digits
    np.testing.assert_allclose(ax.get_lines()[0].get_ydata(), expected, atol=1e-8)
    fig = report.attitude(plt, run)
    assert fig.axes[0].get_title() == (
        "no3: attitude the reference asks for (flatness) against the vehicle's"
    )
    assert [ln.get_label() for ln in fig.axes[0].get_lines()] == ["vehicle", "reference"]
    assert lines(fig) == [2, 2, 2] and [a.get_ylabel() for a in fig.axes] == [
        "roll (deg)", "pitch (deg)", "yaw (deg)",
    ]  # fmt: skip
    fig = report.thrust_torque(plt, run)
    # the series and its two bounds on each axis (axhline is a line), the plan's on roll, pitch
    assert lines(fig) == [3, 5, 5, 3]
    assert fig.axes[1].get_lines()[3].get_ydata()[0] == pytest.approx(
        -0.25 * run.bounds.torque_max_n_m[0]
    )  # the missions' torque_fraction_for_snap
    assert fig.axes[0].get_lines()[2].get_ydata()[0] == pytest.approx(run.bounds.thrust_max_n)
    assert fig.axes[1].get_lines()[1].get_ydata()[0] == pytest.approx(-run.bounds.torque_max_n_m[0])
    fig = report.disturbance(plt, run)
    assert lines(fig) == [2, 2, 2] and "true wind unknown" not in fig.axes[0].get_title()
    fig = report.timing(plt, run)
    assert [ln.get_label() for ln in fig.axes[0].get_lines()] == ["MPC solve", "control period"]
    fig = report.position(plt, run, run)  # against itself: reference, run, other run
    assert lines(fig) == [3, 3, 3]
    fig = report.tracking_error(plt, run, run)
    assert fig.axes[0].get_lines()[-1].get_label() == "|e|, no3"
    fig = report.path3d(plt, run, None)
    assert fig.axes[0].get_zlabel() == "z (m)" and len(fig.axes[0].get_lines()) == 2
    plt.close("all")


def offboard_series() -> dict[str, np.ndarray]:
    """An offboard run's columns (``flmpc offboard``): no true wind, latency; rates
    setpoints, so no attitude setpoint."""
    s = sim_series()
    del s["wind_m_s2"]
    del s["att_ref_euler_rad"]
    s["att_sp_euler_rad"] = np.full_like(s["euler_rad"], np.nan)
    s["latency_s"] = 2e-3 + 0 * s["t_s"]
    return s


def test_that_an_offboard_run_says_what_it_lacks_in_its_titles(tmp_path):
    timing = {"mode": "realtime", "deadline_misses": 2, "deadline_miss_events": [[1.0, 2]]}
    run_dir = write(tmp_path, offboard_series(), control_rate_hz=20.0, timing=timing)
    written, notes = draw(run_dir)
    assert {p.name for p in written} == ALL_FIGURES and notes == []
    plt = report.import_pyplot()
    run, _ = report.read_run_dir(run_dir)
    assert (
        report.attitude(plt, run).axes[0].get_title().endswith("(no attitude setpoint in this run)")
    )
    assert report.disturbance(plt, run).axes[0].get_title().endswith("(true wind unknown)")
    fig = report.timing(plt, run)
    assert fig.axes[0].get_title() == "no3: timing (realtime), 2 deadline misses"
    labels = [ln.get_label() for ln in fig.axes[0].get_lines()]
    assert labels == ["MPC solve", "step latency", "control period", "deadline miss"]
    plt.close("all")


def test_that_a_flmpc_run_takes_the_true_wind_from_the_truth_log_in_enu(tmp_path):
    series = offboard_series()
    with TruthLogWriter(tmp_path / report.TRUTH_FILE, 4) as truth:
        for t in np.arange(0.0, 20.0, 0.5):  # boot 2 s before the offboard phase
            z3 = (0.0, 0.0, 0.0)
            truth.write(
                t, z3, z3, (1, 0, 0, 0), z3, (0.3, -0.2, 0.1), (0.0,) * 4, True, 14, 6, 0, 2
            )
    write(tmp_path, series, timing={"offboard_t0_s": 2.0})
    run, _ = report.read_run_dir(tmp_path)
    # NED (0.3, -0.2, 0.1) is ENU (-0.2, 0.3, -0.1)
    np.testing.assert_allclose(
        run.true_wind_m_s2, np.tile([-0.2, 0.3, -0.1], (len(series["t_s"]), 1))
    )


def test_that_missing_columns_are_notes_and_not_a_crash(tmp_path):
    series = {k: v for k, v in sim_series().items() if k in ("t_s", "pos_m", "ref_pos_m")}
    written, notes = draw(write(tmp_path, series))
    assert {p.name for p in written} == {"tracking_error.png", "position.png", "path3d.png"}
    assert sorted(notes) == [
        "attitude.png: not drawn: no euler_rad in the time series",
        "disturbance.png: not drawn: no d_hat_m_s2 in the time series (the observer was off)",
        "thrust_torque.png: not drawn: no thrust_n, torque_n_m in the time series",
        "timing.png: not drawn: no solve_time_s in the time series",
    ]


def test_that_a_run_without_series_prints_its_table_and_says_so(tmp_path, capsys):
    runs.write_summary(tmp_path, {"mission": "no3", "rmse_m": {"3d": 0.1}})
    assert main(["report", str(tmp_path)]) == 0
    out, err = capsys.readouterr()
    assert out == ""  # a summary cut short and no series: no table to print
    assert "no tracking table: the summary lacks rmse_after_10s_m" in err
    assert f"flmpc report: no time series: {tmp_path}: not a readable run directory" in err
    assert "tracking_error.png: not drawn: no t_s, pos_m, ref_pos_m in the time series" in err
    assert not list(tmp_path.glob("*.png"))


def test_that_a_directory_without_a_run_is_bad_input(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == EXIT_BAD_INPUT
    assert "not a run directory" in capsys.readouterr().err


def test_that_without_the_plot_extra_report_prints_the_table_and_how_to_get_figures(
    tmp_path, capsys, monkeypatch
):
    write(tmp_path, sim_series())
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib raises
    assert main(["report", str(tmp_path)]) == EXIT_NO_FIGURES
    out, err = capsys.readouterr()
    assert out.startswith("no3\nRMSE (m)")  # the table, from the series
    assert (
        err.splitlines()[-1]
        == "flmpc report: no figures: figures need matplotlib: pip install -e '.[plot]'"
    )
    assert not (tmp_path / "tracking_error.png").exists()  # (write_run drew the paper's)


def test_that_report_draws_and_lists_the_figures(tmp_path, capsys):
    write(tmp_path / "a", sim_series())
    write(tmp_path / "b", sim_series(), observer=False)
    assert main(["report", str(tmp_path / "a"), "--against", str(tmp_path / "b")]) == 0
    err = capsys.readouterr().err.splitlines()[-1]
    assert err.startswith("figures: ") and err.count(".png") == len(ALL_FIGURES)
    assert {p.name for p in (tmp_path / "a").glob("*.png")} == ALL_FIGURES
