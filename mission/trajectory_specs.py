"""What a mission file says of its trajectory: one of the ``*Spec`` dataclasses, told apart
by their ``kind``, relative to the start pose; :func:`build_trajectory` makes it one of
the trajectories of :mod:`mission.trajectories`, for the mission's duration."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

from mission.schema import ConfigError, require
from mission.trajectories import (
    MAX_EXTENT_M,
    MAX_SPEED_M_S,
    FigureEight,
    Helix,
    MinSnapWaypoint,
    Ramped,
    Vec3,
    Waypoint,
)
from offboard.reference import Trajectory


@dataclass(frozen=True)
class WaypointSpec:
    """A waypoint relative to the start pose. ``smooth: false`` is the paper's step;
    ``smooth: true`` is a minimum-snap transfer lasting ``transfer_s`` or timed from
    ``peak_speed_m_s`` (exactly one of the two)."""

    kind: Literal["waypoint"]
    target_m: Vec3
    yaw_deg: float = 0.0
    smooth: bool = False
    transfer_s: float | None = None
    peak_speed_m_s: float | None = None

    def _validate(self) -> None:
        for i, value in enumerate(self.target_m):
            require(
                abs(value) <= MAX_EXTENT_M,
                f"target_m[{i}]",
                value,
                f"|value| <= {MAX_EXTENT_M:g} m",
            )
        for name in ("transfer_s", "peak_speed_m_s"):
            value = getattr(self, name)
            if value is not None:
                require(self.smooth, name, value, "no value unless smooth is true")
                require(value > 0.0, name, value, "a positive number")
        if self.smooth:
            both = self.transfer_s is not None and self.peak_speed_m_s is not None
            require(not both, "peak_speed_m_s", self.peak_speed_m_s, "no value with transfer_s")
            neither = self.transfer_s is None and self.peak_speed_m_s is None
            require(not neither, "transfer_s", None, "a number (or peak_speed_m_s) if smooth")


@dataclass(frozen=True)
class HelixSpec:
    """The paper's helix (34); ``ramp_s > 0`` starts it from rest (:class:`Ramped`)."""

    kind: Literal["helix"]
    radius_m: float = 1.0
    angular_rate_rad_s: float = math.pi / 10.0
    climb_rate_m_s: float = 1.0
    z_amplitude_m: float = 1.0
    ramp_s: float = 0.0

    def _validate(self) -> None:
        require(
            0.0 < self.radius_m <= MAX_EXTENT_M,
            "radius_m",
            self.radius_m,
            f"0 < radius <= {MAX_EXTENT_M:g} m",
        )
        require(
            abs(self.climb_rate_m_s) <= MAX_SPEED_M_S,
            "climb_rate_m_s",
            self.climb_rate_m_s,
            f"|climb rate| <= {MAX_SPEED_M_S:g} m/s",
        )
        rate = self.angular_rate_rad_s
        require(rate > 0.0, "angular_rate_rad_s", rate, "a positive number")
        require(self.z_amplitude_m >= 0.0, "z_amplitude_m", self.z_amplitude_m, "a number >= 0")
        require(self.ramp_s >= 0.0, "ramp_s", self.ramp_s, "a number >= 0")


@dataclass(frozen=True)
class FigureEightSpec:
    """A horizontal figure eight ``altitude_m`` above the start, with peak speed
    ``peak_speed_m_s``, started from rest over ``ramp_s`` (0: start at speed)."""

    kind: Literal["figure-eight"]
    amplitude_m: float
    peak_speed_m_s: float
    altitude_m: float = 0.0
    ramp_s: float = 5.0

    def _validate(self) -> None:
        require(
            0.0 < self.amplitude_m <= MAX_EXTENT_M,
            "amplitude_m",
            self.amplitude_m,
            f"0 < amplitude <= {MAX_EXTENT_M:g} m",
        )
        speed = self.peak_speed_m_s
        require(
            0.0 < speed <= MAX_SPEED_M_S,
            "peak_speed_m_s",
            speed,
            f"0 < speed <= {MAX_SPEED_M_S:g} m/s",
        )
        require(
            abs(self.altitude_m) <= MAX_EXTENT_M,
            "altitude_m",
            self.altitude_m,
            f"|altitude| <= {MAX_EXTENT_M:g} m",
        )
        require(self.ramp_s >= 0.0, "ramp_s", self.ramp_s, "a number >= 0")


TrajectorySpec = WaypointSpec | HelixSpec | FigureEightSpec


def _check_fits(condition: bool, key: str, value: Any, expected: str) -> None:
    """ConfigError unless ``condition``: for checks against the mission, made after
    ``build`` (which turns ``require``'s InvalidValue into a keyed ConfigError) is done."""
    if not condition:
        raise ConfigError(key, value, expected)


def build_trajectory(spec: TrajectorySpec, duration_s: float) -> Trajectory:
    """The trajectory ``spec`` describes, starting at the origin with yaw 0 (wrap it in
    :class:`Relative` once the start pose is known), lasting the mission's ``duration_s``.

    Raises ConfigError, with a key relative to the spec, when the spec does not fit in
    the duration.
    """
    _check_fits(
        math.isfinite(duration_s) and duration_s > 0.0, "duration_s", duration_s, "a number > 0"
    )
    if isinstance(spec, WaypointSpec):
        yaw_rad = math.radians(spec.yaw_deg)
        if not spec.smooth:
            return Waypoint(target_m=spec.target_m, yaw_rad=yaw_rad, duration_s=duration_s)
        origin = (0.0, 0.0, 0.0)
        if spec.transfer_s is not None:
            key, value = "transfer_s", spec.transfer_s
            smooth = MinSnapWaypoint(
                origin, spec.target_m, 0.0, yaw_rad, spec.transfer_s, duration_s
            )
        else:
            assert spec.peak_speed_m_s is not None  # _validate: one of the two is set
            key, value = "peak_speed_m_s", spec.peak_speed_m_s
            smooth = MinSnapWaypoint.with_peak_speed(
                origin, spec.target_m, spec.peak_speed_m_s, yaw_rad=yaw_rad, duration_s=duration_s
            )
        _check_fits(
            smooth.transfer_s <= duration_s,
            key,
            value,
            f"a transfer within the mission's {duration_s:g} s (this one takes "
            f"{smooth.transfer_s:.3g} s)",
        )
        return smooth
    if isinstance(spec, HelixSpec):
        helix_s = duration_s - 0.5 * spec.ramp_s  # the ramp delays the helix by ramp_s / 2
        _check_fits(helix_s > 0.0, "ramp_s", spec.ramp_s, f"less than twice the {duration_s:g} s")
        helix = Helix(
            radius_m=spec.radius_m,
            angular_rate_rad_s=spec.angular_rate_rad_s,
            climb_rate_m_s=spec.climb_rate_m_s,
            z_amplitude_m=spec.z_amplitude_m,
            duration_s=helix_s,
        )
        return Ramped(helix, spec.ramp_s) if spec.ramp_s > 0.0 else helix
    if isinstance(spec, FigureEightSpec):
        return FigureEight.from_peak_speed(
            spec.peak_speed_m_s, spec.amplitude_m, spec.altitude_m, duration_s, spec.ramp_s
        )
    raise TypeError(f"not a trajectory spec: {spec!r}")
