"""``--controller nmpc`` before anything starts: without CasADi one line naming the install
command and exit 2; its ``controller.nmpc`` keys validated like every other key."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

import mission.sim
from mission.cli import main

INSTALL = "pip install -e '.[nmpc]'"


@pytest.fixture
def nothing_may_start(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("something was started")

    monkeypatch.setattr(mission.sim, "run_sim", refuse)
    monkeypatch.setattr(subprocess, "Popen", refuse)


@pytest.mark.usefixtures("nothing_may_start")
@pytest.mark.parametrize(
    "argv",
    [
        ["sim", "no3", "--controller", "nmpc"],
        ["run", "no3", "--controller", "nmpc"],
        ["offboard", "no3", "--controller", "nmpc", "--connect", "udpin://127.0.0.1:0"],
    ],
    ids=["sim", "run", "offboard"],
)
def test_that_a_missing_casadi_is_one_line_naming_the_install_and_exit_2(
    argv: list[str],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setitem(sys.modules, "casadi", None)  # import casadi raises ImportError
    code = main([*argv, "--out", str(tmp_path / "run")] if argv[0] != "sim" else argv)
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1, err
    assert INSTALL in err and err.startswith("flmpc: --controller: got 'nmpc'")
    assert not (tmp_path / "run").exists()


def test_that_a_campaign_with_nmpc_cases_names_the_install_without_casadi(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from mission.campaign import load_campaign
    from mission.schema import ConfigError

    monkeypatch.setitem(sys.modules, "casadi", None)
    path = tmp_path / "c.yaml"
    path.write_text("name: c\nmission: no3\ngrid: {controller: [flmpc, nmpc]}\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"grid\.controller\[1\].*pip install -e '\.\[nmpc\]'"):
        load_campaign(path)


@pytest.mark.usefixtures("nothing_may_start")
@pytest.mark.parametrize(
    ("key", "value", "expected"),
    [("solver", "sqp", "rti or ipopt"), ("qp_solver", "cplex", "osqp or qrqp or hpipm"),
     ("torque_fraction", 0.0, "in (0, 1]"), ("horizon_steps", 1, "an integer >= 2 or null")],
)  # fmt: skip
def test_that_a_bad_nmpc_key_is_one_line_and_exit_2(
    key: str, value: object, expected: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "m.yaml"
    path.write_text(
        f"name: m\ntrajectory: {{kind: helix}}\ncontroller: {{nmpc: {{{key}: {value!r}}}}}\n",
        encoding="utf-8",
    )
    code = main(["sim", str(path)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert f"controller.nmpc.{key}: got" in err and expected in err
