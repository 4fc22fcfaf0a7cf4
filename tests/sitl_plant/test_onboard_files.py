"""The vehicle's files: one log per arming cut from the truth log, named by UTC start."""

from __future__ import annotations

import datetime as dt

from sitl_plant.onboard_files import LOG_DIR, OnboardFiles
from sitl_plant.truth_log import TruthLogWriter
from tests.helpers.truth_flights import truth_flights

UNIX_AT_BOOT_S = dt.datetime(2026, 12, 23, 23, 59, 58, tzinfo=dt.UTC).timestamp()


def write(writer: TruthLogWriter, t_s: float, armed: bool) -> None:
    zero3 = (0.0, 0.0, 0.0)
    writer.write(t_s, zero3, zero3, (1.0, 0.0, 0.0, 0.0), zero3, zero3, (0.0,) * 4,
                 armed, 4, 4, 3, 1)  # fmt: skip


def test_that_each_arming_is_a_span_of_the_file_and_a_log_named_by_its_utc_start(tmp_path):
    path = tmp_path / "truth.csv"
    with TruthLogWriter(path, 4) as writer:
        for i, armed in enumerate([0, 1, 1, 0, 1, 0, 0, 0, 0, 0, 1, 1]):
            write(writer, i * 2 / 10, bool(armed))
        files = OnboardFiles(writer, UNIX_AT_BOOT_S)
        logs = files.logs()
        assert [(s.start_t_s, s.end_t_s) for s in writer.armed_spans] == [
            (0.2, 0.4), (0.8, 0.8), (2.0, 2.2),
        ]  # fmt: skip
        contents = [files.log_bytes(log) for log in logs]
    assert contents == truth_flights(path)
    assert [log.size_bytes for log in logs] == [len(c) for c in contents]
    # 23:59:58.2 and .8 share a second (the second gets _1); 2 s after boot is the next day
    assert [log.path for log in logs] == [
        f"{LOG_DIR}/2026-12-23/23_59_58.csv",
        f"{LOG_DIR}/2026-12-23/23_59_58_1.csv",
        f"{LOG_DIR}/2026-12-24/00_00_00.csv",
    ]
    assert logs[2].time_utc_s == int(UNIX_AT_BOOT_S) + 2


def test_that_the_tree_lists_directories_and_files_and_reads_only_files(tmp_path):
    with TruthLogWriter(tmp_path / "truth.csv", 4) as writer:
        write(writer, 0.0, True)
        files = OnboardFiles(writer, UNIX_AT_BOOT_S)
        (log,) = files.logs()
        assert [e.name for e in files.list_dir("/")] == ["fs"]
        assert [e.name for e in files.list_dir("fs/microsd/")] == ["log"]
        (day,) = files.list_dir(LOG_DIR)
        assert day.is_dir and day.name == "2026-12-23"
        (entry,) = files.list_dir(f"{LOG_DIR}/{day.name}")
        assert not entry.is_dir and entry.size_bytes == log.size_bytes
        assert files.read_file(log.path) == files.log_bytes(log)
        assert files.read_file(LOG_DIR) is None and files.list_dir(log.path) is None
        assert files.read_file("/etc/extras/component_general.json.xz") is None
        files.erase_logs()
        assert files.logs() == [] and files.list_dir(LOG_DIR) == []


def test_that_a_vehicle_without_truth_log_has_an_empty_log_directory():
    files = OnboardFiles(None, UNIX_AT_BOOT_S)
    assert files.logs() == [] and files.list_dir(LOG_DIR) == []
