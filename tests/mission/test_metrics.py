"""The tracking figures and the printed table."""

from __future__ import annotations

import re

import numpy as np

from mission.metrics import LABEL_WIDTH, format_table, rmse_by_axis, tracking_figures


def test_that_3d_rmse_is_the_root_of_the_summed_axis_mean_squares():
    error = np.array([[3.0, 0.0, 0.0], [0.0, 4.0, 0.0], [0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    rmse = rmse_by_axis(error)
    assert rmse.x_m == np.sqrt(10.0 / 4)
    assert rmse.three_d_m == np.sqrt((9 + 16 + 0 + 3) / 4)
    assert np.isclose(rmse.three_d_m, np.linalg.norm([rmse.x_m, rmse.y_m, rmse.z_m]))


def test_that_the_after_10_s_figures_leave_out_the_start():
    t = np.arange(0.0, 20.0, 0.01)
    error = np.where((t < 10.0)[:, None], [[1.0, 0.0, 0.0]], [[0.0, 0.0, 0.001]])
    summary = tracking_figures(t, error, np.zeros_like(error)).as_json()
    assert np.isclose(summary["rmse_after_10s_m"]["3d"], 0.001)
    assert np.isclose(summary["rmse_m"]["3d"], np.sqrt((1.0 + 1e-6) / 2))
    assert summary["max_error_after_10s_m"] == 0.001


def _column_ends(line: str) -> list[int]:
    return [m.end() for m in re.finditer(r"\S+", line)]


def test_that_every_row_of_the_table_lines_up_under_its_header():
    t = np.arange(0.0, 20.0, 0.01)
    error = np.full((t.size, 3), 0.01)
    summary = {
        **tracking_figures(t, error, np.zeros_like(error)).as_json(),
        "trajectory": {"kind": "helix"},
    }
    lines = format_table(summary).splitlines()
    header, rows = lines[0], lines[1:5]  # whole run, after 10 s, the paper's two rows
    assert [row[:LABEL_WIDTH].strip() for row in rows] == [
        "whole run", "after 10 s", "paper, without disturbance", "paper, with disturbance"
    ]  # fmt: skip
    for row in rows:  # the four figures end where their column names end
        assert _column_ends(row)[-4:] == _column_ends(header)[-4:], row
    assert rows[0].split()[-1] == f"{np.sqrt(3e-4):.4f}"


def test_that_the_papers_helix_rows_are_shown_only_beside_a_helix():
    t = np.arange(0.0, 20.0, 0.01)
    summary = tracking_figures(t, np.zeros((t.size, 3)), np.zeros((t.size, 3))).as_json()
    for kind, shown in (("helix", True), ("waypoint", False), ("figure-eight", False)):
        table = format_table({**summary, "trajectory": {"kind": kind}})
        assert ("paper, with disturbance" in table) is shown, kind
    assert "paper" not in format_table(summary)  # a run directory written before the key
