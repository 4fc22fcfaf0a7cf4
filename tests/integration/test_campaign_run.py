"""Campaigns flown: one row per case on the process pool and on Ray, the same table row
for row (timing columns aside), a case that hangs or crashes recorded as such while the
campaign goes on, and an interrupted campaign resumed to the same table."""

from __future__ import annotations

import csv
import json
import math
import multiprocessing
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

import mission.campaign_run as campaign_run
from mission.campaign import load_campaign
from mission.campaign_run import is_volatile, run_campaign, table_rows
from tests.helpers import hanging_case
from tests.helpers.hanging_case import HANG_DURATION_S

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[2]
# A case's timeout in the hang tests: the hanging case sleeps (tests/helpers/hanging_case);
# the 0.5 s one beside it (its controller's set-up most of it) took over 5 s at a load of 25
# on 2 cores: three times that (the hanging case waits it out, in two tests).
HANG_TIMEOUT_S = 15.0
HANG = {
    "name": "hang",
    "mission": "helix",
    "timeout_s": HANG_TIMEOUT_S,
    "grid": {"duration_s": [HANG_DURATION_S, 0.5]},
}

SHORT = {
    "name": "short",
    "mission": "helix",
    "fixed": {"duration_s": 1.5},
    "grid": {"wind.constant_m_s2[0]": [0.0, 0.3]},
    "monte_carlo": {"draws": 2, "seed": 11, "dimensions": {
        "controller.mpc.weight_jerk": {"kind": "uniform", "low": 0.5, "high": 2.0}}},
}  # fmt: skip


def _campaign_file(folder: Path, doc: dict[str, Any]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{doc['name']}.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


def _csv(out: Path) -> list[dict[str, str]]:
    with (out / "results.csv").open(newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def _steady(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    """The rows without the columns that measure the machine (docs/campaigns.md)."""
    return [{k: v for k, v in row.items() if not is_volatile(k)} for row in rows]


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The short campaign flown once on a pool of two workers: (campaign file, out dir)."""
    root = tmp_path_factory.mktemp("campaign")
    path = _campaign_file(root, SHORT)
    out = root / "pool2"
    outcome = run_campaign(load_campaign(path), out, workers=2)
    assert outcome.counts["ok"] == 4 and outcome.flown == 4
    return path, out


def test_that_every_case_is_one_row_with_its_parameters_and_figures(
    reference: tuple[Path, Path],
) -> None:
    path, out = reference
    rows = _csv(out)
    campaign = load_campaign(path)
    assert [int(r["case"]) for r in rows] == [0, 1, 2, 3]
    assert [r["hash"] for r in rows] == [c.hash for c in campaign.cases]
    for row, case in zip(rows, campaign.cases, strict=True):
        assert row["status"] == "ok" and row["exit_code"] == "0" and row["error"] == ""
        assert float(row["param.wind.constant_m_s2[0]"]) == case.params["wind.constant_m_s2[0]"]
        assert (
            float(row["param.controller.mpc.weight_jerk"])
            == case.params["controller.mpc.weight_jerk"]
        )
        assert row["param.flight"] == "sim"
        assert 0.0 < float(row["rmse_m.3d"]) < 0.5  # 1.5 s from the paper's start: the catch-up
        assert float(row["sim_s"]) == pytest.approx(1.5)
        assert row["faults.qp_time_budget"] == "0"  # no wall-clock budget in process
        assert row["run_dir"] == ""
    # wind along x moves the flight: the table holds what each case flew
    assert rows[0]["rmse_m.x"] != rows[2]["rmse_m.x"]
    assert not any((out / "runs").iterdir())  # the run directories of ok cases are gone


def test_that_the_parquet_table_holds_the_csv_rows(reference: tuple[Path, Path]) -> None:
    pq = pytest.importorskip(
        "pyarrow.parquet", reason="pyarrow (the parquet extra) is not installed"
    )
    _, out = reference
    table = pq.read_table(out / "results.parquet").to_pylist()
    rows = _csv(out)
    assert [r["hash"] for r in table] == [r["hash"] for r in rows]
    assert [r["rmse_m.3d"] for r in table] == [float(r["rmse_m.3d"]) for r in rows]


def test_that_one_worker_gives_the_table_of_two(
    reference: tuple[Path, Path], tmp_path: Path
) -> None:
    path, out = reference
    run_campaign(load_campaign(path), tmp_path / "pool1", workers=1)
    assert _steady(_csv(tmp_path / "pool1")) == _steady(_csv(out))


def test_that_an_interrupted_campaign_resumes_to_the_same_table(
    reference: tuple[Path, Path], tmp_path: Path
) -> None:
    path, out = reference
    campaign = load_campaign(path)
    seen: list[str] = []

    def interrupt_once(row: dict[str, Any]) -> None:
        seen.append(row["hash"])
        if len(seen) == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_campaign(campaign, tmp_path / "resumed", workers=1, on_row=interrupt_once)
    before = len(table_rows(tmp_path / "resumed", campaign))
    assert 1 <= before < 4  # the flight in progress may have finished and been recorded
    again = run_campaign(campaign, tmp_path / "resumed", workers=2)
    assert again.skipped == before and again.flown == 4 - before
    assert _steady(_csv(tmp_path / "resumed")) == _steady(_csv(out))
    lines = (tmp_path / "resumed" / "results.jsonl").read_text().splitlines()
    assert len(lines) == 4  # no case flown twice


@pytest.mark.skipif(
    multiprocessing.get_start_method() != "fork", reason="the hang is patched into forked workers"
)
def test_that_a_case_past_its_timeout_is_recorded_and_the_campaign_goes_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(campaign_run, "write_mission", campaign_run.write_mission)  # undone after
    hanging_case.install()
    outcome = run_campaign(
        load_campaign(_campaign_file(tmp_path, HANG)), tmp_path / "out", workers=2
    )
    rows = _csv(tmp_path / "out")
    assert [r["status"] for r in rows] == ["timeout", "ok"]
    assert (
        rows[0]["error"] == f"no result within {HANG_TIMEOUT_S:g} s" and rows[0]["exit_code"] == ""
    )
    assert (tmp_path / "out" / rows[0]["run_dir"] / "mission.yaml").is_file()  # kept
    assert outcome.counts == {"ok": 1, "failed": 0, "timeout": 1, "crashed": 0}


@pytest.mark.skipif(
    multiprocessing.get_start_method() != "fork", reason="the crash is patched into forked workers"
)
def test_that_a_crashing_case_is_recorded_and_the_others_fly(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    fly = campaign_run._fly

    def crash_on_the_second(
        task: campaign_run.CaseTask, run_dir: Path
    ) -> tuple[int, dict[str, Any]]:
        if task.params["duration_s"] == 0.7:
            os._exit(3)  # as a segfault would: no exception, no result
        return fly(task, run_dir)

    monkeypatch.setattr(campaign_run, "_fly", crash_on_the_second)
    doc = {"name": "crash", "mission": "helix", "grid": {"duration_s": [0.5, 0.7, 0.9, 1.1]}}
    outcome = run_campaign(
        load_campaign(_campaign_file(tmp_path, doc)), tmp_path / "out", workers=2
    )
    rows = _csv(tmp_path / "out")
    assert [r["status"] for r in rows] == ["ok", "crashed", "ok", "ok"]
    assert "worker process died" in rows[1]["error"]
    assert outcome.flown == 4


def test_that_lockstep_cases_fly_over_mavlink_with_their_own_sitl(tmp_path: Path) -> None:
    doc = {
        "name": "lockstep", "mission": "helix-sih",
        "fixed": {"flight": "lockstep", "duration_s": 2.0, "trajectory.ramp_s": 0.5, "land": False,
                  "vehicle_mismatch.mass_scale": 1.25},  # the vehicle 25 % heavier than its file
        "grid": {"controller": ["flmpc", "px4-position"]},
    }  # fmt: skip
    run_campaign(
        load_campaign(_campaign_file(tmp_path, doc)), tmp_path / "out", workers=2, keep_runs=True
    )
    rows = _csv(tmp_path / "out")
    print("lockstep 2 s, whole-run RMSE:", [(r["controller"], r["rmse_m.3d"]) for r in rows])
    assert [(r["status"], r["exit_code"], r["controller"]) for r in rows] == [
        ("ok", "0", "flmpc"), ("ok", "0", "px4-position"),
    ]  # fmt: skip
    for row in rows:
        assert row["telemetry_source"] == "truth"  # judged on the SITL's truth log
        assert 0.0 < float(row["rmse_m.3d"]) < 0.3  # a 2 s helix entered over 0.5 s from a hover
        assert float(row["timing.steps"]) > 150
        # the case's mission key reached the SITL: the vehicle hovers at 1.25 x the file's thrust
        assert float(row["hover_thrust.vehicle"]) == pytest.approx(
            1.25 * float(row["hover_thrust.file"]), rel=1e-6
        )
        truth = (tmp_path / "out" / row["run_dir"] / "truth.csv").read_text().splitlines()
        last = dict(zip(truth[0].split(","), truth[-1].split(","), strict=True))
        assert (last["armed"], last["nav_state"]) == ("1", "4")  # land: false, held in AUTO.LOITER


def test_that_ray_tasks_give_the_pool_table_row_for_row(
    reference: tuple[Path, Path], tmp_path: Path
) -> None:
    ray = pytest.importorskip("ray", reason="ray is not installed (pip install -e '.[ray]')")
    path, out = reference
    ray.init(
        num_cpus=2, include_dashboard=False, logging_level="ERROR", log_to_driver=False,
        # the hook's module is the suite's: Ray's workers find it from the repository's root
        runtime_env={"worker_process_setup_hook": "tests.helpers.hanging_case.install",
                     "env_vars": {"PYTHONPATH": os.pathsep.join(filter(None, (str(REPO), os.environ.get("PYTHONPATH"))))}},
    )  # fmt: skip
    try:
        outcome = run_campaign(load_campaign(path), tmp_path / "ray", ray_address="local")
        run_campaign(
            load_campaign(_campaign_file(tmp_path, HANG)),
            tmp_path / "ray-hang",
            ray_address="local",
        )
    finally:
        ray.shutdown()
    assert outcome.counts["ok"] == 4
    ray_rows, pool_rows = _csv(tmp_path / "ray"), _csv(out)
    assert list(ray_rows[0]) == list(pool_rows[0])
    assert _steady(ray_rows) == _steady(pool_rows)
    # the timer works in Ray's workers too
    assert [r["status"] for r in _csv(tmp_path / "ray-hang")] == ["timeout", "ok"]
    timing = [k for k in pool_rows[0] if is_volatile(k)]
    assert "wall_s" in timing and "case_wall_s" in timing
    assert all(math.isfinite(float(r["case_wall_s"])) for r in ray_rows)


def test_that_a_lossy_downlink_drops_datagrams_that_the_case_summary_counts(tmp_path: Path) -> None:
    # One relay seed, two delays. In lockstep a delay costs wall time only; a lost tick's
    # ODOMETRY is sent again by the vehicle. What else a lost datagram carried (an ack, a
    # heartbeat) is not, and the vehicle's wall-clock re-sends shift which datagram is the
    # n-th: a lossy case may fail, and two runs may lose different ones (docs/campaigns.md).
    doc = {
        "name": "lossy", "mission": "helix-sih",
        "fixed": {"flight": "lockstep", "duration_s": 2.0, "trajectory.ramp_s": 0.5,
                  "relay.downlink.loss": 0.01, "relay.seed": 4},
        "grid": {"relay.delay_ms": [0.0, 1.0]},
    }  # fmt: skip
    run_campaign(
        load_campaign(_campaign_file(tmp_path, doc)), tmp_path / "out", workers=2, keep_runs=True
    )
    rows = _csv(tmp_path / "out")
    print("relay:", [(r["status"], r["error"], r["relay.downlink.dropped_loss"]) for r in rows])
    assert {r["status"] for r in rows} <= {"ok", "failed"}  # a flight, not a crash or a hang
    for row in rows:
        dropped = int(row["relay.downlink.dropped_loss"])
        assert 0 < dropped < int(row["relay.downlink.received"]) // 20  # about 1 %
        assert int(row["relay.uplink.dropped_loss"]) == 0
        summary = json.loads((tmp_path / "out" / row["run_dir"] / "summary.json").read_text())
        assert summary["relay"]["downlink"]["dropped_loss"] == dropped  # the case's summary.json
    assert int(rows[0]["relay.downlink.delayed"]) == 0 < int(rows[1]["relay.downlink.delayed"])


# The command itself in a subprocess, SIGINT to it at a set point: once the row of its
# STOP_AFTER-th case is recorded (the hook in run_campaign's on_row, as the command line
# calls it), not after a sleep.
STOP_AFTER = 2
# Python leaves SIGINT ignored if it starts so (a job a non-interactive shell put in the
# background): the driver is given Python's own handler, as a terminal's session has it.
INTERRUPTED_COMMAND = """
import os, signal, sys
signal.signal(signal.SIGINT, signal.default_int_handler)
import mission.campaign_cli as campaign_cli
run_campaign = campaign_cli.run_campaign
def with_stop(*args, **kwargs):
    rows = []
    def stop(row):
        rows.append(row)
        if len(rows) == int(sys.argv[1]):
            os.kill(os.getpid(), signal.SIGINT)  # as a terminal's Ctrl-C to the driver
    return run_campaign(*args, on_row=stop, **kwargs)
campaign_cli.run_campaign = with_stop
from mission.cli import main
sys.exit(main(sys.argv[2:]))
"""


def test_that_a_campaign_stopped_by_sigint_after_two_cases_resumes_to_the_uninterrupted_table(
    tmp_path: Path,
) -> None:
    doc = {
        "name": "sigint-at",
        "mission": "helix",
        "grid": {"duration_s": [1.0, 1.1, 1.2, 1.3, 1.4, 1.5]},
    }
    path = _campaign_file(tmp_path, doc)
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]))

    def command(out: Path) -> list[str]:
        return ["campaign", str(path), "--out", str(out), "--workers", "2"]

    out = tmp_path / "stopped"
    stopped = subprocess.run(
        [sys.executable, "-c", INTERRUPTED_COMMAND, str(STOP_AFTER), *command(out)],
        env=env, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert stopped.returncode == 130, stopped.stderr
    assert "run the same command again to resume" in stopped.stderr
    # a case still in flight on the other worker finishes and is recorded: one more, or
    # none when the two cases before the stop finished together (nothing was in flight)
    before = len(table_rows(out, load_campaign(path)))
    assert STOP_AFTER <= before <= STOP_AFTER + 1
    resumed = subprocess.run(
        [sys.executable, "-m", "mission.cli", *command(out)], env=env, capture_output=True,
        text=True, timeout=600,
    )  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr
    assert f"({before} from before, {6 - before} flown now): 6 ok" in resumed.stdout
    whole = subprocess.run(
        [sys.executable, "-m", "mission.cli", *command(tmp_path / "whole")], env=env,
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert whole.returncode == 0, whole.stderr
    assert _steady(_csv(out)) == _steady(_csv(tmp_path / "whole"))
    assert len((out / "results.jsonl").read_text().splitlines()) == 6  # none flown twice
