"""Airframe files: ``mission/airframes/NAME.yaml`` (or any path) -> ``sitl_plant.Airframe``.

The YAML layout mirrors :class:`sitl_plant.airframe.Airframe` key for key; rotors are a
list of ``{position_frd_m: [x, y, z], spin: +1 | -1}``. Validation lives here because
``sitl_plant`` must not import ``mission``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from mission.config import InnerLoopSpec, Mission
from mission.schema import build, bundled_names, read_yaml, require, resolve_bundled
from offboard.controller_params import ControllerParams
from offboard.model import VehicleModel
from sitl_plant.airframe import Airframe, Rotor
from sitl_plant.px4.allocation import ControlAllocator

AIRFRAME_DIR = Path(__file__).resolve().parent / "airframes"


@dataclass(frozen=True)
class RotorSpec:
    position_frd_m: tuple[float, float, float]  # rotor hub, body FRD (m)
    spin: int  # +1 counter-clockwise seen from above, -1 clockwise

    def _validate(self) -> None:
        require(self.spin in (-1, 1), "spin", self.spin, "+1 (counter-clockwise) or -1 (clockwise)")


@dataclass(frozen=True)
class AirframeSpec:
    name: str
    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]
    rotor_inertia_kg_m2: float
    thrust_coeff_n_s2: float
    torque_coeff_n_m_s2: float
    rotor_speed_min_rad_s: float
    rotor_speed_max_rad_s: float
    motor_time_constant_s: float
    drag_n_s_m: float
    rotational_damping_n_m_s_rad: float
    rotors: tuple[RotorSpec, ...]
    autopilot_params: dict[str, float] = field(default_factory=dict)
    # What missions on this airframe start from (their own keys override these one by
    # one): the controller's tuning, and the lag of the bundled SITL's inner loop with the
    # autopilot_params above, belong to the airframe.
    controller: ControllerParams = field(default_factory=ControllerParams)
    inner_loop: InnerLoopSpec = field(default_factory=InnerLoopSpec)

    def _validate(self) -> None:
        require(bool(self.name.strip()), "name", self.name, "a non-empty name")
        require(self.mass_kg > 0.0, "mass_kg", self.mass_kg, "a mass > 0 kg")
        for i, inertia in enumerate(self.inertia_kg_m2):
            require(inertia > 0.0, f"inertia_kg_m2[{i}]", inertia, "a moment of inertia > 0 kg m^2")
        ixx, iyy, izz = self.inertia_kg_m2
        tol = 1e-9 * (ixx + iyy + izz)
        # a real body's principal moments obey the triangle inequality; catches typos
        require(
            ixx + iyy >= izz - tol and iyy + izz >= ixx - tol and izz + ixx >= iyy - tol,
            "inertia_kg_m2",
            self.inertia_kg_m2,
            "principal moments of a real body (each <= the sum of the other two)",
        )
        for key in (
            "rotor_inertia_kg_m2",
            "torque_coeff_n_m_s2",
            "rotor_speed_min_rad_s",
            "motor_time_constant_s",
            "drag_n_s_m",
            "rotational_damping_n_m_s_rad",
        ):
            value = getattr(self, key)
            require(value >= 0.0, key, value, "a value >= 0")
        require(
            self.thrust_coeff_n_s2 > 0.0, "thrust_coeff_n_s2", self.thrust_coeff_n_s2, "b > 0 N s^2"
        )
        require(
            self.rotor_speed_max_rad_s > self.rotor_speed_min_rad_s,
            "rotor_speed_max_rad_s",
            self.rotor_speed_max_rad_s,
            f"a speed > rotor_speed_min_rad_s ({self.rotor_speed_min_rad_s}) rad/s",
        )
        require(len(self.rotors) >= 4, "rotors", len(self.rotors), "at least 4 rotors")
        rank = int(np.linalg.matrix_rank(self.to_airframe().mixer_matrix()))
        require(
            rank == 4,
            "rotors",
            f"mixer of rank {rank}",
            "positions and spins giving a full-rank mixer (thrust, roll, pitch and yaw all "
            "controllable; needs torque_coeff_n_m_s2 > 0 and both spin directions)",
        )

    def to_airframe(self) -> Airframe:
        return Airframe(
            name=self.name,
            mass_kg=self.mass_kg,
            inertia_kg_m2=self.inertia_kg_m2,
            rotor_inertia_kg_m2=self.rotor_inertia_kg_m2,
            thrust_coeff_n_s2=self.thrust_coeff_n_s2,
            torque_coeff_n_m_s2=self.torque_coeff_n_m_s2,
            rotor_speed_min_rad_s=self.rotor_speed_min_rad_s,
            rotor_speed_max_rad_s=self.rotor_speed_max_rad_s,
            motor_time_constant_s=self.motor_time_constant_s,
            drag_n_s_m=self.drag_n_s_m,
            rotational_damping_n_m_s_rad=self.rotational_damping_n_m_s_rad,
            rotors=tuple(Rotor(r.position_frd_m, r.spin) for r in self.rotors),
            autopilot_params=tuple(sorted(self.autopilot_params.items())),
        )


def bundled_airframes() -> list[str]:
    """Names of the airframes shipped in ``mission/airframes/`` (sorted)."""
    return bundled_names(AIRFRAME_DIR)


def airframe_path(name_or_path: str | Path) -> Path:
    """File of a bundled airframe name, or the given path (see resolve_bundled)."""
    return resolve_bundled(name_or_path, AIRFRAME_DIR, "airframe")


def load_airframe(name_or_path: str | Path) -> Airframe:
    """Load and validate an airframe; every problem raises ConfigError (key, value, expected)."""
    path = airframe_path(name_or_path)
    data = read_yaml(path)
    spec = build(AirframeSpec, data, source=str(path))
    return spec.to_airframe()


def write_vehicle_airframe(mission: Mission, out_dir: Path) -> Path:
    """The airframe file the bundled SITL flies for ``mission``: ``vehicle_airframe`` (or
    the mission's airframe) with ``vehicle_mismatch``'s factors applied, written to
    ``out_dir`` when they change anything. The controller keeps the mission's airframe."""
    path = airframe_path(mission.vehicle_airframe or mission.airframe)
    mismatch = mission.vehicle_mismatch
    if mismatch.is_exact:
        return path
    data = read_yaml(path)
    data["name"] = f"{data['name']}-mismatch"
    data["mass_kg"] = float(data["mass_kg"]) * mismatch.mass_scale
    data["inertia_kg_m2"] = [float(i) * mismatch.inertia_scale for i in data["inertia_kg_m2"]]
    data["motor_time_constant_s"] = (
        float(data["motor_time_constant_s"]) * mismatch.motor_time_constant_scale
    )
    out_dir.mkdir(parents=True, exist_ok=True)
    vehicle = out_dir / "vehicle-airframe.yaml"
    vehicle.write_text(yaml.safe_dump(data, sort_keys=False))
    load_airframe(vehicle)  # a factor that makes a bad airframe fails here, named
    return vehicle


MISSION_SECTIONS = ("controller", "inner_loop")


def airframe_mission_sections(name_or_path: str | Path) -> dict[str, dict[str, Any]]:
    """The airframe file's ``controller:`` and ``inner_loop:`` mappings as written
    (validated: the whole file is), for a mission to lay its own keys over."""
    path = airframe_path(name_or_path)
    data = read_yaml(path)
    build(AirframeSpec, data, source=str(path))
    return {key: dict(data[key]) for key in MISSION_SECTIONS if data.get(key)}


def controller_model(airframe: Airframe) -> VehicleModel:
    """What the controller is told of an airframe (z-up world, FLU body).

    The torque bounds are what the rotors can add around hover thrust: each rotor may move
    its ``w^2`` by the smaller of its distances to the speed limits.
    """
    hover = airframe.hover_rotor_speeds_rad_s() ** 2
    margin = np.minimum(
        airframe.rotor_speed_max_rad_s**2 - hover, hover - airframe.rotor_speed_min_rad_s**2
    )
    torque_frd = np.abs(airframe.mixer_matrix()[1:]) @ margin
    # what a normalised torque setpoint means to PX4's allocator (the bundled SITL's)
    per_unit = ControlAllocator(airframe).torque_per_unit_n_m
    return VehicleModel(
        mass_kg=airframe.mass_kg,
        inertia_kg_m2=airframe.inertia_kg_m2,
        thrust_min_n=airframe.min_thrust_n,
        thrust_max_n=airframe.max_thrust_n,
        torque_max_n_m=(float(torque_frd[0]), float(torque_frd[1]), float(torque_frd[2])),
        drag_per_mass_1_s=airframe.drag_n_s_m / airframe.mass_kg,
        torque_per_unit_n_m=(abs(per_unit[0]), abs(per_unit[1]), abs(per_unit[2])),
        motor_time_constant_s=airframe.motor_time_constant_s,
    )
