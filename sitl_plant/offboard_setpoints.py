"""Offboard setpoints as the vehicle takes them: each SET_* message, decoded and checked
as PX4 checks it, becomes an ``OffboardSetpoint``, carrying what the inner loop runs
(``InnerCommand``). Pure: a decoder takes the arrival time and returns None for a
setpoint PX4 would ignore. ``OffboardControl`` is what PX4 makes of the stream: the
control mode Commander refreshes at 2 Hz, and the rate setpoint that the message's body
rates and the attitude controller both publish.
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
    # SET_ATTITUDE_TARGET's body rates unless all three are ignored (NaN: that axis
    # ignored): PX4 publishes them as a rate setpoint of their own, also with an attitude
    rates_command: InnerCommand | None = None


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
    rates = None
    if any(math.isfinite(r) for r in (roll_rate, pitch_rate, yaw_rate)):
        rates = InnerCommand("rates", rates_frd_rad_s=(roll_rate, pitch_rate, yaw_rate),
                             thrust_norm=thrust)  # fmt: skip
    if q_wxyz is not None:
        w, x, y, z = (float(c) for c in q_wxyz)
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        if not (math.isfinite(norm) and norm > 1e-6):
            return None
        command = InnerCommand(
            "attitude", q_wxyz=(w / norm, x / norm, y / norm, z / norm), thrust_norm=thrust
        )
        return OffboardSetpoint(SetpointKind.ATTITUDE, t_s, command=command, thrust_norm=thrust,
                                rates_command=rates)  # fmt: skip
    if rates is not None:
        return OffboardSetpoint(SetpointKind.RATES, t_s, command=rates, thrust_norm=thrust,
                                rates_command=rates)  # fmt: skip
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


CONTROL_MODE_PERIOD_S = 0.5  # PX4 Commander publishes its status (and the control mode) at 2 Hz


class OffboardControl:
    """What PX4 makes of the offboard stream, between the MAVLink receiver and the loops.

    - The control mode (``kind``): which loop the setpoints drive. Commander recomputes
      it from the latest message only when it publishes its status, every
      ``CONTROL_MODE_PERIOD_S`` or on a status change (``refresh``): a switch between
      attitude and rate setpoints takes effect up to 0.5 s late.
    - The rate setpoint: one topic that the message's body rates (``receive``) and the
      attitude controller both publish; the rate controller takes the newest sample, so
      a message's body rates win until the attitude controller runs again (the next
      tick, ``command``), also when the message carries an attitude.
    """

    def __init__(self) -> None:
        self.latest: OffboardSetpoint | None = None
        self.kind: SetpointKind | None = None  # the control mode's
        self._by_kind: dict[SetpointKind, OffboardSetpoint] = {}
        self._rates: InnerCommand | None = None  # the messages' newest rate setpoint
        self._rates_from_message = False  # newer than the attitude controller's
        self._refreshed_t_s = -math.inf
        self._status: object = None

    def receive(self, sp: OffboardSetpoint) -> None:
        self.latest = sp
        self._by_kind[sp.kind] = sp
        if sp.rates_command is not None:
            self._rates = sp.rates_command
            self._rates_from_message = True

    def refresh(self, t_s: float, status: object) -> None:
        """Commander's status publication: on ``status`` changing (nav state, arming) or
        ``CONTROL_MODE_PERIOD_S`` after the last, the control mode follows the latest
        message."""
        if status != self._status or t_s >= self._refreshed_t_s + CONTROL_MODE_PERIOD_S - 1e-9:
            self._status = status
            self._refreshed_t_s = t_s
            self.kind = None if self.latest is None else self.latest.kind

    @property
    def trajectory(self) -> TrajectorySetpoint | None:
        """The position setpoint when the control mode is position control."""
        sp = self._by_kind.get(SetpointKind.POSITION)
        return sp.trajectory if self.kind is SetpointKind.POSITION and sp is not None else None

    def command(self) -> InnerCommand | None:
        """What the inner loop runs this tick in OFFBOARD (None: hold the attitude). In
        attitude control, a message's body rates published since the attitude controller
        last ran win this tick."""
        kind = self.kind
        if kind is SetpointKind.RATES:
            return self._rates
        if kind is SetpointKind.ATTITUDE and self._rates_from_message:
            self._rates_from_message = False  # the attitude controller publishes next tick
            return self._rates
        sp = self._by_kind.get(kind) if kind is not None else None
        return None if sp is None else sp.command
