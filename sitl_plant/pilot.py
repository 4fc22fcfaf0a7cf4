"""Pilot input (PX4's ``manual_control_setpoint``): the sticks, their shaping and their loss.

The MAVLink side (``sitl_plant.mavlink.pilot``) decodes MANUAL_CONTROL as PX4's receiver
does (x pitch, y roll, r yaw in [-1000, 1000] -> [-1, 1]; z throttle 0..1000 -> [-1, 1],
zero-centred; an axis out of range stays centred) and hands ``Sticks`` to the vehicle.
``ManualControl`` keeps the latest and says whether the signal is there: PX4's
``ManualControlSelector`` takes an input as valid for ``COM_RC_LOSS_T`` after it arrived.

The shaping functions are PX4's ``mathlib`` ones (``expo``, ``deadzone``,
``expo_deadzone``); the flight tasks use the stick expo PX4 hard-codes (0.6) and the
deadzone ``MAN_DEADZONE``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl_plant.params import ParamTable

STICK_EXPO = 0.6  # PX4 Sticks::get*Expo's default, not a parameter
THROTTLE_ABOVE_CENTER = 0.2  # PX4 Commander: arming refused above (climb-rate modes)
THROTTLE_LOW = -0.8  # ... and not below this (thrust modes: Stabilized, Acro)


@dataclass(frozen=True)
class Sticks:
    """One MANUAL_CONTROL as PX4 holds it: each axis in [-1, 1]; ``roll`` right,
    ``pitch`` forward, ``yaw`` clockwise positive; ``throttle`` zero-centred (-1 low);
    ``t_s`` the vehicle time it arrived."""

    t_s: float
    roll: float
    pitch: float
    yaw: float
    throttle: float


CENTRED = Sticks(0.0, 0.0, 0.0, 0.0, 0.0)


def _clamp(x: float, lo: float = -1.0, hi: float = 1.0) -> float:
    return min(max(x, lo), hi)


def expo(value: float, e: float) -> float:
    """PX4 ``math::expo``: (1 - e) x + e x^3, x and e clamped to [-1, 1] / [0, 1]."""
    x, e = _clamp(value), _clamp(e, 0.0, 1.0)
    return (1.0 - e) * x + e * x * x * x


def deadzone(value: float, dz: float) -> float:
    """PX4 ``math::deadzone``: 0 within ``dz``, then linear to +-1 at +-1."""
    x, dz = _clamp(value), _clamp(dz, 0.0, 0.99)
    out = (x - math.copysign(dz, x)) / (1.0 - dz)
    return out if abs(x) > dz else 0.0


def expo_deadzone(value: float, e: float, dz: float) -> float:
    return expo(deadzone(value, dz), e)


class ManualControl:
    """The latest sticks and whether the signal holds (``COM_RC_LOSS_T``)."""

    def __init__(self, params: ParamTable) -> None:
        self._params = params
        self.latest: Sticks | None = None

    def receive(self, sticks: Sticks) -> None:
        self.latest = sticks

    def signal_ok(self, t_s: float) -> bool:
        """An input arrived at most COM_RC_LOSS_T (s) before ``t_s`` (PX4: lost once older); never before the
        first one (PX4 starts with the signal lost)."""
        last = self.latest
        return last is not None and t_s - last.t_s <= self._params.get_float("COM_RC_LOSS_T")

    def sticks(self, t_s: float) -> Sticks:
        """The sticks the flight tasks read: centred once the signal is lost (PX4's
        ``Sticks`` zeroes them on a timeout)."""
        if self.latest is None or not self.signal_ok(t_s):
            return CENTRED
        return self.latest

    def throttle_above_center(self, t_s: float) -> bool:
        return self.signal_ok(t_s) and self.sticks(t_s).throttle > THROTTLE_ABOVE_CENTER

    def throttle_not_low(self, t_s: float) -> bool:
        return self.signal_ok(t_s) and not self.sticks(t_s).throttle < THROTTLE_LOW
