"""Mission files: what to fly, on which airframe, in which wind, with which controller.

A mission is YAML, bundled by name (``mission/missions/NAME.yaml``) or given as a path.
It is validated completely before anything starts; a bad file raises ConfigError whose
message is the one line shown to the user (key, value, what was expected).
Positions and wind are in the z-up world frame (the paper's).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from mission.schema import ConfigError, build, bundled_names, read_yaml, require, resolve_bundled
from mission.trajectories import Trajectory
from mission.trajectory_specs import TrajectorySpec, build_trajectory
from offboard import frames
from offboard.controller_params import ControllerParams
from offboard.link_url import mavutil_address
from offboard.setpoints import SetpointMode
from sitl_plant.wind import ConstantWind, GustWind, NoWind, SumOfSinesWind, SumWind, WindModel

MISSIONS_DIR = Path(__file__).parent / "missions"

Vec3 = tuple[float, float, float]
SineTerm = tuple[float, float, float]  # (amplitude m/s^2, angular frequency rad/s, phase rad)
LINK_URL_FORMS = "udpin://, udp://, udpout://, tcp://host:port or serial:///dev/ttyX:baud"


def check_link_url(key: str, url: str) -> None:
    """InvalidValue naming ``key`` (``connect``, ``--connect``) unless ``url`` is one of
    the link's URL forms; what was wrong with it is part of the expectation."""
    try:
        mavutil_address(url)
    except ValueError as exc:
        reason = str(exc).split(": ", 1)[-1]  # after "link URL '...': "
        wanted = reason.removeprefix("expected ")
        require(False, key, url, wanted if wanted != reason else f"{LINK_URL_FORMS} ({reason})")


@dataclass(frozen=True)
class WindSpec:
    """Wind as an acceleration (m/s^2, z-up world): constant + sums of sines + gusts."""

    constant_m_s2: Vec3 = (0.0, 0.0, 0.0)
    sines_x: tuple[SineTerm, ...] = ()
    sines_y: tuple[SineTerm, ...] = ()
    sines_z: tuple[SineTerm, ...] = ()
    gust_sigma_m_s2: Vec3 = (0.0, 0.0, 0.0)
    gust_correlation_time_s: float = 2.0
    gust_seed: int = 0

    def _validate(self) -> None:
        limit = 2.0 * 9.81  # more than 2 g of wind is a typo
        for i, value in enumerate(self.constant_m_s2):
            require(
                abs(value) <= limit, f"constant_m_s2[{i}]", value, f"|value| <= {limit:g} m/s^2"
            )
        for axis in ("sines_x", "sines_y", "sines_z"):
            for i, (amplitude, omega, _) in enumerate(getattr(self, axis)):
                require(
                    abs(amplitude) <= limit,
                    f"{axis}[{i}][0]",
                    amplitude,
                    f"|amplitude| <= {limit:g} m/s^2",
                )
                require(0 <= omega <= 100, f"{axis}[{i}][1]", omega, "0 to 100 rad/s")
        require(
            all(0 <= s <= limit for s in self.gust_sigma_m_s2),
            "gust_sigma_m_s2",
            self.gust_sigma_m_s2,
            f"values in 0..{limit:g}",
        )
        require(
            self.gust_correlation_time_s > 0,
            "gust_correlation_time_s",
            self.gust_correlation_time_s,
            "a positive number",
        )

    @property
    def is_calm(self) -> bool:
        return (
            not any(self.constant_m_s2)
            and not (self.sines_x or self.sines_y or self.sines_z)
            and not any(self.gust_sigma_m_s2)
        )


@dataclass(frozen=True)
class StartSpec:
    """Where the trajectory starts. In process (``flmpc sim``) it is the paper's start:
    hovering at rest at the origin. Over MAVLink (``flmpc run``, ``flmpc offboard``) the
    vehicle takes off to ``takeoff_altitude_m`` above home and the trajectory is flown
    relative to the pose it hovers at."""

    takeoff_altitude_m: float = 5.0

    def _validate(self) -> None:
        require(
            0.5 <= self.takeoff_altitude_m <= 100,
            "takeoff_altitude_m",
            self.takeoff_altitude_m,
            "0.5 to 100 m",
        )


@dataclass(frozen=True)
class InnerLoopSpec:
    """First-order model of the autopilot's own attitude and rate loops (docs/math.md,
    last section): the controller predicts with it instead of assuming instant response."""

    model_lag: bool = True
    attitude_time_constant_s: float = 0.19
    rate_time_constant_s: float = 0.06

    def _validate(self) -> None:
        require(
            0 < self.attitude_time_constant_s < 2,
            "attitude_time_constant_s",
            self.attitude_time_constant_s,
            "0 < tau < 2 s",
        )
        require(
            0 < self.rate_time_constant_s < 1,
            "rate_time_constant_s",
            self.rate_time_constant_s,
            "0 < tau < 1 s",
        )


@dataclass(frozen=True)
class LinkSpec:
    """How the offboard process treats its link. With telemetry stale for longer than
    ``stale_telemetry_s`` in flight it stops commanding (the vehicle's offboard-loss
    failsafe holds, then lands); ``resume_on_link`` flies on when telemetry returns."""

    stale_telemetry_s: float = 0.5
    resume_on_link: bool = False
    # SET_MESSAGE_INTERVAL -1 for the vehicle's streams the process does not read. Off by
    # default: on a link shared with others (mavlink-router) they may need them.
    quiet_unused_streams: bool = False

    def _validate(self) -> None:
        require(
            0.05 <= self.stale_telemetry_s <= 10,
            "stale_telemetry_s",
            self.stale_telemetry_s,
            "0.05 to 10 s",
        )


@dataclass(frozen=True)
class SafetySpec:
    """In flight, a distance from the reference beyond the first step's plus
    ``max_tracking_error_m`` ends offboard: the vehicle's own hold mode takes over, then it
    lands, and the process exits 6. (A waypoint step starts far from its reference; that
    start distance is allowed, growth beyond it is not. After a link loss with
    ``link.resume_on_link`` the farthest distance before the vehicle is known to fly the
    law again counts as the start.)"""

    max_tracking_error_m: float = 5.0

    def _validate(self) -> None:
        limit = self.max_tracking_error_m
        require(0 < limit <= 1000, "max_tracking_error_m", limit, "0 < error <= 1000 m")


@dataclass(frozen=True)
class VehicleMismatchSpec:
    """How the vehicle that ``flmpc run`` flies differs from the airframe it is built from
    (``vehicle_airframe``, default the mission's): factors on its mass, inertia and motor
    time constant. The controller keeps the mission's airframe: this is model mismatch
    (docs/missions.md, "Model mismatch")."""

    mass_scale: float = 1.0
    inertia_scale: float = 1.0
    motor_time_constant_scale: float = 1.0

    def _validate(self) -> None:
        for key in ("mass_scale", "inertia_scale", "motor_time_constant_scale"):
            value = getattr(self, key)
            require(0.1 <= value <= 10.0, key, value, "a factor from 0.1 to 10")

    @property
    def is_exact(self) -> bool:
        return self.mass_scale == self.inertia_scale == self.motor_time_constant_scale == 1.0


@dataclass(frozen=True)
class Mission:
    name: str
    trajectory: TrajectorySpec
    airframe: str = "paper"
    description: str = ""
    duration_s: float = 100.0
    wind: WindSpec = field(default_factory=WindSpec)
    controller: ControllerParams = field(default_factory=ControllerParams)
    setpoint_mode: SetpointMode = SetpointMode.ATTITUDE
    inner_loop: InnerLoopSpec = field(default_factory=InnerLoopSpec)
    # A file written by `flmpc identify` (relative to the mission file); overrides inner_loop.
    inner_loop_file: str | None = None
    start: StartSpec = field(default_factory=StartSpec)
    physics_rate_hz: float = 1000.0
    # `flmpc offboard` without --connect flies on this link
    connect: str = "udpin://0.0.0.0:14540"
    link: LinkSpec = field(default_factory=LinkSpec)
    safety: SafetySpec = field(default_factory=SafetySpec)
    # What the bundled SITL flies (`flmpc run`), when it is not the controller's airframe
    vehicle_airframe: str | None = None
    vehicle_mismatch: VehicleMismatchSpec = field(default_factory=VehicleMismatchSpec)

    def _validate(self) -> None:
        require(bool(self.name.strip()), "name", self.name, "a non-empty name")
        require(
            0 < self.duration_s <= 7200, "duration_s", self.duration_s, "0 < duration <= 7200 s"
        )
        require(
            100 <= self.physics_rate_hz <= 10000,
            "physics_rate_hz",
            self.physics_rate_hz,
            "100 to 10000 Hz",
        )
        rate = self.controller.rate_hz
        require(rate <= self.physics_rate_hz, "controller.rate_hz", rate, "at most physics_rate_hz")
        check_link_url("connect", self.connect)
        try:  # the trajectory must fit in the mission as written (a --duration flies a part of it)
            build_trajectory(self.trajectory, self.duration_s)
        except ConfigError as exc:  # keyed relative to the trajectory spec
            require(
                False,
                exc.key if exc.key == "duration_s" else f"trajectory.{exc.key}",
                exc.value,
                exc.expected,
            )

    def summary_keys(self) -> dict[str, Any]:
        """What every run's summary says of its mission (``flmpc sim``, ``run``, ``offboard``)."""
        return {
            "mission": self.name,
            "airframe": self.airframe,
            "vehicle_airframe": self.vehicle_airframe or self.airframe,
            "vehicle_mismatch": asdict(self.vehicle_mismatch),
            "trajectory": asdict(self.trajectory),
        }

    def trajectory_for(self, flight_s: float | None = None) -> Trajectory:
        """The trajectory, from the origin, that a flight of ``flight_s`` (default
        ``duration_s``) follows: a shorter flight flies the mission's beginning (a ramped
        entry as the file has it), a longer one the trajectory continued."""
        flight = self.duration_s if flight_s is None else flight_s
        return build_trajectory(self.trajectory, max(self.duration_s, flight))


def bundled_missions() -> list[str]:
    return bundled_names(MISSIONS_DIR)


def mission_path(name_or_path: str | Path) -> Path:
    return resolve_bundled(name_or_path, MISSIONS_DIR, "mission")


def overlay(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    """``base`` with ``top``'s keys laid over it, mapping into mapping (``top`` wins)."""
    out = dict(base)
    for key, value in top.items():
        below = out.get(key)
        out[key] = (
            overlay(below, value) if isinstance(below, dict) and isinstance(value, dict) else value
        )
    return out


def _has_key(document: dict[str, Any], dotted: str) -> bool:
    """Whether ``document`` itself holds the ``a.b.c`` key of an error."""
    node: Any = document
    for part in dotted.split("."):
        name = part.split("[")[0]  # "rotors[2]" -> "rotors"
        if not isinstance(node, dict) or name not in node:
            return False
        node = node[name]
    return True


def load_mission(name_or_path: str | Path) -> Mission:
    """Load and validate a mission, including its airframe (which must load too)."""
    from mission.airframes import airframe_mission_sections

    path = mission_path(name_or_path)
    document = read_yaml(path)
    airframe = document.get("airframe", Mission.airframe)
    sections: dict[str, dict[str, Any]] = {}
    airframe_error: ConfigError | None = None
    if isinstance(airframe, str):  # anything else is the mission's error, raised by build
        try:
            sections = airframe_mission_sections(airframe)  # validates the whole airframe file
        except ConfigError as exc:
            airframe_error = exc  # reported once the mission itself is valid
    own_document = document
    for key, base in sections.items():
        own = document.get(key, {})
        if isinstance(own, dict):  # anything else (null too) is the mission's error
            document = {**document, key: overlay(base, own)}
    try:
        mission = build(Mission, document, source=str(path))
    except ConfigError as exc:
        if sections and not _has_key(own_document, exc.key):
            # a value the mission took from its airframe's sections: say where it is
            raise ConfigError(exc.key, exc.value, f"{exc.expected} (the value is airframe {airframe}'s)",
                              str(path)) from None  # fmt: skip
        raise
    if mission.inner_loop_file is not None:
        lag_path = path.parent / mission.inner_loop_file
        document = read_yaml(lag_path)
        spec = build(
            InnerLoopSpec, document.get("inner_loop"), key="inner_loop", source=str(lag_path)
        )
        mission = replace(mission, inner_loop=spec)
    if airframe_error is not None:
        _raise_in("airframe", airframe_error, path)
    if mission.vehicle_airframe is not None:
        from mission.airframes import load_airframe

        try:
            load_airframe(mission.vehicle_airframe)
        except ConfigError as exc:
            _raise_in("vehicle_airframe", exc, path)
    return mission


def _raise_in(key: str, err: ConfigError, path: Path) -> None:
    """An airframe file's error, as the mission's key that names the file."""
    inner = err.key not in ("", "airframe")  # a key inside the airframe file, not its name
    raise ConfigError(
        f"{key} ({err.key})" if inner else key, err.value, err.expected, str(path)
    ) from None


def wind_model_ned(spec: WindSpec) -> WindModel:
    """The vehicle's wind model (NED) for a mission's wind (z-up world).

    Each world axis maps onto one NED axis with a sign; the map comes from the one frame
    module, applied to the unit vectors.
    """
    models: list[WindModel] = []
    if any(spec.constant_m_s2):
        models.append(ConstantWind(tuple(frames.enu_to_ned(np.array(spec.constant_m_s2)))))
    enu_terms = (spec.sines_x, spec.sines_y, spec.sines_z)
    if any(enu_terms):
        ned_terms: list[list[SineTerm]] = [[], [], []]
        for axis, terms in enumerate(enu_terms):
            image = frames.enu_to_ned(np.eye(3)[axis])
            target = int(np.argmax(np.abs(image)))
            sign = float(image[target])
            ned_terms[target].extend((sign * a, w, phi) for a, w, phi in terms)
        models.append(SumOfSinesWind(ned_terms))
    if any(spec.gust_sigma_m_s2):
        sigma_ned = np.abs(frames.enu_to_ned(np.array(spec.gust_sigma_m_s2)))
        models.append(GustWind(tuple(sigma_ned), spec.gust_correlation_time_s, spec.gust_seed))
    if not models:
        return NoWind()
    return models[0] if len(models) == 1 else SumWind(models)
