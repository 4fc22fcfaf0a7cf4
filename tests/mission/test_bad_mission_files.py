"""Invalid mission files, generated: always one line on stderr naming what is wrong,
exit code 2, and nothing started (no simulation, no SITL process, no link)."""

from __future__ import annotations

import copy
import dataclasses
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import mission.sim
from mission.cli import main
from mission.config import Mission, WindSpec
from mission.trajectory_specs import FigureEightSpec
from offboard.controller_params import ControllerParams

VALID: dict[str, Any] = {
    "name": "generated",
    "airframe": "sih-quadx",
    "duration_s": 20.0,
    "trajectory": {"kind": "figure-eight", "amplitude_m": 2.0, "peak_speed_m_s": 1.0},
    "wind": {"constant_m_s2": [0.1, 0.0, 0.0]},
    "controller": {
        "rate_hz": 100.0,
        "mpc": {"horizon_steps": 20},
        "observer": {"bandwidth_rad_s": 2.0},
    },
    "setpoint_mode": "attitude",
    "start": {"takeoff_altitude_m": 5.0},
    "connect": "udpin://0.0.0.0:14540",
}
PATHS = [
    ("name",), ("airframe",), ("duration_s",), ("trajectory",), ("trajectory", "kind"),
    ("trajectory", "amplitude_m"), ("trajectory", "peak_speed_m_s"), ("wind",), ("wind", "constant_m_s2"),
    ("controller", "rate_hz"), ("controller", "mpc", "horizon_steps"), ("controller", "observer", "bandwidth_rad_s"),
    ("setpoint_mode",), ("start", "takeoff_altitude_m"), ("connect",),
]  # fmt: skip
BAD_VALUES = st.one_of(
    st.sampled_from(
        [-1.0, 0.0, -1e9, 1e12, float("nan"), float("inf"), "text", True, None, [], {}, [1, 2]]
    ),
    st.text(max_size=8),
    st.integers(min_value=-(10**6), max_value=0),
)


FIELDS = {
    where: {f.name for f in dataclasses.fields(spec)}
    for where, spec in (("", Mission), ("controller", ControllerParams), ("trajectory", FigureEightSpec), ("wind", WindSpec))
}  # fmt: skip


def _set(doc: dict[str, Any], path: tuple[str, ...], value: Any) -> None:
    node = doc
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


def _delete(doc: dict[str, Any], path: tuple[str, ...]) -> None:
    node = doc
    for key in path[:-1]:
        node = node[key]
    del node[path[-1]]


@pytest.fixture(autouse=True)
def nothing_may_start(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("something was started for an invalid mission file")

    monkeypatch.setattr(mission.sim, "run_sim", refuse)
    monkeypatch.setattr(subprocess, "Popen", refuse)


def _check(tmp_path: Path, text: str, capsys: pytest.CaptureFixture[str], command: str) -> None:
    path = tmp_path / "mission.yaml"
    path.write_text(text, encoding="utf-8")
    code = main([command, str(path)])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1, err
    assert err.startswith("flmpc: ") and "Traceback" not in err


SETTINGS = settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


@SETTINGS
@given(path=st.sampled_from(PATHS), value=BAD_VALUES, command=st.sampled_from(["sim", "run"]))
def test_that_a_wrong_value_is_one_line_and_exit_2(tmp_path, capsys, path, value, command) -> None:
    if path == ("name",) and isinstance(value, str) and value.strip():
        return  # any non-empty text is a valid name
    if path == ("wind",) and value == {}:
        return  # an empty wind section is still air
    doc = copy.deepcopy(VALID)
    _set(doc, path, value)
    text = yaml.safe_dump(doc)
    if yaml.safe_load(text) == VALID:
        return  # the mutation happened to be valid
    _check(tmp_path, text, capsys, command)


@SETTINGS
@given(
    path=st.sampled_from(
        [("name",), ("trajectory",), ("trajectory", "kind"), ("trajectory", "amplitude_m")]
    )
)
def test_that_a_missing_key_is_one_line_and_exit_2(tmp_path, capsys, path) -> None:
    doc = copy.deepcopy(VALID)
    _delete(doc, path)
    _check(tmp_path, yaml.safe_dump(doc), capsys, "sim")


@SETTINGS
@given(
    key=st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=12),
    where=st.sampled_from(["", "controller", "trajectory", "wind"]),
)
def test_that_an_unknown_key_is_one_line_and_exit_2(tmp_path, capsys, key, where) -> None:
    doc = copy.deepcopy(VALID)
    node = doc if not where else doc[where]
    if key in node or key in FIELDS[where]:
        return  # a real key of that section (an optional one is valid with a number)
    node[key] = 1.0
    _check(tmp_path, yaml.safe_dump(doc), capsys, "sim")


@SETTINGS
@given(
    text=st.one_of(
        st.text(max_size=200), st.binary(max_size=200).map(lambda b: b.decode("latin-1"))
    )
)
def test_that_non_yaml_or_non_mapping_text_is_one_line_and_exit_2(tmp_path, capsys, text) -> None:
    try:
        parsed = yaml.safe_load(text)
    except yaml.YAMLError:
        parsed = None
    if isinstance(parsed, dict) and parsed.get("trajectory") is not None:
        return  # astronomically unlikely to be a valid mission; skip rather than guess
    _check(tmp_path, text, capsys, "sim")


@pytest.mark.parametrize(
    "url",
    ["udp:14540", "udpin://0.0.0.0", "serial:///dev/ttyAMA0", "tcp://host:99999", "ftp://x:1"],
)
def test_that_a_bad_link_url_names_connect(tmp_path, capsys, url) -> None:
    doc = copy.deepcopy(VALID)
    doc["connect"] = url
    path = tmp_path / "mission.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    assert main(["offboard", str(path)]) == 2
    err = capsys.readouterr().err
    assert (
        err.startswith(f"flmpc: {path}: connect: got {url!r}, expected ") and err.count("\n") == 1
    )
    assert main(["offboard", "helix", "--connect", url]) == 2  # the flag: the same check
    assert f"flmpc: --connect: got {url!r}" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("change", "command", "named"),
    [
        ({"duration_s": 4.0, "trajectory": {"kind": "helix", "ramp_s": 10.0}}, "sim", "trajectory.ramp_s"),
        ({"duration_s": 3.0, "trajectory": {"kind": "waypoint", "target_m": [1, 1, 1], "smooth": True,
                                            "transfer_s": 5.0}}, "sim", "trajectory.transfer_s"),
        ({"physics_rate_hz": 200.0}, "run", "physics_rate_hz"),  # flmpc sim flies it
        ({"physics_rate_hz": 333.0}, "run", "physics_rate_hz"),
    ],
)  # fmt: skip
def test_that_what_does_not_fit_is_named_before_anything_starts(
    tmp_path, capsys, change, command, named
) -> None:
    doc = {**copy.deepcopy(VALID), **change}
    path = tmp_path / "mission.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    assert main([command, str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"flmpc: {path}: {named}: got ") and err.count("\n") == 1, err
    if command == "sim":  # also with a longer flight: the mission as written must fit
        assert main([command, str(path), "--duration", "30"]) == 2
