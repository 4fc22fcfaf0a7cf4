"""Airframe files: the bundled vehicles and the errors of bad files."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from numpy.testing import assert_allclose

from mission.airframes import bundled_airframes, load_airframe
from mission.schema import ConfigError, read_yaml
from sitl_plant.airframe import G_M_S2

PX4_PARAMS = Path(__file__).resolve().parents[1] / "data" / "px4-sih" / "px4-params.json"


def test_that_both_bundled_airframes_load() -> None:
    assert {"paper", "sih-quadx"} <= set(bundled_airframes())
    for name in bundled_airframes():
        assert load_airframe(name).name == name


def test_that_the_paper_airframe_has_the_papers_values() -> None:
    af = load_airframe("paper")
    assert af.mass_kg == 2.0
    assert af.inertia_kg_m2 == (1.25, 1.25, 2.5)
    assert af.rotor_inertia_kg_m2 == 5e-5
    assert af.thrust_coeff_n_s2 == 2.5e-5
    assert af.torque_coeff_n_m_s2 == 0.5e-6
    assert af.motor_time_constant_s == 0.0 and af.drag_n_s_m == 0.0
    assert af.max_thrust_n == pytest.approx(64.0)
    assert af.max_thrust_n / (af.mass_kg * G_M_S2) == pytest.approx(3.26, abs=0.01)
    arms = [math.hypot(*r.position_frd_m[:2]) for r in af.rotors]
    assert_allclose(arms, 0.25, rtol=1e-15)


def test_that_the_paper_mixer_in_flu_is_its_equation_7() -> None:
    af = load_airframe("paper")
    b, d, l = 2.5e-5, 0.5e-6, 0.25  # noqa: E741
    k = math.sqrt(2) / 2 * l * b
    eq7 = np.array(
        [
            [b, b, b, b],
            [k, -k, -k, k],
            [k, k, -k, -k],
            [d, -d, d, -d],
        ]
    )
    frd_to_flu = np.diag([1.0, 1.0, -1.0, -1.0])  # thrust and roll unchanged; y, z flip
    assert_allclose(frd_to_flu @ af.mixer_matrix(), eq7, rtol=1e-12, atol=0.0)


def test_that_sih_quadx_matches_the_px4_parameters() -> None:
    af = load_airframe("sih-quadx")
    assert af.hover_thrust_normalized == pytest.approx(0.4905)  # PX4 measured 0.49
    p = json.loads(PX4_PARAMS.read_text())
    assert af.mass_kg == pytest.approx(p["SIH_MASS"])
    assert_allclose(af.inertia_kg_m2, [p["SIH_IXX"], p["SIH_IYY"], p["SIH_IZZ"]], rtol=1e-6)
    assert af.max_rotor_thrust_n == pytest.approx(p["SIH_T_MAX"])
    assert af.torque_coeff_n_m_s2 * af.rotor_speed_max_rad_s**2 == pytest.approx(
        p["SIH_Q_MAX"], rel=1e-6
    )
    assert af.motor_time_constant_s == pytest.approx(p["SIH_T_TAU"], rel=1e-6)
    assert af.drag_n_s_m == pytest.approx(p["SIH_KDV"])
    assert af.rotational_damping_n_m_s_rad == pytest.approx(p["SIH_KDW"], rel=1e-6)
    assert len(af.rotors) == p["CA_ROTOR_COUNT"]
    for i, rotor in enumerate(af.rotors):
        x, y, _ = rotor.position_frd_m
        assert math.copysign(1.0, x) == p[f"CA_ROTOR{i}_PX"]
        assert math.copysign(1.0, y) == p[f"CA_ROTOR{i}_PY"]
        assert abs(x) == pytest.approx(p["SIH_L_PITCH"]) and abs(y) == pytest.approx(
            p["SIH_L_ROLL"]
        )
        assert rotor.spin == math.copysign(1, p[f"CA_ROTOR{i}_KM"])


def test_that_a_path_loads_like_a_name(tmp_path: Path) -> None:
    data = read_yaml(Path(__file__).resolve().parents[2] / "mission" / "airframes" / "paper.yaml")
    path = write(tmp_path, data)
    assert load_airframe(path) == load_airframe("paper")
    assert load_airframe(str(path)) == load_airframe("paper")


# -- bad files ---------------------------------------------------------------------------


def paper_data() -> dict[str, Any]:
    return read_yaml(Path(__file__).resolve().parents[2] / "mission" / "airframes" / "paper.yaml")


def write(tmp_path: Path, data: dict[str, Any]) -> Path:
    path = tmp_path / "airframe.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def load_error(tmp_path: Path, data: dict[str, Any]) -> ConfigError:
    path = write(tmp_path, data)
    with pytest.raises(ConfigError) as info:
        load_airframe(path)
    assert str(path) in str(info.value)
    return info.value


def test_that_a_missing_key_is_named(tmp_path: Path) -> None:
    data = paper_data()
    del data["mass_kg"]
    err = load_error(tmp_path, data)
    assert err.key == "mass_kg" and "required" in err.expected


def test_that_a_wrong_type_is_named(tmp_path: Path) -> None:
    data = paper_data()
    data["inertia_kg_m2"] = [1.25, "heavy", 2.5]
    err = load_error(tmp_path, data)
    assert (err.key, err.value, err.expected) == ("inertia_kg_m2[1]", "heavy", "a number")


def test_that_a_negative_mass_is_refused(tmp_path: Path) -> None:
    data = paper_data()
    data["mass_kg"] = -2.0
    err = load_error(tmp_path, data)
    assert (err.key, err.value) == ("mass_kg", -2.0)
    assert "> 0" in err.expected
    assert "mass_kg: got -2.0, expected" in str(err)


def test_that_an_unknown_key_is_refused(tmp_path: Path) -> None:
    data = paper_data()
    data["mass_kgs"] = 2.0
    err = load_error(tmp_path, data)
    assert err.key == "mass_kgs" and "no such key" in err.expected


def test_that_a_bad_spin_names_its_rotor(tmp_path: Path) -> None:
    data = paper_data()
    data["rotors"][2]["spin"] = 2
    err = load_error(tmp_path, data)
    assert (err.key, err.value) == ("rotors[2].spin", 2)
    assert "+1" in err.expected and "-1" in err.expected


@pytest.mark.parametrize(
    ("change", "key"),
    [
        ({"rotor_speed_max_rad_s": 0.0}, "rotor_speed_max_rad_s"),
        ({"rotor_speed_min_rad_s": -1.0}, "rotor_speed_min_rad_s"),
        ({"motor_time_constant_s": -0.01}, "motor_time_constant_s"),
        ({"drag_n_s_m": -1.0}, "drag_n_s_m"),
        ({"thrust_coeff_n_s2": 0.0}, "thrust_coeff_n_s2"),
        ({"inertia_kg_m2": [1.0, 1.0, 0.0]}, "inertia_kg_m2[2]"),
        ({"inertia_kg_m2": [1.0, 1.0, 5.0]}, "inertia_kg_m2"),
        ({"name": " "}, "name"),
    ],
)
def test_that_out_of_range_values_are_refused(
    tmp_path: Path, change: dict[str, Any], key: str
) -> None:
    data = paper_data()
    data.update(change)
    assert load_error(tmp_path, data).key == key


def test_that_fewer_than_four_rotors_are_refused(tmp_path: Path) -> None:
    data = paper_data()
    data["rotors"] = data["rotors"][:3]
    err = load_error(tmp_path, data)
    assert (err.key, err.value) == ("rotors", 3)


def test_that_a_rank_deficient_layout_is_refused(tmp_path: Path) -> None:
    data = paper_data()
    for rotor in data["rotors"]:
        rotor["spin"] = 1  # no yaw authority
    err = load_error(tmp_path, data)
    assert err.key == "rotors" and "full-rank" in err.expected


def test_that_an_unknown_airframe_name_lists_the_bundled_ones() -> None:
    with pytest.raises(ConfigError) as info:
        load_airframe("no-such-frame")
    assert "paper" in info.value.expected and "sih-quadx" in info.value.expected


def test_that_a_missing_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError):
        load_airframe(tmp_path / "absent.yaml")


def test_that_a_bad_controller_section_is_named_in_the_airframe_file(tmp_path: Path) -> None:
    data = paper_data()
    data["controller"] = {"mpc": {"weight_snap": -1.0}}
    err = load_error(tmp_path, data)
    assert (err.key, err.value) == ("controller.mpc.weight_snap", -1.0)


# -- the airframe's controller section under a mission -------------------------------------


def mission_on(tmp_path: Path, airframe: Path, controller: dict[str, Any] | None) -> Path:
    doc: dict[str, Any] = {"name": "m", "airframe": str(airframe), "trajectory": {"kind": "helix"}}
    if controller is not None:
        doc["controller"] = controller
    path = tmp_path / "mission.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


def test_that_missions_start_from_their_airframes_controller_section(tmp_path: Path) -> None:
    from mission.config import load_mission
    from offboard.controller_params import MpcParams

    data = paper_data()
    data["controller"] = {"rate_hz": 50.0, "mpc": {"weight_snap": 2e-5, "weight_jerk": 3e-3}}
    airframe = write(tmp_path, data)
    plain = load_mission(mission_on(tmp_path, airframe, None)).controller
    assert (plain.rate_hz, plain.mpc.weight_snap, plain.mpc.weight_jerk) == (50.0, 2e-5, 3e-3)
    # the mission's keys win one by one; the rest stay the airframe's
    own = {"mpc": {"weight_snap": 4e-5}, "observer": {"bandwidth_rad_s": 1.0}}
    mixed = load_mission(mission_on(tmp_path, airframe, own)).controller
    assert (mixed.rate_hz, mixed.mpc.weight_snap, mixed.mpc.weight_jerk) == (50.0, 4e-5, 3e-3)
    assert mixed.observer.bandwidth_rad_s == 1.0
    assert mixed.mpc.weight_position == MpcParams().weight_position  # in neither: the default


def test_that_the_bundled_sih_missions_fly_the_sih_airframes_tuning() -> None:
    from mission.config import load_mission
    from offboard.controller_params import MpcParams

    for name in ("figure-eight", "step", "helix-sih"):
        mpc = load_mission(name).controller.mpc
        assert (mpc.weight_acceleration, mpc.weight_jerk, mpc.weight_snap) == (0.05, 1e-3, 1e-5)
    # the paper airframe: the defaults, but for a noisy estimate
    assert load_mission("no4").controller.mpc == MpcParams(weight_snap_noisy_estimate=0.03)


def test_that_missions_start_from_their_airframes_inner_loop(tmp_path: Path) -> None:
    from mission.config import load_mission

    data = paper_data()
    data["inner_loop"] = {"attitude_time_constant_s": 0.3, "rate_time_constant_s": 0.2}
    airframe = write(tmp_path, data)
    plain = load_mission(mission_on(tmp_path, airframe, None)).inner_loop
    assert (plain.attitude_time_constant_s, plain.rate_time_constant_s) == (0.3, 0.2)
    path = mission_on(tmp_path, airframe, None)
    doc = yaml.safe_load(path.read_text())
    doc["inner_loop"] = {"rate_time_constant_s": 0.1}
    path.write_text(yaml.safe_dump(doc))
    own = load_mission(path).inner_loop
    assert (own.attitude_time_constant_s, own.rate_time_constant_s) == (0.3, 0.1)
    # an inner_loop_file (flmpc identify's) replaces both
    (tmp_path / "lag.yaml").write_text("inner_loop: {attitude_time_constant_s: 0.5}\n")
    doc["inner_loop_file"] = "lag.yaml"
    path.write_text(yaml.safe_dump(doc))
    fitted = load_mission(path).inner_loop
    assert (fitted.attitude_time_constant_s, fitted.rate_time_constant_s) == (0.5, 0.06)


def test_that_a_mission_section_that_is_no_mapping_is_the_missions_error(tmp_path: Path) -> None:
    from mission.config import load_mission

    path = tmp_path / "mission.yaml"
    path.write_text("name: m\nairframe: paper\ntrajectory: {kind: helix}\ninner_loop: 5\n")
    with pytest.raises(ConfigError) as info:
        load_mission(path)
    assert (info.value.key, info.value.value) == ("inner_loop", 5)
    assert str(path) in str(info.value)


def test_that_a_bad_inner_loop_section_is_named_in_the_airframe_file(tmp_path: Path) -> None:
    data = paper_data()
    data["inner_loop"] = {"rate_time_constant_s": 3.0}
    err = load_error(tmp_path, data)
    assert (err.key, err.value) == ("inner_loop.rate_time_constant_s", 3.0)


def test_that_an_airframe_value_the_mission_rejects_names_the_airframe(tmp_path: Path) -> None:
    from mission.config import load_mission

    data = paper_data()
    data["controller"] = {"rate_hz": 500.0}
    airframe = write(tmp_path, data)
    path = mission_on(tmp_path, airframe, None)
    path.write_text(path.read_text() + "physics_rate_hz: 200\n")
    with pytest.raises(ConfigError) as info:
        load_mission(path)
    assert (info.value.key, info.value.value) == ("controller.rate_hz", 500.0)
    assert f"airframe {airframe}'s" in info.value.expected


def test_that_a_null_section_is_the_missions_error_on_any_airframe(tmp_path: Path) -> None:
    from mission.config import load_mission

    for airframe in ("paper", "sih-quadx"):
        path = tmp_path / f"{airframe}.yaml"
        path.write_text(
            f"name: m\nairframe: {airframe}\ncontroller: null\ntrajectory: {{kind: helix}}\n"
        )
        with pytest.raises(ConfigError) as info:
            load_mission(path)
        assert info.value.key == "controller"
