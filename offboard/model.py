"""What the controller knows of the vehicle: rigid-body constants and actuator ranges."""

from __future__ import annotations

from dataclasses import dataclass

GRAVITY_M_S2 = 9.81


@dataclass(frozen=True)
class VehicleModel:
    """Rigid-body model of the controller (z-up world, FLU body).

    ``thrust_min_n``/``thrust_max_n`` bound the collective thrust ``U1`` the rotors can
    produce; ``max_thrust_n`` also normalises thrust on MAVLink (PX4 with
    ``THR_MDL_FAC = 0`` maps normalised thrust linearly to rotor thrust).
    """

    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]
    thrust_min_n: float
    thrust_max_n: float
    torque_max_n_m: tuple[float, float, float]  # body FLU, what the rotors can give at hover
    drag_per_mass_1_s: float = 0.0  # linear translational drag k/m: v_dot = a - (k/m) v + d
    # per axis, the torque (N m) the autopilot's mixer makes of a normalised torque of 1
    # (torque setpoints); None: torque_max_n_m
    torque_per_unit_n_m: tuple[float, float, float] | None = None
    gravity_m_s2: float = GRAVITY_M_S2
    # first-order lag of the rotors behind the thrust sent (s; 0: none): the law sends its
    # thrust that much ahead, and models what the rotors gave with it (offboard.controller)
    motor_time_constant_s: float = 0.0

    @property
    def hover_thrust_n(self) -> float:
        return self.mass_kg * self.gravity_m_s2

    @property
    def hover_thrust_normalized(self) -> float:
        return self.hover_thrust_n / self.thrust_max_n
