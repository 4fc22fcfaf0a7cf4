"""docs/missions.md is the reference of the mission file: every key the loader accepts
and every bundled mission is in it (a key added to a spec without its line fails here)."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

from mission.config import (
    InnerLoopSpec,
    LinkSpec,
    Mission,
    SafetySpec,
    StartSpec,
    WindSpec,
    bundled_missions,
)
from mission.trajectories import FigureEightSpec, HelixSpec, WaypointSpec

DOC = (Path(__file__).resolve().parents[2] / "docs" / "missions.md").read_text(encoding="utf-8")
SPECS = [
    Mission,
    WindSpec,
    StartSpec,
    InnerLoopSpec,
    LinkSpec,
    SafetySpec,
    WaypointSpec,
    HelixSpec,
    FigureEightSpec,
]


def _documented_keys() -> set[str]:
    # a key is documented where a table row starts with it: "| `key` |" (or "`a`, `b`")
    return {
        key
        for row in re.findall(r"^\| (`[^|]+`) \|", DOC, re.M)
        for key in re.findall(r"`([\w-]+)`", row)
    }


@pytest.mark.parametrize("spec", SPECS, ids=[s.__name__ for s in SPECS])
def test_that_every_key_of_the_spec_has_its_row(spec):
    keys = {f.name for f in dataclasses.fields(spec) if f.init and f.name != "kind"}
    assert keys - _documented_keys() == set()


def test_that_every_bundled_mission_is_listed():
    assert set(bundled_missions()) - _documented_keys() == set()
