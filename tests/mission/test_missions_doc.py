"""docs/missions.md is the reference of the mission file: each section's table has a row
for every key of its spec and no row for a key the loader would refuse; the defaults
written as plain numbers or booleans are the spec's; every bundled mission is listed."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Any

import pytest

from mission.config import (
    InnerLoopSpec,
    LinkSpec,
    Mission,
    SafetySpec,
    StartSpec,
    VehicleMismatchSpec,
    WindSpec,
    bundled_missions,
)
from mission.trajectory_specs import FigureEightSpec, HelixSpec, WaypointSpec

DOC = (Path(__file__).resolve().parents[2] / "docs" / "missions.md").read_text(encoding="utf-8")
# the heading (or bold trajectory kind) that opens each spec's table
SECTIONS = {
    "## Top level": Mission, "## `wind`": WindSpec, "## `start`": StartSpec,
    "## `inner_loop`": InnerLoopSpec, "## `link`": LinkSpec, "## `safety`": SafetySpec,
    "## `vehicle_mismatch`": VehicleMismatchSpec,
    "**`waypoint`**": WaypointSpec, "**`helix`**": HelixSpec, "**`figure-eight`**": FigureEightSpec,
}  # fmt: skip


def _rows(opening: str) -> dict[str, str]:
    """key -> default cell of the first table after ``opening``."""
    start = DOC.index(opening)
    table = re.search(r"((?:^\|.*\n)+)", DOC[start:], re.M)
    assert table is not None, opening
    rows: dict[str, str] = {}
    for line in table.group(1).splitlines()[2:]:  # past the header and the rule
        cells = [c.strip() for c in line.strip("|").split("|")]
        for key in re.findall(r"`(\w+)`", cells[0]):
            rows[key] = cells[1]
    return rows


def _fields(spec: type) -> dict[str, Any]:
    return {f.name: f.default for f in dataclasses.fields(spec) if f.init and f.name != "kind"}


@pytest.mark.parametrize("opening", SECTIONS, ids=[s.__name__ for s in SECTIONS.values()])
def test_that_the_section_documents_exactly_the_specs_keys(opening):
    assert set(_rows(opening)) == set(_fields(SECTIONS[opening]))


@pytest.mark.parametrize("opening", SECTIONS, ids=[s.__name__ for s in SECTIONS.values()])
def test_that_plain_defaults_are_the_specs(opening):
    fields = _fields(SECTIONS[opening])
    for key, cell in _rows(opening).items():
        written = cell.strip("`")
        if written in ("true", "false"):
            assert fields[key] is (written == "true"), key
        elif re.fullmatch(r"-?\d+(\.\d+)?(e-?\d+)?", written):
            assert fields[key] == pytest.approx(float(written)), key


def test_that_every_bundled_mission_is_listed():
    listed = set(re.findall(r"`([\w-]+)`", DOC[DOC.index("## The bundled missions") :]))
    assert set(bundled_missions()) - listed == set()
