"""mission.live_record: the run directory kept current while the flight goes (a process
killed in flight leaves the rows and a summary so far)."""

from __future__ import annotations

import csv
import json

import numpy as np

from mission.live_record import LiveRecord
from offboard.flight_log import FlightLog
from offboard.pilots import PilotStep
from offboard.setpoints import RatesSetpoint
from offboard.state import VehicleState


def _add(log: FlightLog, t_s: float, error_m: float) -> None:
    state = VehicleState(t_s, np.array([error_m, 0.0, 1.0]), np.zeros(3), np.array([1.0, 0, 0, 0]),
                         np.zeros(3))  # fmt: skip
    log.add(
        state, PilotStep(RatesSetpoint(np.zeros(3), 0.4), None, np.array([0.0, 0.0, 1.0])), 0.001
    )


def test_that_rows_are_appended_each_period_and_the_summary_says_so_far(tmp_path):
    now = [0.0]
    log = FlightLog()
    record = LiveRecord(tmp_path, log, lambda: {"mission": "m"}, lambda: "offboard",
                        clock=lambda: now[0], period_s=1.0)  # fmt: skip
    for i in range(5):
        _add(log, 0.1 * i, 0.1 * i)
        record.update()
    assert not (tmp_path / "timeseries.csv").exists()  # not a period yet
    now[0] = 1.0
    record.update()
    for i in range(5, 8):
        _add(log, 0.1 * i, 0.1 * i)
    now[0] = 2.0
    record.update()
    with (tmp_path / "timeseries.csv").open() as handle:
        rows = list(csv.reader(handle))
    assert rows[0][:2] == ["t_s", "pos_m[0]"] and len(rows) == 1 + 8
    assert [float(r[0]) for r in rows[1:]] == [round(0.1 * i, 9) for i in range(8)]
    summary = json.loads((tmp_path / "summary.json").read_text())
    errors = 0.1 * np.arange(8)
    assert (
        summary["partial"] is True and summary["phase"] == "offboard" and summary["mission"] == "m"
    )
    assert summary["steps"] == 8 and summary["max_error_m"] == np.float64(errors.max())
    assert abs(summary["rmse_m"]["3d"] - float(np.sqrt(np.mean(errors**2)))) < 1e-12
    record.close()
    _add(log, 0.8, 0.0)
    now[0] = 9.0
    record.update()  # closed: the run's end owns the files
    assert len((tmp_path / "timeseries.csv").read_text().splitlines()) == 9
