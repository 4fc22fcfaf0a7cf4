"""Airframe description of a multirotor: mass properties, rotors and their mixing.

Body frame FRD. A rotor spinning at ``w`` (rad/s) makes thrust ``b w^2`` along body up
(``-z_FRD``) and a drag reaction torque on the body of ``-spin d w^2`` about up, i.e.
``+spin d w^2`` about ``z_FRD`` (``spin = +1``: counter-clockwise seen from above, as
PX4's ``CA_ROTORn_KM > 0``).

Plain data: validation of files lives in ``mission.airframes`` (``sitl_plant`` must not
import ``mission``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

G_M_S2 = 9.81


@dataclass(frozen=True)
class Rotor:
    position_frd_m: tuple[float, float, float]  # rotor hub in body FRD
    spin: int  # +1: counter-clockwise seen from above (PX4 KM > 0); -1: clockwise


@dataclass(frozen=True)
class Airframe:
    name: str
    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]  # diag(Ixx, Iyy, Izz), body axes
    rotor_inertia_kg_m2: float  # Ip, for the rotor gyroscopic term
    thrust_coeff_n_s2: float  # b: rotor thrust = b w^2  (N)
    torque_coeff_n_m_s2: float  # d: rotor drag torque = d w^2 (N m)
    rotor_speed_min_rad_s: float
    rotor_speed_max_rad_s: float
    motor_time_constant_s: float  # first-order lag on rotor speed; 0 = none
    drag_n_s_m: float  # linear translational drag, F = -k v
    rotational_damping_n_m_s_rad: float  # tau = -k w
    rotors: tuple[Rotor, ...]
    # The autopilot's tuning for this airframe (PX4 parameter names), as a real vehicle
    # carries its own gains; applied by the SITL vehicle over its defaults.
    autopilot_params: tuple[tuple[str, float], ...] = ()

    @property
    def max_rotor_thrust_n(self) -> float:
        """Thrust of one rotor at full speed (N)."""
        return self.thrust_coeff_n_s2 * self.rotor_speed_max_rad_s**2

    @property
    def max_thrust_n(self) -> float:
        """Collective thrust with every rotor at full speed (N)."""
        return len(self.rotors) * self.max_rotor_thrust_n

    @property
    def min_thrust_n(self) -> float:
        """Collective thrust with every rotor at its minimum speed (N)."""
        return len(self.rotors) * self.thrust_coeff_n_s2 * self.rotor_speed_min_rad_s**2

    @property
    def hover_thrust_normalized(self) -> float:
        """Hover thrust as a fraction of ``max_thrust_n`` (g = 9.81 m/s^2)."""
        return self.mass_kg * G_M_S2 / self.max_thrust_n

    @cached_property
    def _mixer(self) -> NDArray[np.float64]:
        b = self.thrust_coeff_n_s2
        d = self.torque_coeff_n_m_s2
        columns = []
        for rotor in self.rotors:
            x, y, _ = rotor.position_frd_m
            # r x F with F = (0, 0, -b w^2): (-y F, x F, 0) per unit w^2
            columns.append((b, -y * b, x * b, rotor.spin * d))
        mixer = np.array(columns, dtype=float).T
        mixer.setflags(write=False)
        return mixer

    @cached_property
    def _mixer_pinv(self) -> NDArray[np.float64]:
        pinv = np.asarray(np.linalg.pinv(self._mixer), dtype=np.float64)
        pinv.setflags(write=False)
        return pinv

    @cached_property
    def _mixer_pinv_rows(self) -> tuple[tuple[float, float, float, float], ...]:
        return tuple((a, b, c, d) for a, b, c, d in self._mixer_pinv.tolist())

    def mixer_matrix(self) -> NDArray[np.float64]:
        """(4, n): rotor ``w^2`` (rad^2/s^2) -> ``[T (N, along -z_FRD), tau_x, tau_y, tau_z]``
        (N m, body FRD)."""
        return self._mixer.copy()

    def allocate(self, thrust_n: float, torque_frd_n_m: ArrayLike) -> NDArray[np.float64]:
        """Rotor speeds (n,) in rad/s for collective thrust (N, up) and body FRD torque (3,)
        in N m: least-squares inverse of the mixer, ``w^2`` clipped to the speed range."""
        tx, ty, tz = np.asarray(torque_frd_n_m, dtype=float).tolist()
        return np.array(self.allocate_floats(thrust_n, (tx, ty, tz)))

    def allocate_floats(
        self, thrust_n: float, torque_frd_n_m: tuple[float, float, float]
    ) -> list[float]:
        """:meth:`allocate` as floats (what ``Plant.step`` takes), for the in-process
        loop: the same product with the mixer's inverse, the clip and the root per rotor
        on floats, a row of the inverse at a time (numpy's 4x4 product cost more than its
        16 products), without the arrays in between."""
        t, x, y, z = float(thrust_n), *torque_frd_n_m
        low, high = self.rotor_speed_min_rad_s**2, self.rotor_speed_max_rad_s**2
        return [
            math.sqrt(min(max(a * t + b * x + c * y + d * z, low), high))
            for a, b, c, d in self._mixer_pinv_rows
        ]

    def hover_rotor_speeds_rad_s(self) -> NDArray[np.float64]:
        """Rotor speeds (n,) in rad/s balancing the weight with zero torque."""
        weight = self.mass_kg * G_M_S2
        if weight > self.max_thrust_n:
            raise ValueError(
                f"airframe {self.name!r} cannot hover: weight {weight:.3f} N > max thrust "
                f"{self.max_thrust_n:.3f} N"
            )
        return self.allocate(weight, (0.0, 0.0, 0.0))
