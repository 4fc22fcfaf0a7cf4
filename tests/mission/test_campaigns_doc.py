"""docs/campaigns.md is the campaign file's reference: a row for every key of the file and
every run option, every bundled campaign listed with its number of cases, and the list of
timing columns the one the code leaves out of determinism."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

from mission.campaign import (
    OPTIONAL_RUN_OPTIONS,
    RUN_OPTIONS,
    CampaignSpec,
    bundled_campaigns,
    load_campaign,
)
from mission.campaign_run import VOLATILE_PREFIXES

DOC = (Path(__file__).resolve().parents[2] / "docs" / "campaigns.md").read_text(encoding="utf-8")


def _first_column(opening: str) -> list[str]:
    start = DOC.index(opening)
    table = re.search(r"((?:^\|.*\n)+)", DOC[start:], re.M)
    assert table is not None, opening
    return [line.split("|")[1].strip() for line in table.group(1).splitlines()[2:]]


def test_that_every_key_of_the_file_has_a_row() -> None:
    keys = [cell.strip("`") for cell in _first_column("| key | default | meaning |")]
    assert keys == [f.name for f in dataclasses.fields(CampaignSpec)]


def test_that_every_run_option_has_a_row() -> None:
    options = [cell.strip("`") for cell in _first_column("| option | default | meaning |")]
    assert options == [*RUN_OPTIONS, *OPTIONAL_RUN_OPTIONS]


def test_that_every_bundled_campaign_is_listed_with_its_cases() -> None:
    rows = {}
    start = DOC.index("## Bundled campaigns")
    for line in DOC[start:].splitlines():
        match = re.match(r"^\| `([a-z-]+)` \| (\d+), (\w+) \|", line)
        if match:
            rows[match.group(1)] = (int(match.group(2)), match.group(3))
    assert sorted(rows) == bundled_campaigns()
    for name, (cases, flight) in rows.items():
        campaign = load_campaign(name, check_missions=False)  # checked in test_campaign.py
        assert len(campaign.cases) == cases, name
        assert {c.params["flight"] for c in campaign.cases} == {
            "lockstep" if flight == "lockstep" else "sim"
        }


def test_that_the_timing_columns_listed_are_the_ones_left_out() -> None:
    start = DOC.index("except the columns that")
    listed = re.findall(r"`([a-z_.0-9*]+)`", DOC[start : DOC.index("is_volatile(column)", start)])
    prefixes = {p.rstrip(".") for p in VOLATILE_PREFIXES}
    written = {c.removesuffix(".*").removesuffix("*") for c in listed}
    assert written == prefixes
