"""Campaign files: expansion of grids, sweeps and seeded draws into cases, the case hash,
the dotted-path overlay onto the base mission, and the one-line errors."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from mission.campaign import (
    Case,
    bundled_campaigns,
    case_hash,
    case_mission,
    link_impairment,
    load_campaign,
    mission_document,
)
from mission.schema import ConfigError


def _write(tmp_path: Path, doc: dict[str, Any]) -> Path:
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


def test_that_a_grid_is_the_product_of_its_values_in_file_order(tmp_path: Path) -> None:
    doc = {
        "name": "g",
        "mission": "helix",
        "grid": {"duration_s": [1.0, 2.0], "wind.gust_seed": [1, 2, 3]},
    }
    campaign = load_campaign(_write(tmp_path, doc))
    pairs = [(c.params["duration_s"], c.params["wind.gust_seed"]) for c in campaign.cases]
    assert pairs == [(1.0, 1), (1.0, 2), (1.0, 3), (2.0, 1), (2.0, 2), (2.0, 3)]
    assert [c.index for c in campaign.cases] == list(range(6))
    assert campaign.dimensions == ["duration_s", "wind.gust_seed"]
    # run options take their defaults, and are part of the parameters (and the hash)
    assert campaign.cases[0].params["flight"] == "sim"
    assert campaign.cases[0].params["controller"] == "flmpc"
    assert campaign.cases[0].params["mission"] == "helix"


def test_that_sweeps_vary_one_dimension_at_a_time_crossed_with_the_grid(tmp_path: Path) -> None:
    doc = {
        "name": "s", "mission": "helix", "fixed": {"duration_s": 1.0},
        "grid": {"flight": ["sim", "lockstep"]},
        "sweeps": [{"inner_loop.attitude_time_constant_s": [0.1, 0.3]}, {"wind.gust_seed": [5]}],
    }  # fmt: skip
    cases = load_campaign(_write(tmp_path, doc)).cases
    assert len(cases) == 2 * (2 + 1)
    varied = [
        (
            c.params["flight"],
            c.params.get("inner_loop.attitude_time_constant_s"),
            c.params.get("wind.gust_seed"),
        )
        for c in cases
    ]
    assert varied[:3] == [("sim", 0.1, None), ("sim", 0.3, None), ("sim", None, 5)]
    assert all(c.params["duration_s"] == 1.0 for c in cases)


def test_that_monte_carlo_draws_are_seeded_and_per_dimension(tmp_path: Path) -> None:
    mc = {"draws": 50, "seed": 3, "dimensions": {
        "wind.gust_seed": {"kind": "integers", "low": 0, "high": 9},
        "controller.mpc.weight_jerk": {"kind": "uniform", "low": 0.5, "high": 2.0},
    }}  # fmt: skip
    doc = {"name": "m", "mission": "helix", "grid": {"duration_s": [1.0, 2.0]}, "monte_carlo": mc}
    first = load_campaign(_write(tmp_path, doc), check_missions=False).cases
    again = load_campaign(_write(tmp_path, doc), check_missions=False).cases
    assert [c.params for c in first] == [c.params for c in again]
    seeds = [c.params["wind.gust_seed"] for c in first]
    weights = np.array([c.params["controller.mpc.weight_jerk"] for c in first])
    assert set(seeds) <= set(range(10)) and len(set(seeds)) > 5
    assert weights.min() >= 0.5 and weights.max() < 2.0
    # draw i is the same at every grid point (common random numbers) ...
    by_duration = {d: [c.params["controller.mpc.weight_jerk"] for c in first if c.params["duration_s"] == d]
                   for d in (1.0, 2.0)}  # fmt: skip
    assert by_duration[1.0] == by_duration[2.0]
    # ... and a dimension's draws do not change when another dimension is added
    mc["dimensions"]["wind.gust_correlation_time_s"] = {"kind": "normal", "mean": 2.0, "std": 0.1}
    more = load_campaign(_write(tmp_path, doc), check_missions=False).cases
    assert [c.params["controller.mpc.weight_jerk"] for c in more] == list(weights)
    other_seed = load_campaign(
        _write(tmp_path, {**doc, "monte_carlo": {**mc, "seed": 4}}), check_missions=False
    )
    assert [c.params["controller.mpc.weight_jerk"] for c in other_seed.cases] != list(weights)


def test_that_the_case_hash_is_canonical_and_stable() -> None:
    params = {"b": [1.0, 2.0], "a": "x", "flight": "sim"}
    assert case_hash(params) == case_hash(dict(reversed(params.items())))
    assert case_hash(params) != case_hash({**params, "a": "y"})
    assert case_hash({"duration_s": 1.0}) != case_hash({"duration_s": 1})  # JSON keeps 1.0 apart
    assert len(case_hash(params)) == 16 and int(case_hash(params), 16) >= 0
    # a pinned value: a campaign's table must resume on another machine and Python
    assert case_hash({"mission": "helix", "flight": "sim"}) == "69c3b73108fe81f9"


def test_that_repeated_cases_are_flown_once(tmp_path: Path) -> None:
    mc = {
        "draws": 20,
        "seed": 1,
        "dimensions": {"wind.gust_seed": {"kind": "choice", "values": [1, 2]}},
    }
    cases = load_campaign(
        _write(tmp_path, {"name": "r", "mission": "helix", "monte_carlo": mc})
    ).cases
    assert sorted(c.params["wind.gust_seed"] for c in cases) == [1, 2]
    assert len({c.hash for c in cases}) == len(cases)


def test_that_dotted_keys_lay_over_the_mission_document(tmp_path: Path) -> None:
    case = Case(0, {"mission": "no4", "flight": "sim", "controller": "flmpc", "sensor_noise": False,
                    "wind.constant_m_s2[0]": 0.2, "controller.mpc.weight_jerk": 3.0,
                    "vehicle_mismatch.mass_scale": 1.2}, {})  # fmt: skip
    document = mission_document(case, tmp_path / "c.yaml")
    assert document["wind"]["constant_m_s2"] == [0.2, -0.08, 0.0]  # no4's y kept
    assert document["wind"]["sines_x"][0][0] == 0.03
    assert document["controller"]["mpc"]["weight_jerk"] == 3.0
    assert document["vehicle_mismatch"] == {"mass_scale": 1.2}  # laid over as any key
    # in process the solver gets no wall-clock budget (a flight must not depend on load)
    assert document["controller"]["mpc"]["solver_time_limit_s"] == 1e10
    lockstep = Case(0, {**case.params, "flight": "lockstep"}, {})
    assert (
        "solver_time_limit_s"
        not in mission_document(lockstep, tmp_path / "c.yaml")["controller"]["mpc"]
    )


def test_that_an_index_into_a_list_the_mission_lacks_takes_the_default(tmp_path: Path) -> None:
    params = {"mission": "helix", "flight": "sim", "controller": "flmpc", "sensor_noise": False,
              "wind.constant_m_s2[2]": -0.1}  # fmt: skip
    mission = case_mission(Case(0, params, {}), tmp_path / "c.yaml", tmp_path)
    assert mission.wind.constant_m_s2 == (0.0, 0.0, -0.1)
    assert mission.controller.mpc.solver_time_limit_s == 1e10


@pytest.mark.parametrize(
    ("doc", "line"),
    [
        ({"grid": {"duration_s": [1.0, -3.0]}},
         "grid.duration_s[1]: got -3.0, expected 0 < duration <= 7200 s (mission key duration_s)"),
        ({"grid": {"wind.constant_m_s2[1]": [0.0, 99.0]}},
         "grid.wind.constant_m_s2[1][1]: got 99.0, expected |value| <= 19.62 m/s^2 (mission key wind.constant_m_s2[1])"),
        ({"fixed": {"controller.mpc.wieght_jerk": 1.0}},
         "fixed.controller.mpc.wieght_jerk: got 1.0, expected no such key"),
        ({"grid": {"controller": ["px4-position"]}},
         "grid.controller[0]: got 'px4-position', expected flmpc or nmpc with flight: sim"),
        ({"fixed": {"flight": "air"}}, "fixed.flight: got 'air', expected one of 'sim', 'lockstep'"),
        ({"fixed": {"sensor_noise": True}}, "fixed.sensor_noise: got True, expected false with flight: sim"),
        ({"grid": {"vehicle_mismatch.mass_scale": [1.5]}},
         "grid.vehicle_mismatch.mass_scale[0]: got 1.5, expected flight: lockstep for vehicle_mismatch.mass_scale"),
        ({"fixed": {"flight": "lockstep"}, "grid": {"vehicle_mismatch.mass_scale": [20.0]}},
         "grid.vehicle_mismatch.mass_scale[0]: got 20.0, expected a factor from 0.1 to 10 (mission key vehicle_mismatch.mass_scale)"),
        ({"mission": "no-such-mission"}, "mission: got 'no-such-mission', expected a bundled mission"),
        ({"grid": {"wind.gust_seed": []}}, "grid.wind.gust_seed: got [], expected a non-empty list of values"),
        ({"grid": {"a..b": [1]}}, "grid.a..b: got 'a..b', expected a run option"),
        ({"monte_carlo": {"draws": 0, "seed": 1}}, "monte_carlo.draws: got 0, expected 1 to 1000000 draws"),
        ({"monte_carlo": {"draws": 2, "seed": 1, "dimensions": {"wind.gust_seed": {"kind": "uniform", "low": 1.0, "high": 2.0}}}},
         "monte_carlo.dimensions.wind.gust_seed: got 1."),
        ({"monte_carlo": {"draws": 2, "seed": 1, "dimensions": {"duration_s": {"kind": "beta"}}}},
         "monte_carlo.dimensions.duration_s.kind: got 'beta', expected one of 'uniform', 'normal', 'integers', 'choice'"),
        ({"grid": {"duration_s": [1.0]}, "fixed": {"duration_s": 2.0}},
         "grid.duration_s: got 'duration_s', expected a dimension set once (also in fixed)"),
        ({"timeout_s": 0}, "timeout_s: got 0.0, expected 0 < timeout <= 86400 s"),
        ({"sweeps": [{}]}, "sweeps[0]: got {}, expected a mapping of dimensions"),
        ({"fixed": {"relay.downlink.loss": 0.1}},
         "fixed.relay.downlink.loss: got 0.1, expected flight: lockstep for relay.downlink.loss"),
        ({"fixed": {"flight": "lockstep"}, "grid": {"relay.downlink.loss": [0.1, 1.5]}},
         "grid.relay.downlink.loss[1]: got 1.5, expected a probability in [0, 1]"),
        ({"fixed": {"flight": "lockstep"}, "grid": {"relay.loss": [0.1]}},
         "grid.relay.loss[0]: got 0.1, expected 0 on the uplink in lockstep"),
        ({"fixed": {"flight": "lockstep", "relay.downlink.lost": 0.1}},
         "fixed.relay.downlink.lost: got 0.1, expected a relay key (loss, delay_ms,"),
        ({"fixed": {"flight": "lockstep", "relay.jitter_ms": "lots"}},
         "fixed.relay.jitter_ms: got 'lots', expected a number"),
    ],
)  # fmt: skip
def test_that_a_bad_campaign_is_one_line_naming_the_campaign_key(
    tmp_path: Path, doc: dict[str, Any], line: str
) -> None:
    path = _write(tmp_path, {"name": "bad", "mission": "helix", **doc})
    with pytest.raises(ConfigError) as err:
        load_campaign(path)
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: ")
    assert line in message, message


def test_that_the_bundled_campaigns_expand() -> None:
    assert {"paper", "robustness"} <= set(bundled_campaigns())
    paper = load_campaign("paper")
    assert len(paper.cases) == 4 * 20
    assert {c.params["mission"] for c in paper.cases} == {"no1", "no2", "no3", "no4"}
    # robustness sets the SITL vehicle's mismatch against the controller's airframe
    robustness = load_campaign("robustness")
    assert {c.params["controller"] for c in robustness.cases} == {"flmpc", "px4-position"}
    assert any("vehicle_mismatch.mass_scale" in c.params for c in robustness.cases)
    assert len(load_campaign("wind-sweep").cases) == 18


def test_that_relay_keys_make_the_case_link_impairment_and_not_mission_keys(tmp_path: Path) -> None:
    doc = {
        "name": "link", "mission": "helix-sih",
        "fixed": {"flight": "lockstep", "relay.delay_ms": 20.0, "relay.jitter_ms": 5.0},
        "grid": {"relay.downlink.loss": [0.0, 0.1], "seed": [7]},
    }  # fmt: skip
    campaign = load_campaign(_write(tmp_path, doc))
    first, second = campaign.cases
    link = link_impairment(second.params)
    assert link is not None
    assert link.downlink.loss == 0.1 and link.uplink.loss == 0.0  # the direction's key alone
    assert link.uplink.delay_ms == link.downlink.delay_ms == 20.0  # relay.KEY: both directions
    assert link.downlink.jitter_ms == 5.0
    assert link.seed == 7  # the case's seed, unless relay.seed says
    assert link_impairment({**second.params, "relay.seed": 3}).seed == 3  # type: ignore[union-attr]
    assert not any(k.startswith("relay.") for k in second.mission_overrides)
    assert "relay" not in mission_document(second, campaign.path)
    assert first.hash != second.hash
    assert link_impairment({"flight": "lockstep", "seed": None}) is None  # no relay keys: no relay


def test_that_land_is_a_run_option_absent_from_cases_that_do_not_set_it(tmp_path: Path) -> None:
    doc = {"name": "land", "mission": "helix-sih", "fixed": {"flight": "lockstep"},
           "grid": {"land": [False, True]}}  # fmt: skip
    held, landed = load_campaign(_write(tmp_path, doc)).cases
    assert held.params["land"] is False and landed.params["land"] is True
    assert "land" not in held.mission_overrides and "land" not in mission_document(held, tmp_path)
    plain = load_campaign(_write(tmp_path, {**doc, "grid": {"seed": [1]}})).cases[0]
    assert "land" not in plain.params  # the hash of a case that does not set it is unchanged
