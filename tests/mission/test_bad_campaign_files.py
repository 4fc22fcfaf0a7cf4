"""Invalid campaign files, generated: always one line on stderr naming the campaign file
and what is wrong, exit code 2, and nothing started (no pool, no Ray, no directory)."""

from __future__ import annotations

import copy
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import mission.campaign_run as campaign_run
from mission.cli import main

VALID: dict[str, Any] = {
    "name": "generated",
    "mission": "helix",
    "timeout_s": 60.0,
    "fixed": {"duration_s": 2.0},
    "grid": {"wind.constant_m_s2[0]": [0.0, 0.1], "flight": ["sim"]},
    "sweeps": [{"inner_loop.attitude_time_constant_s": [0.2, 0.3]}],
    "monte_carlo": {"draws": 3, "seed": 1, "dimensions": {
        "wind.gust_seed": {"kind": "integers", "low": 0, "high": 99}}},
}  # fmt: skip
# (where, values that are wrong there whatever else the file says)
BAD: list[tuple[tuple[str, ...], list[Any]]] = [
    (("name",), ["", "   ", 3, None, [], {}]),
    (("mission",), ["no-such-mission", "./missing.yaml", 7, None, []]),
    (("timeout_s",), [0, -1.0, float("nan"), "long", True, None]),
    (("fixed",), ["text", 3, [1]]),
    (("fixed", "duration_s"), [-1.0, 0.0, 1e9, "x", None, True]),
    (("fixed", "flight"), ["air", 3, None]),
    (("fixed", "controller"), ["pid", "px4-position"]),  # the baseline needs lockstep
    (("fixed", "sensor_noise"), ["yes", 1, True]),  # and sensor noise too
    (("fixed", "land"), ["no", 0, False]),  # a bool, lockstep only (VALID flies in process)
    (("fixed", "seed"), [-1, 1.5, "s"]),
    (("grid",), ["text", 3, [1]]),
    (("grid", "wind.constant_m_s2[0]"), [[], "x", [99.0], [0.0, float("inf")], [[1.0]]]),
    (("grid", "wind.constant_m_s2[7]"), [[0.0]]),  # no such item
    (("grid", "controller.mpc.no_such_weight"), [[1.0]]),
    (("grid", "wind..x"), [[1.0]]),
    (("sweeps",), ["text", {}, [{}], [[1]]]),
    (("sweeps", 0, "inner_loop.attitude_time_constant_s"), [[-0.1], [5.0], ["slow"], []]),
    (("monte_carlo", "draws"), [0, -3, 1.5, "many"]),
    (("monte_carlo", "seed"), [-1, "s"]),
    (("monte_carlo", "dimensions", "wind.gust_seed"), [{"kind": "uniform", "low": 0.0, "high": 1.0},
                                                       {"kind": "integers", "low": 5, "high": 1},
                                                       {"kind": "beta"}, {"kind": "choice", "values": []}, 3]),
    (("monte_carlo", "dimensions", "inner_loop.rate_time_constant_s"), [{"kind": "normal", "mean": 0.0, "std": 0.0},
                                                                        {"kind": "uniform", "low": 2.0, "high": 3.0}]),
]  # fmt: skip
SETTABLE = st.sampled_from([(path, value) for path, values in BAD for value in values])
NAMES = st.from_regex(r"zz_[a-z]{1,8}", fullmatch=True)  # not a key of anything


def _set(doc: dict[str, Any], path: tuple[Any, ...], value: Any) -> None:
    node: Any = doc
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


def _assert_refused(tmp_path: Path, doc: dict[str, Any], capsys: pytest.CaptureFixture[str]) -> str:
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    out = tmp_path / "out"
    assert main(["campaign", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"flmpc: {path}: "), err
    assert " expected " in lines[0]
    assert not out.exists()  # nothing started
    return lines[0]


@pytest.fixture(autouse=True)
def _nothing_may_fly(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("a bad campaign started flying")

    monkeypatch.setattr(campaign_run, "run_on_pool", refuse)
    monkeypatch.setattr(campaign_run, "run_on_ray", refuse)


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(bad=SETTABLE)
def test_that_a_wrong_value_anywhere_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], bad: tuple[tuple[Any, ...], Any]
) -> None:
    doc = copy.deepcopy(VALID)
    where, value = bad
    _set(doc, where, value)
    line = _assert_refused(tmp_path, doc, capsys)
    top = str(where[0])
    assert top in line or "mission" in line or "<document>" in line, line


@settings(
    max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(section=st.sampled_from([(), ("fixed",), ("grid",), ("monte_carlo",)]), name=NAMES)
def test_that_an_unknown_key_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], section: tuple[str, ...], name: str
) -> None:
    doc = copy.deepcopy(VALID)
    node: Any = doc
    for key in section:
        node = node[key]
    node[name] = [1.0] if section == ("grid",) else 1.0
    line = _assert_refused(tmp_path, doc, capsys)
    assert name in line


def test_that_the_valid_file_is_valid(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "good.yaml"
    path.write_text(yaml.safe_dump(VALID), encoding="utf-8")
    assert main(["campaign", str(path), "--dry-run"]) == 0
    listed = capsys.readouterr().out.splitlines()
    assert listed[0].startswith("campaign generated: 12 cases over ")  # 2 x 1 x 2 x 3
    assert len(listed) == 1 + 12


def test_that_ray_missing_is_one_line_naming_the_install_command(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    path = tmp_path / "good.yaml"
    path.write_text(yaml.safe_dump(VALID), encoding="utf-8")
    assert main(["campaign", str(path), "--ray", "local", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["flmpc: --ray: got 'local', expected Ray installed (pip install -e '.[ray]')"]
    assert not (tmp_path / "out").exists()
