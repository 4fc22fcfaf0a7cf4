"""Run directories: what write_run and the background SeriesWriter leave behind, read back."""

from pathlib import Path

import numpy as np
import pytest

from mission import runs


def flight_series(steps: int = 50) -> dict[str, np.ndarray]:
    t = np.arange(steps) * 0.01
    pos = np.column_stack([np.sin(t), np.cos(t), t])
    return {"t_s": t, "pos_m": pos, "ref_pos_m": pos + 0.01, "thrust_n": 9.81 + 0.0 * t}


def assert_series_equal(read: dict[str, np.ndarray], written: dict[str, np.ndarray]) -> None:
    assert set(read) == set(written)
    for name, values in written.items():
        np.testing.assert_allclose(read[name], values, rtol=1e-8, atol=1e-12)


def test_that_a_run_reads_back_as_written(tmp_path: Path) -> None:
    series = flight_series()
    runs.write_run(tmp_path, series, {"rmse_m": {"3d": 0.01}})
    read, summary = runs.read_run(tmp_path)
    assert_series_equal(read, series)
    assert summary == {"rmse_m": {"3d": 0.01}}


def test_that_the_series_writer_writes_in_a_child_and_cleans_up(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(runs, "figures_installed", lambda: True)  # the child's path either way
    series = flight_series()
    writer = runs.SeriesWriter(tmp_path, series)
    writer.finish()
    runs.write_summary(tmp_path, {"exit_code": 0})
    read, _ = runs.read_run(tmp_path)
    assert_series_equal(read, series)
    assert not (tmp_path / runs.HANDOVER_FILE).exists()


def test_that_without_the_plot_extra_the_series_is_written_without_a_child(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(runs, "figures_installed", lambda: False)
    monkeypatch.setattr(runs.subprocess, "Popen", lambda *a, **k: pytest.fail("a child started"))
    series = flight_series()
    writer = runs.SeriesWriter(tmp_path, series)
    assert not (tmp_path / runs.SERIES_FILE).exists()  # at the end, as with a child
    writer.finish()
    runs.write_summary(tmp_path, {})
    read, _ = runs.read_run(tmp_path)
    assert_series_equal(read, series)
    assert not (tmp_path / runs.HANDOVER_FILE).exists()


@pytest.mark.parametrize("executable", ["/bin/false", "/nonexistent/python"])
def test_that_a_failed_child_leaves_a_complete_run_anyway(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, executable: str
) -> None:
    monkeypatch.setattr(runs.sys, "executable", executable)
    monkeypatch.setattr(runs, "figures_installed", lambda: True)
    series = flight_series()
    writer = runs.SeriesWriter(tmp_path, series)
    writer.finish()  # the child failed (exit 1) or never started: written here instead
    runs.write_summary(tmp_path, {})
    read, _ = runs.read_run(tmp_path)
    assert_series_equal(read, series)
    assert not (tmp_path / runs.HANDOVER_FILE).exists()


def test_that_flmpc_run_spins_in_lockstep_only_with_a_free_cpu_for_each_process(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from mission import offboard_cli, sitl_run

    def machine(cpus: int, load: float) -> None:
        monkeypatch.setattr(
            offboard_cli.os, "sched_getaffinity", lambda pid: set(range(cpus)), raising=False
        )
        monkeypatch.setattr(offboard_cli.os, "getloadavg", lambda: (load, load, load))

    machine(2, 0.3)  # an idle machine's background
    assert offboard_cli._lockstep_spin(None) == sitl_run.RUN_LOCKSTEP_SPIN_S
    assert offboard_cli._lockstep_spin(0.0) == 0.0  # asked for: as asked
    machine(2, 1.0)  # one CPU busy with other work: the spinners would take it
    assert offboard_cli._lockstep_spin(None) == 0.0
    machine(8, 4.0)  # a suite or a campaign on a big machine: still four CPUs free
    assert offboard_cli._lockstep_spin(None) == sitl_run.RUN_LOCKSTEP_SPIN_S
    machine(1, 0.0)  # one CPU: the spinner would hold it
    assert offboard_cli._lockstep_spin(None) == 0.0
    assert offboard_cli._lockstep_spin(0.002) == 0.002


def test_that_the_sitl_counters_file_round_trips_and_a_missing_or_foreign_one_reads_none(
    tmp_path: Path,
) -> None:
    from mission.sitl_launch import read_counters_file, write_counters_file

    path = tmp_path / "sitl-counters.json"
    assert read_counters_file(path) is None  # a killed SITL wrote none
    write_counters_file(path, 12.5, {"message": 1200, "bad_data": 0})
    assert read_counters_file(path) == {"message": 1200, "bad_data": 0}
    assert not path.with_name(path.name + ".partial").exists()
    path.write_text("[1, 2]")
    assert read_counters_file(path) is None
    path.write_text("not json")
    assert read_counters_file(path) is None
