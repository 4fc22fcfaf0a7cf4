"""``flmpc run`` in lockstep is deterministic end to end: the same mission gives the same
truth log, byte for byte, whatever the wall clock did (commands act at the tick they were
decided on: the vehicle waits for the tick's answer, which follows them), and whether
the two processes sleep while they wait or spin (``flmpc run``'s default), or the SITL
is exec'd or forked from the forkserver (``mission.sitl_process``), changes nothing."""

from __future__ import annotations

from pathlib import Path

import pytest

from mission import sitl_run
from mission.sitl_process import ForkedSitl, SitlChild, SitlLauncher
from mission.sitl_run import RUN_LOCKSTEP_SPIN_S, run_with_sitl

pytestmark = pytest.mark.integration


def test_that_two_runs_of_a_mission_write_identical_truth_logs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # the first SITL exec'd, the second forked
    launcher = SitlLauncher(exec_first=1)
    children: list[SitlChild] = []

    def start(*args: object, **kwargs: object) -> SitlChild:
        children.append(launcher.start(*args, **kwargs))  # type: ignore[arg-type]
        return children[-1]

    monkeypatch.setattr(sitl_run, "start_sitl_process", start)
    logs, counters = [], []
    for name, spin in (("sleeping", 0.0), ("spinning", RUN_LOCKSTEP_SPIN_S)):
        code, summary = run_with_sitl(
            "helix", tmp_path / name, duration_s=4.0, lockstep_spin_s=spin
        )
        assert code == 0, summary
        logs.append((tmp_path / name / "truth.csv").read_bytes().splitlines())
        counters.append((summary["sitl_counters"], summary["link"]["counters"]))
        # the SITL child's own count of what it read, from the file it writes at exit
        assert summary["sitl_counters"]["message"] > 1000, summary["sitl_counters"]
    assert [isinstance(child, ForkedSitl) for child in children] == [False, True]
    assert len(logs[0]) > 1000  # arming, takeoff, 4 s of helix, landing: 100 rows a second
    first_difference = next(
        (k for k, (a, b) in enumerate(zip(*logs, strict=False)) if a != b), None
    )
    assert first_difference is None and len(logs[0]) == len(logs[1]), (
        f"rows {len(logs[0])} and {len(logs[1])}, first different row {first_difference}: "
        f"{logs[0][first_difference or 0]!r} / {logs[1][first_difference or 0]!r}; counters {counters}"
    )
