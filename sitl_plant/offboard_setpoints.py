"""Offboard setpoints as the vehicle takes them: each SET_* message, decoded and checked
as PX4 checks it, becomes the ``OffboardSetpoint`` that drives the vehicle in OFFBOARD
until the next one, carrying what the inner loop runs each tick (``InnerCommand``).
Pure: a decoder takes the arrival time and returns None for a setpoint PX4 would ignore.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sitl_plant.flight_tasks import TrajectorySetpoint
from sitl_plant.quat import Quat

Vec = NDArray[np.float64]
V3 = tuple[float, float, float]
Floats = Sequence[float] | Vec  # a decoded message's fields, or an array


class SetpointKind(Enum):
    """Which offboard setpoint drives the vehicle in OFFBOARD (the latest received)."""

    POSITION = "position"  # SET_POSITION_TARGET_LOCAL_NED -> position controller
    ATTITUDE = "attitude"  # SET_ATTITUDE_TARGET with attitude -> attitude controller
    RATES = "rates"  # SET_ATTITUDE_TARGET with body rates only -> rate controller
    ACTUATOR = "actuator"  # SET_ACTUATOR_CONTROL_TARGET -> allocator


@dataclass(frozen=True)
class InnerCommand:
    """What the inner loop does each tick until the next outer update (float tuples)."""

    kind: str  # "off", "offboard", "attitude", "rates", "torque"
    q_wxyz: Quat | None = None
    rates_frd_rad_s: V3 | None = None
    torque_norm: V3 | None = None
    thrust_norm: float = 0.0
    yaw_rate_ff_rad_s: float = 0.0


OFF = InnerCommand("off")


@dataclass(frozen=True)
class OffboardSetpoint:
    kind: SetpointKind
    t_s: float  # vehicle time of arrival
    trajectory: TrajectorySetpoint | None = None  # POSITION
    command: InnerCommand | None = None  # ATTITUDE, RATES, ACTUATOR: what the inner loop runs
    thrust_norm: float = 0.0


def _finite_pair(v: Vec) -> bool:
    return bool(np.isfinite(v[0]) == np.isfinite(v[1]))


def position_setpoint(
    t_s: float,
    pos_ned_m: ArrayLike,
    vel_ned_m_s: ArrayLike,
    acc_ned_m_s2: ArrayLike,
    yaw_rad: float,
    yaw_rate_rad_s: float,
) -> OffboardSetpoint | None:
    """SET_POSITION_TARGET_LOCAL_NED (see ``Vehicle.set_position_target_local_ned``)."""
    pos = np.asarray(pos_ned_m, dtype=float).reshape(3)
    vel = np.asarray(vel_ned_m_s, dtype=float).reshape(3)
    acc = np.asarray(acc_ned_m_s2, dtype=float).reshape(3)
    finite = np.isfinite(pos) | np.isfinite(vel) | np.isfinite(acc)
    if not finite.all() or not (_finite_pair(pos) and _finite_pair(vel) and _finite_pair(acc)):
        return None
    sp = TrajectorySetpoint(pos, vel, acc, float(yaw_rad), float(yaw_rate_rad_s))
    return OffboardSetpoint(SetpointKind.POSITION, t_s, trajectory=sp)


def attitude_setpoint(
    t_s: float, q_wxyz: Floats | None, body_rates_frd_rad_s: Floats, thrust_norm: float
) -> OffboardSetpoint | None:
    """SET_ATTITUDE_TARGET (see ``Vehicle.set_attitude_target``)."""
    # plain floats: a setpoint arrives every lockstep tick, numpy's call overhead on
    # three or four numbers is most of the handling
    roll_rate, pitch_rate, yaw_rate = (float(r) for r in body_rates_frd_rad_s)
    if not math.isfinite(thrust_norm):
        return None
    thrust = min(max(float(thrust_norm), 0.0), 1.0)
    if q_wxyz is not None:
        w, x, y, z = (float(c) for c in q_wxyz)
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        if not (math.isfinite(norm) and norm > 1e-6):
            return None
        command = InnerCommand(
            "attitude", q_wxyz=(w / norm, x / norm, y / norm, z / norm), thrust_norm=thrust,
            yaw_rate_ff_rad_s=yaw_rate if math.isfinite(yaw_rate) else 0.0,  # fed forward
        )  # fmt: skip
        return OffboardSetpoint(SetpointKind.ATTITUDE, t_s, command=command, thrust_norm=thrust)
    if any(math.isfinite(r) for r in (roll_rate, pitch_rate, yaw_rate)):
        command = InnerCommand("rates", rates_frd_rad_s=(roll_rate, pitch_rate, yaw_rate),
                               thrust_norm=thrust)  # fmt: skip
        return OffboardSetpoint(SetpointKind.RATES, t_s, command=command, thrust_norm=thrust)
    return None


def actuator_setpoint(
    t_s: float, torque_norm: Floats, thrust_norm: float
) -> OffboardSetpoint | None:
    """SET_ACTUATOR_CONTROL_TARGET (see ``Vehicle.set_actuator_control_target``)."""
    torque = [float(c) for c in torque_norm]
    if len(torque) != 3 or not all(math.isfinite(c) for c in (*torque, thrust_norm)):
        return None
    thrust = min(max(float(thrust_norm), 0.0), 1.0)
    roll, pitch, yaw = (min(max(c, -1.0), 1.0) for c in torque)
    command = InnerCommand("torque", torque_norm=(roll, pitch, yaw), thrust_norm=thrust)
    return OffboardSetpoint(SetpointKind.ACTUATOR, t_s, command=command, thrust_norm=thrust)
