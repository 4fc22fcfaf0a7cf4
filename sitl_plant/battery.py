"""A simple lithium-polymer battery for SYS_STATUS / BATTERY_STATUS.

Coulomb counting on a fixed capacity, a linear open-circuit voltage between the empty
and the charged cell voltage, and an internal resistance:

    I = I_avionics + P_rotors / V            P_rotors = P_hover (T / (m g))^1.5
    d(consumed)/dt = I                       soc = 1 - consumed / capacity
    V = n (V_empty + soc (V_charged - V_empty)) - I R

The rotor power follows momentum theory (power ~ thrust^1.5), scaled so that hover
draws ``hover_power_w_per_kg`` per kg of vehicle. ``min_soc`` mirrors PX4's simulated
battery (``SIM_BAT_MIN_PCT``, 50 % by default): the charge never drops below it, so
long simulated flights do not end in a low-battery failsafe. Defaults: 4S like PX4 SIH
(16.2 V full = 4 x ``BAT1_V_CHARGED`` 4.05 V), 5000 mAh.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

from sitl_plant.params import ParamTable

G_M_S2 = 9.81


class ChargeState(IntEnum):
    """MAV_BATTERY_CHARGE_STATE values (PX4's battery warning levels)."""

    OK = 1
    LOW = 2
    CRITICAL = 3
    EMERGENCY = 4


@dataclass(frozen=True)
class BatterySpec:
    cells: int = 4
    capacity_mah: float = 5000.0
    v_charged_per_cell: float = 4.05  # V, PX4 BAT1_V_CHARGED
    v_empty_per_cell: float = 3.6  # V, PX4 BAT1_V_EMPTY
    internal_resistance_ohm: float = 0.02  # whole pack
    avionics_current_a: float = 0.5  # drawn whenever powered
    hover_power_w_per_kg: float = 180.0  # electrical power at hover thrust
    min_soc: float = 0.5  # never below (PX4 SIM_BAT_MIN_PCT / 100); 0 = real drain
    low_threshold: float = 0.15  # BAT_LOW_THR
    critical_threshold: float = 0.07  # BAT_CRIT_THR
    emergency_threshold: float = 0.05  # BAT_EMERGEN_THR

    def __post_init__(self) -> None:
        if self.cells < 1:
            raise ValueError(f"cells must be >= 1, got {self.cells}")
        if not self.capacity_mah > 0.0:
            raise ValueError(f"capacity_mah must be > 0, got {self.capacity_mah}")
        if not self.v_charged_per_cell > self.v_empty_per_cell > 0.0:
            raise ValueError("need v_charged_per_cell > v_empty_per_cell > 0")
        if not 0.0 <= self.min_soc <= 1.0:
            raise ValueError(f"min_soc must be in [0, 1], got {self.min_soc}")


def battery_spec_from_params(p: ParamTable) -> BatterySpec:
    """The battery of the ``BAT*`` / ``SIM_BAT*`` parameters."""
    return BatterySpec(
        cells=p.get_int("BAT1_N_CELLS"),
        capacity_mah=p.get_float("BAT1_CAPACITY"),
        v_charged_per_cell=p.get_float("BAT1_V_CHARGED"),
        v_empty_per_cell=p.get_float("BAT1_V_EMPTY"),
        min_soc=p.get_float("SIM_BAT_MIN_PCT") / 100.0,
        low_threshold=p.get_float("BAT_LOW_THR"),
        critical_threshold=p.get_float("BAT_CRIT_THR"),
        emergency_threshold=p.get_float("BAT_EMERGEN_THR"),
    )


@dataclass(frozen=True)
class BatteryState:
    voltage_v: float  # pack voltage under load
    cell_count: int
    current_a: float  # drawn now (A, > 0 discharging)
    consumed_mah: float
    remaining: float  # state of charge, 0..1
    charge_state: ChargeState

    @property
    def remaining_pct(self) -> int:
        """Remaining charge in whole percent (SYS_STATUS.battery_remaining)."""
        return math.floor(100.0 * self.remaining + 0.5)


class Battery:
    """The battery; ``step`` it with the collective rotor thrust."""

    def __init__(self, spec: BatterySpec | None = None, vehicle_mass_kg: float = 1.0) -> None:
        self.spec = spec if spec is not None else BatterySpec()
        if not vehicle_mass_kg > 0.0:
            raise ValueError(f"vehicle_mass_kg must be > 0, got {vehicle_mass_kg}")
        self._mass_kg = float(vehicle_mass_kg)
        self._consumed_mah = 0.0
        self._current_a = self.spec.avionics_current_a
        self.min_soc = self.spec.min_soc

    def _soc(self) -> float:
        soc = 1.0 - self._consumed_mah / self.spec.capacity_mah
        return max(soc, self.min_soc, 0.0)

    def _ocv(self, soc: float) -> float:
        s = self.spec
        return s.cells * (s.v_empty_per_cell + soc * (s.v_charged_per_cell - s.v_empty_per_cell))

    def step(self, thrust_n: float, dt_s: float) -> None:
        """Draw current for ``dt_s`` (s) with total rotor thrust ``thrust_n`` (N, >= 0)."""
        s = self.spec
        weight = self._mass_kg * G_M_S2
        ratio = max(thrust_n, 0.0) / weight
        power_w = s.hover_power_w_per_kg * self._mass_kg * ratio**1.5
        v = max(self._ocv(self._soc()), 1e-3)
        self._current_a = s.avionics_current_a + power_w / v
        consumed = self._consumed_mah + self._current_a * dt_s / 3.6
        # hold at min_soc (PX4's simulated battery does), but keep counting nothing more
        self._consumed_mah = min(consumed, (1.0 - self.min_soc) * s.capacity_mah)

    @property
    def remaining(self) -> float:
        """State of charge now, 0..1 (``state.remaining`` without building the state)."""
        return self._soc()

    @property
    def state(self) -> BatteryState:
        s = self.spec
        soc = self._soc()
        if soc <= s.emergency_threshold:
            charge = ChargeState.EMERGENCY
        elif soc <= s.critical_threshold:
            charge = ChargeState.CRITICAL
        elif soc <= s.low_threshold:
            charge = ChargeState.LOW
        else:
            charge = ChargeState.OK
        voltage = self._ocv(soc) - self._current_a * s.internal_resistance_ohm
        return BatteryState(
            voltage_v=voltage,
            cell_count=s.cells,
            current_a=self._current_a,
            consumed_mah=self._consumed_mah,
            remaining=soc,
            charge_state=charge,
        )
