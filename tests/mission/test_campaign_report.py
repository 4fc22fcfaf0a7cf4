"""The campaign report's groups and percentiles, on rows made up here."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from mission.campaign_report import group_stats, levels, report_lines
from mission.cli import main


def _row(
    case: int, controller: str, mass: float | None, rmse: float, status: str = "ok"
) -> dict[str, Any]:
    row: dict[str, Any] = {"case": case, "hash": f"h{case}", "status": status, "param.controller": controller,
                           "param.vehicle_mismatch.mass_scale": mass, "rmse_m.3d": rmse, "max_error_after_10s_m": 2 * rmse}  # fmt: skip
    return row


ROWS = [
    _row(0, "flmpc", 0.5, 0.01), _row(1, "flmpc", 0.5, 0.03), _row(2, "flmpc", 1.5, 0.05),
    _row(3, "px4-position", 0.5, 0.02), _row(4, "px4-position", 1.5, 9.0, "failed"), _row(5, "flmpc", None, 0.02),
]  # fmt: skip


def test_that_a_group_counts_failures_and_takes_percentiles_of_the_ok_cases() -> None:
    stats = group_stats(ROWS[:3])
    assert stats["n"] == 3 and stats["failed"] == 0
    assert stats["rmse_m.3d"] == pytest.approx([0.03, 0.046, 0.05])  # p50, p90, max
    failed = group_stats(ROWS[3:5])
    assert failed["failed"] == 1 and failed["rmse_m.3d"] == pytest.approx([0.02, 0.02, 0.02])
    assert failed["rmse_after_10s_m.3d"] is None  # no such figure in these rows


def test_that_the_report_has_a_line_per_value_and_controller() -> None:
    lines = report_lines(ROWS)
    assert lines[0] == "6 cases: 1 failed, 5 ok"
    table = {tuple(line.split()[:5]) for line in lines[2:]}
    assert ("vehicle_mismatch.mass_scale", "=", "0.5", "flmpc", "2") in table
    assert (
        "vehicle_mismatch.mass_scale",
        "=",
        "(base)",
        "flmpc",
        "1",
    ) in table  # a sweep's other cases
    failed = [line for line in lines if "= 1.5" in line and "px4-position" in line]
    assert failed[0].split()[4:6] == ["1", "1"]  # n, failed


def test_that_many_draws_are_grouped_in_quartiles() -> None:
    rows = [{"hash": str(i), "param.wind.gust_seed": i} for i in range(100)]
    labels, order = levels(rows, "param.wind.gust_seed")
    assert len(order) == 4 and order[0].startswith("q1 [0, 24.75]")
    assert [labels.count(name) for name in order] == [25, 25, 25, 25]


def test_that_the_report_command_reads_a_campaign_directory(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "results.jsonl").write_text(
        "".join(json.dumps(r) + "\n" for r in ROWS) + '{"cut sho'
    )
    assert main(["campaign", "report", str(tmp_path), "--by", "vehicle_mismatch.mass_scale"]) == 0
    out = capsys.readouterr().out
    assert "6 cases: 1 failed, 5 ok" in out
    assert main(["campaign", "report", str(tmp_path / "nothing")]) == 2
    assert "no results.jsonl" in capsys.readouterr().err
