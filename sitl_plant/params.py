"""The SITL vehicle's own parameters: PX4 names, PX4 units, MAVLink types.

A ``ParamTable`` is what the vehicle answers PARAM_REQUEST_LIST / PARAM_REQUEST_READ /
PARAM_SET with. Parameters are stored as PX4 stores them: ``REAL32`` values are rounded
to float32 (so ``get("MPC_LAND_SPEED")`` is 0.699999988, exactly what a PARAM_VALUE
carries), ``INT32`` values are Python ints. The index order is alphabetical by name, as
PX4's, and stable for a given table (``param_index`` / ``param_count``).

Three kinds of parameter are listed:

- used: read by the vehicle (commander, flight tasks, control cascade, battery, land
  detector); setting one takes effect at the next control tick (listeners, see
  ``ParamTable.subscribe``);
- read-only: the airframe (``SIH_*``, ``CA_ROTOR*``) and identity values that cannot
  change while running; ``set`` refuses them;
- informational: PX4 parameters that clients read to decide what the autopilot is
  (e.g. ``COM_RC_IN_MODE``, ``NAV_DLL_ACT``), with PX4 SIH's values and no effect here.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, fields
from enum import IntEnum
from typing import Any, cast

from sitl_plant.airframe import Airframe
from sitl_plant.px4.control_params import Px4Params

ParamValue = int | float


class ParamType(IntEnum):
    """MAV_PARAM_TYPE values used by PX4."""

    INT32 = 6
    REAL32 = 9


class ParamKind(IntEnum):
    USED = 0  # read by the vehicle
    READ_ONLY = 1  # refused by set(): airframe / identity
    INFO = 2  # PX4 value for clients, no effect in the SITL


def float32(value: float) -> float:
    """``value`` rounded to the nearest IEEE float32 (as PX4 stores a REAL32)."""
    return struct.unpack("<f", struct.pack("<f", float(value)))[0]


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: PX4 name (<= 16 characters), type, default, range (inclusive),
    unit, kind and a one-line description. ``values`` enumerates the allowed values of
    an INT32 enum (empty: any integer in range)."""

    name: str
    param_type: ParamType
    default: ParamValue
    min_value: float
    max_value: float
    unit: str = ""
    description: str = ""
    kind: ParamKind = ParamKind.USED
    values: tuple[tuple[int, str], ...] = ()

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= 16 or not self.name.isascii():
            raise ValueError(f"parameter name {self.name!r}: 1-16 ASCII characters (MAVLink)")
        if not self.min_value <= self.max_value:
            raise ValueError(f"{self.name}: min {self.min_value} > max {self.max_value}")
        ok, _, reason = self.check(self.default)
        if not ok:
            raise ValueError(f"{self.name}: default {self.default!r} invalid: {reason}")

    def check(self, value: object) -> tuple[bool, ParamValue, str]:
        """``(ok, stored value, reason if not ok)`` for a candidate ``value``."""
        if isinstance(value, bool) or not isinstance(value, int | float):
            try:
                value = float(cast(Any, value))  # numpy scalars
            except (TypeError, ValueError):
                return False, 0, f"{value!r} is not a number"
        if not math.isfinite(float(value)):
            return False, 0, f"{value!r} is not finite"
        if self.param_type is ParamType.INT32:
            if float(value) != math.floor(float(value)):
                return False, 0, f"{value!r} is not an integer"
            stored: ParamValue = int(value)
            if not -(2**31) <= stored < 2**31:
                return False, 0, f"{value!r} does not fit an int32"
        else:
            stored = float32(float(value))
        if not self.min_value <= stored <= self.max_value:
            return False, stored, f"{value!r} outside [{self.min_value:g}, {self.max_value:g}]"
        if self.values and stored not in {v for v, _ in self.values}:
            allowed = ", ".join(f"{v} ({label})" for v, label in self.values)
            return False, stored, f"{value!r} is not one of {allowed}"
        return True, stored, ""


@dataclass(frozen=True)
class ParamEntry:
    """A parameter as PARAM_VALUE carries it."""

    index: int
    name: str
    value: ParamValue
    param_type: ParamType


Listener = Callable[[str, ParamValue], None]


class ParamTable:
    """Named parameters with PX4 semantics (see the module docstring).

    ``overrides`` (name -> value) replace defaults at construction; they may set
    read-only parameters too (that is how the vehicle fills in its airframe), but must
    pass the range and type checks (ValueError otherwise, naming the parameter).
    """

    def __init__(
        self, specs: Iterable[ParamSpec], overrides: Mapping[str, ParamValue] | None = None
    ) -> None:
        ordered = sorted(specs, key=lambda s: s.name)
        self._specs = {s.name: s for s in ordered}
        if len(self._specs) != len(ordered):
            raise ValueError("duplicate parameter names")
        self._names = [s.name for s in ordered]
        self._index = {name: i for i, name in enumerate(self._names)}
        self._values: dict[str, ParamValue] = {s.name: s.check(s.default)[1] for s in ordered}
        self._listeners: list[Listener] = []
        for name, value in (overrides or {}).items():
            spec = self._specs.get(name)
            if spec is None:
                raise ValueError(f"unknown parameter {name!r} in overrides")
            ok, stored, reason = spec.check(value)
            if not ok:
                raise ValueError(f"parameter {name}: {reason}")
            self._values[name] = stored

    # -- reading ----------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self._names)

    def __contains__(self, name: object) -> bool:
        return name in self._specs

    def get(self, name: str) -> ParamValue:
        """Current value (KeyError for an unknown name)."""
        return self._values[name]

    def get_float(self, name: str) -> float:
        return float(self._values[name])

    def get_int(self, name: str) -> int:
        return int(self._values[name])

    def spec(self, name: str) -> ParamSpec:
        return self._specs[name]

    def param_type(self, name: str) -> ParamType:
        return self._specs[name].param_type

    def index_of(self, name: str) -> int:
        """0-based ``param_index`` of ``name`` (KeyError if unknown)."""
        return self._index[name]

    def name_at(self, index: int) -> str:
        """Name at ``param_index`` (IndexError if out of range)."""
        if not 0 <= index < len(self._names):
            raise IndexError(f"param_index {index} outside [0, {len(self._names)})")
        return self._names[index]

    def entry(self, name: str) -> ParamEntry:
        spec = self._specs[name]
        return ParamEntry(self._index[name], name, self._values[name], spec.param_type)

    def items(self) -> list[ParamEntry]:
        """All parameters in index order (alphabetical), for PARAM_REQUEST_LIST."""
        return [self.entry(name) for name in self._names]

    def as_dict(self) -> dict[str, ParamValue]:
        return dict(self._values)

    # -- writing ----------------------------------------------------------------------

    def set(self, name: str, value: object) -> tuple[bool, ParamValue]:
        """Set ``name`` (PARAM_SET). Returns ``(ok, value now stored)``: on refusal
        (unknown name, read-only, wrong type, out of range, not an allowed enum value)
        the value is unchanged and returned, as PX4 answers with the current value.
        Unknown names give ``(False, nan)``. Listeners run only when the value changed."""
        spec = self._specs.get(name)
        if spec is None:
            return False, math.nan
        if spec.kind is ParamKind.READ_ONLY:
            return False, self._values[name]
        ok, stored, _ = spec.check(value)
        if not ok:
            return False, self._values[name]
        if stored != self._values[name]:
            self._values[name] = stored
            for listener in list(self._listeners):
                listener(name, stored)
        return True, stored

    def why_refused(self, name: str, value: object) -> str | None:
        """Reason ``set(name, value)`` would be refused, or None (for diagnostics)."""
        spec = self._specs.get(name)
        if spec is None:
            return f"unknown parameter {name!r}"
        if spec.kind is ParamKind.READ_ONLY:
            return f"{name} is read-only"
        ok, _, reason = spec.check(value)
        return None if ok else reason

    def subscribe(self, listener: Listener) -> None:
        """Call ``listener(name, value)`` after every accepted change."""
        self._listeners.append(listener)


# ---------------------------------------------------------------------------------------
# The vehicle's parameter set
# ---------------------------------------------------------------------------------------

R, INT = ParamType.REAL32, ParamType.INT32
INFO, RO = ParamKind.INFO, ParamKind.READ_ONLY
BIG = 1.0e9

# COM_OBL_RC_ACT: PX4's enum and numbering (offboard_loss_failsafe_mode). The manual
# fallbacks (0-2) need a pilot; this SITL has none, so they hold, then land (PX4 without
# RC would go to Return instead; our issue asks for hold, then land).
OFFBOARD_LOSS_ACTIONS: tuple[tuple[int, str], ...] = (
    (0, "Position mode: no pilot here -> Hold for COM_FAIL_ACT_T, then Land"),
    (1, "Altitude mode: as 0"),
    (2, "Stabilized: as 0"),
    (3, "Return mode"),
    (4, "Land mode"),
    (5, "Hold mode (indefinitely)"),
    (6, "Terminate (motors off)"),
    (7, "Disarm"),
)

# NAV_RCL_ACT: PX4's enum (gcs_connection_loss_failsafe_mode, 1..6).
RC_LOSS_ACTIONS: tuple[tuple[int, str], ...] = (
    (1, "Hold mode"),
    (2, "Return mode (after a Hold of COM_FAIL_ACT_T)"),
    (3, "Land mode (after a Hold of COM_FAIL_ACT_T)"),
    (5, "Terminate"),
    (6, "Disarm"),
)

# GF_ACTION: PX4's enum (geofence_violation_action).
GEOFENCE_ACTIONS: tuple[tuple[int, str], ...] = (
    (0, "None"),
    (1, "Warning"),
    (2, "Hold mode"),
    (3, "Return mode"),
    (4, "Terminate"),
    (5, "Land mode"),
)

_VEHICLE_SPECS: tuple[ParamSpec, ...] = (
    # -- commander ------------------------------------------------------------------
    ParamSpec("COM_OF_LOSS_T", R, 1.0, 0.0, 60.0, "s", "Offboard setpoint timeout"),
    ParamSpec(
        "COM_OBL_RC_ACT", INT, 0, 0, 7, "", "Offboard loss action", values=OFFBOARD_LOSS_ACTIONS
    ),
    ParamSpec(
        "COM_FAIL_ACT_T", R, 5.0, 0.0, 25.0, "s", "Hold time before a delayed failsafe action"
    ),
    ParamSpec("COM_DISARM_LAND", R, 2.0, -1.0, 20.0, "s", "Auto-disarm after landing (<= 0: off)"),
    ParamSpec(
        "COM_DISARM_PRFLT", R, 10.0, -1.0, 20.0, "s", "Auto-disarm if not taken off (<= 0: off)"
    ),
    ParamSpec("COM_SPOOLUP_TIME", R, 1.0, 0.0, 5.0, "s", "Motor spool-up time after arming"),
    ParamSpec("COM_ARM_WO_GPS", INT, 1, 0, 2, "", "Arming without GPS", INFO),
    ParamSpec(
        "COM_RC_IN_MODE", INT, 1, 0, 4, "", "Manual control input (4: disabled, else MAVLink)"
    ),
    ParamSpec("COM_RC_LOSS_T", R, 0.5, 0.0, 35.0, "s", "Manual control loss timeout"),
    ParamSpec(
        "COM_RCL_EXCEPT", INT, 0, 0, 31, "", "RC loss exceptions: 1 mission, 2 auto, 4 offboard"
    ),
    ParamSpec("NAV_DLL_ACT", INT, 0, 0, 6, "", "GCS connection loss action", INFO),
    ParamSpec(
        "NAV_RCL_ACT", INT, 2, 1, 6, "", "Manual control loss action", values=RC_LOSS_ACTIONS
    ),
    ParamSpec("CBRK_SUPPLY_CHK", INT, 0, 0, 894281, "", "Supply check circuit breaker", INFO),
    ParamSpec("SYS_FAILURE_EN", INT, 0, 0, 1, "", "Failure injection (MAV_CMD_INJECT_FAILURE)"),
    ParamSpec("FD_FAIL_R", INT, 60, 0, 180, "deg", "Failure detector: max roll (0: off)"),
    ParamSpec("FD_FAIL_P", INT, 60, 0, 180, "deg", "Failure detector: max pitch (0: off)"),
    ParamSpec("FD_FAIL_R_TTRI", R, 0.3, 0.02, 5.0, "s", "Failure detector: roll trigger time"),
    ParamSpec("FD_FAIL_P_TTRI", R, 0.3, 0.02, 5.0, "s", "Failure detector: pitch trigger time"),
    ParamSpec("COM_LKDOWN_TKO", R, 3.0, -1.0, 5.0, "s", "Critical failure after arming: disarm"),
    ParamSpec(
        "CBRK_FLIGHTTERM", INT, 121212, 0, 121212, "", "Flight termination breaker (121212: off)"
    ),
    ParamSpec(
        "EKF2_NOAID_TOUT", INT, 5000000, 500000, 10000000, "us", "Position valid without GPS"
    ),
    # -- navigator / flight tasks ---------------------------------------------------
    ParamSpec("MIS_TAKEOFF_ALT", R, 2.5, 0.0, 1000.0, "m", "Default takeoff altitude above home"),
    ParamSpec("NAV_MC_ALT_RAD", R, 0.8, 0.05, 200.0, "m", "Altitude acceptance radius"),
    ParamSpec("NAV_ACC_RAD", R, 10.0, 0.05, 200.0, "m", "Default waypoint acceptance radius"),
    ParamSpec("MPC_YAWRAUTO_MAX", R, 60.0, 5.0, 360.0, "deg/s", "Max yaw rate in auto modes"),
    ParamSpec("MC_ORBIT_RAD_MAX", R, 1000.0, 1.0, 10000.0, "m", "Max orbit radius"),
    ParamSpec("MPC_TKO_SPEED", R, 1.5, 1.0, 5.0, "m/s", "Takeoff climb rate"),
    ParamSpec("MPC_TKO_RAMP_T", R, 3.0, 0.0, 3.0, "s", "Takeoff ramp time"),
    ParamSpec("MPC_LAND_SPEED", R, 0.7, 0.6, 10.0, "m/s", "Landing descend rate"),
    ParamSpec("MPC_LAND_CRWL", R, 0.3, 0.1, 10.0, "m/s", "Descend rate below MPC_LAND_ALT3"),
    ParamSpec("MPC_LAND_ALT1", R, 10.0, 0.0, 122.0, "m", "Land: start slowing down"),
    ParamSpec("MPC_LAND_ALT2", R, 5.0, 0.0, 122.0, "m", "Land: MPC_LAND_SPEED below this"),
    ParamSpec("MPC_LAND_ALT3", R, 1.0, 0.0, 122.0, "m", "Land: MPC_LAND_CRWL below this"),
    ParamSpec("MPC_Z_V_AUTO_DN", R, 1.5, 0.5, 4.0, "m/s", "Auto descent speed"),
    ParamSpec("MPC_Z_V_AUTO_UP", R, 3.0, 0.5, 8.0, "m/s", "Auto climb speed"),
    ParamSpec("MPC_XY_CRUISE", R, 5.0, 3.0, 20.0, "m/s", "Auto horizontal cruise speed"),
    ParamSpec("MPC_ACC_HOR", R, 3.0, 2.0, 15.0, "m/s^2", "Auto horizontal acceleration"),
    ParamSpec("MPC_ACC_UP_MAX", R, 4.0, 2.0, 15.0, "m/s^2", "Max upward acceleration"),
    ParamSpec("MPC_ACC_DOWN_MAX", R, 3.0, 2.0, 15.0, "m/s^2", "Max downward acceleration"),
    ParamSpec("MPC_TILTMAX_LND", R, 12.0, 0.0, 180.0, "deg", "Max tilt during landing", INFO),
    ParamSpec("MPC_MANTHR_MIN", R, 0.08, 0.0, 1.0, "", "Min manual thrust (land detector)"),
    ParamSpec("RTL_RETURN_ALT", R, 60.0, 0.0, 150.0, "m", "RTL altitude", INFO),
    # -- stick modes (sitl_plant.manual_tasks) ------------------------------------------
    ParamSpec("MAN_DEADZONE", R, 0.1, 0.0, 1.0, "", "Stick deadzone (POSCTL, ALTCTL, yaw)"),
    ParamSpec(
        "MPC_POS_MODE",
        INT,
        4,
        0,
        4,
        "",
        "Position mode stick input",
        values=((0, "direct velocity"), (4, "acceleration based")),
    ),
    ParamSpec("MPC_VEL_MANUAL", R, 10.0, 3.0, 20.0, "m/s", "Max horizontal speed in POSCTL"),
    ParamSpec("MPC_JERK_MAX", R, 8.0, 0.5, 500.0, "m/s^3", "Max horizontal jerk in POSCTL"),
    ParamSpec("MPC_HOLD_MAX_XY", R, 0.8, 0.0, 3.0, "m/s", "Position lock below this speed"),
    ParamSpec("MPC_HOLD_MAX_Z", R, 0.6, 0.0, 3.0, "m/s", "Altitude lock below this climb rate"),
    ParamSpec("MPC_MAN_TILT_MAX", R, 35.0, 0.0, 90.0, "deg", "Max tilt in ALTCTL / STABILIZED"),
    ParamSpec("MPC_MAN_Y_MAX", R, 150.0, 0.0, 400.0, "deg/s", "Max yaw rate from the stick"),
    ParamSpec("MPC_MAN_Y_TAU", R, 0.08, 0.0, 5.0, "s", "Yaw stick filter time constant"),
    ParamSpec("MC_MAN_TILT_TAU", R, 0.0, 0.0, 2.0, "s", "Tilt stick filter (STABILIZED)"),
    ParamSpec(
        "MPC_THR_CURVE",
        INT,
        0,
        0,
        2,
        "",
        "Throttle curve (STABILIZED)",
        values=((0, "hover thrust at centre"), (1, "linear"), (2, "MPC_THR_HOVER at centre")),
    ),
    ParamSpec("MC_ACRO_R_MAX", R, 100.0, 0.0, 1800.0, "deg/s", "Max roll rate in ACRO"),
    ParamSpec("MC_ACRO_P_MAX", R, 100.0, 0.0, 1800.0, "deg/s", "Max pitch rate in ACRO"),
    ParamSpec("MC_ACRO_Y_MAX", R, 100.0, 0.0, 1800.0, "deg/s", "Max yaw rate in ACRO"),
    # -- geofence -------------------------------------------------------------------
    ParamSpec("GF_ACTION", INT, 2, 0, 5, "", "Geofence violation action", values=GEOFENCE_ACTIONS),
    ParamSpec(
        "GF_MAX_HOR_DIST", R, 0.0, 0.0, 10000.0, "m", "Max horizontal distance from home (0: off)"
    ),
    ParamSpec("GF_MAX_VER_DIST", R, 0.0, 0.0, 10000.0, "m", "Max altitude above home (0: off)"),
    # -- land detector --------------------------------------------------------------
    ParamSpec("LNDMC_Z_VEL_MAX", R, 0.25, 0.1, 10.0, "m/s", "Land detector: max climb rate"),
    ParamSpec("LNDMC_XY_VEL_MAX", R, 1.5, 0.0, 10.0, "m/s", "Land detector: max horizontal speed"),
    ParamSpec("LNDMC_ROT_MAX", R, 20.0, 0.1, 180.0, "deg/s", "Land detector: max rotation"),
    ParamSpec("LNDMC_TRIG_TIME", R, 1.0, 0.1, 10.0, "s", "Land detector trigger time"),
    ParamSpec("LNDMC_FFALL_THR", R, 2.0, 0.1, 10.0, "m/s^2", "Free fall: specific force below"),
    ParamSpec("LNDMC_FFALL_TTRI", R, 0.3, 0.02, 5.0, "s", "Free fall trigger time"),
    ParamSpec("LNDMC_ALT_GND", R, 2.0, -1.0, 10.0, "m", "Ground effect altitude", INFO),
    # -- battery --------------------------------------------------------------------
    ParamSpec("BAT1_N_CELLS", INT, 4, 1, 16, "", "Battery cells in series", RO),
    ParamSpec("BAT1_CAPACITY", R, 5000.0, 100.0, 100000.0, "mAh", "Battery capacity", RO),
    ParamSpec("BAT1_V_CHARGED", R, 4.05, 3.0, 5.0, "V", "Full cell voltage", RO),
    ParamSpec("BAT1_V_EMPTY", R, 3.6, 2.5, 4.5, "V", "Empty cell voltage", RO),
    ParamSpec("BAT_LOW_THR", R, 0.15, 0.12, 0.5, "", "Low battery threshold"),
    ParamSpec("BAT_CRIT_THR", R, 0.07, 0.05, 0.5, "", "Critical battery threshold (no arming)"),
    ParamSpec("BAT_EMERGEN_THR", R, 0.05, 0.03, 0.5, "", "Emergency battery threshold"),
    ParamSpec("SIM_BAT_MIN_PCT", R, 50.0, 0.0, 100.0, "%", "Simulated battery never drains below"),
    # -- identity -------------------------------------------------------------------
    ParamSpec("MAV_SYS_ID", INT, 1, 1, 250, "", "MAVLink system id (effective at restart)"),
    ParamSpec("MAV_COMP_ID", INT, 1, 1, 250, "", "MAVLink component id", RO),
    ParamSpec("MAV_TYPE", INT, 2, 0, 50, "", "MAV_TYPE (2: quadrotor)", RO),
    ParamSpec("SYS_AUTOSTART", INT, 10040, 0, 9999999, "", "Airframe (10040: SIH quadx)", RO),
    ParamSpec("SYS_HAS_MAG", INT, 1, 0, 2, "", "Magnetometer present", INFO),
    ParamSpec("SYS_HAS_BARO", INT, 1, 0, 1, "", "Barometer present", INFO),
    ParamSpec("EKF2_HGT_REF", INT, 1, 0, 3, "", "Height reference (1: GPS)", INFO),
    ParamSpec("SDLOG_MODE", INT, 1, -1, 4, "", "Logging mode", INFO),
    # -- simulation -----------------------------------------------------------------
    ParamSpec(
        "SIM_SENS_NOISE",
        INT,
        0,
        0,
        1,
        "",
        "Sensors and estimator: 0 perfect state, 1 PX4 SIH sensors + EKF2-like estimate (at start)",
        RO,
        values=((0, "perfect state"), (1, "PX4 SIH sensors, estimated state")),
    ),
)

# The control cascade's parameters: PX4 names are ``Px4Params``'s fields in
# upper case. Ranges are PX4's where it has them, generous otherwise.
_CASCADE_RANGES: dict[str, tuple[float, float, str]] = {
    "MC_ROLL_P": (0.0, 12.0, "1/s"),
    "MC_PITCH_P": (0.0, 12.0, "1/s"),
    "MC_YAW_P": (0.0, 5.0, "1/s"),
    "MC_YAW_WEIGHT": (0.0, 1.0, ""),
    "MC_ROLLRATE_MAX": (0.0, 1800.0, "deg/s"),
    "MC_PITCHRATE_MAX": (0.0, 1800.0, "deg/s"),
    "MC_YAWRATE_MAX": (0.0, 1800.0, "deg/s"),
    "MC_AIRMODE": (0, 2, ""),
    "MPC_THR_HOVER": (0.05, 0.9, ""),
    "MPC_THR_MIN": (0.05, 1.0, ""),
    "MPC_THR_MAX": (0.0, 1.0, ""),
    "MPC_THR_XY_MARG": (0.0, 0.5, ""),
    "MPC_TILTMAX_AIR": (20.0, 89.0, "deg"),
    "IMU_GYRO_CUTOFF": (0.0, 1000.0, "Hz"),
    "IMU_DGYRO_CUTOFF": (0.0, 1000.0, "Hz"),
    "MC_YAW_TQ_CUTOFF": (0.0, 10.0, "Hz"),
    "MPC_VELD_LP": (0.0, 10.0, "Hz"),
    "MPC_XY_VEL_MAX": (0.0, 20.0, "m/s"),
    "MPC_Z_VEL_MAX_UP": (0.5, 8.0, "m/s"),
    "MPC_Z_VEL_MAX_DN": (0.5, 4.0, "m/s"),
}


def cascade_param_names() -> tuple[str, ...]:
    """PX4 names of the ``Px4Params`` fields (the parameters that rebuild the cascade)."""
    return tuple(f.name.upper() for f in fields(Px4Params))


def _cascade_specs(hover_thrust: float) -> list[ParamSpec]:
    defaults = Px4Params.defaults()
    specs = []
    for f in fields(Px4Params):
        name = f.name.upper()
        lo, hi, unit = _CASCADE_RANGES.get(name, (0.0, BIG, ""))
        value = getattr(defaults, f.name)
        if name == "MPC_THR_HOVER":
            value = hover_thrust
        ptype = INT if isinstance(value, int) and not isinstance(value, bool) else R
        specs.append(ParamSpec(name, ptype, value, lo, hi, unit, "Control cascade (px4)"))
    return specs


def _airframe_specs(airframe: Airframe, home: tuple[float, float, float]) -> list[ParamSpec]:
    """Read-only parameters describing the airframe, PX4 SIH / control-allocation style."""
    ixx, iyy, izz = airframe.inertia_kg_m2
    t_max = airframe.max_rotor_thrust_n
    q_max = airframe.torque_coeff_n_m_s2 * airframe.rotor_speed_max_rad_s**2
    arm_roll = max(abs(r.position_frd_m[1]) for r in airframe.rotors)
    arm_pitch = max(abs(r.position_frd_m[0]) for r in airframe.rotors)
    lat, lon, alt = home
    rows: list[tuple[str, ParamType, ParamValue, str, str]] = [
        ("SIH_MASS", R, airframe.mass_kg, "kg", "Vehicle mass"),
        ("SIH_IXX", R, ixx, "kg m^2", "Inertia about x"),
        ("SIH_IYY", R, iyy, "kg m^2", "Inertia about y"),
        ("SIH_IZZ", R, izz, "kg m^2", "Inertia about z"),
        ("SIH_IXY", R, 0.0, "kg m^2", "Product of inertia"),
        ("SIH_IXZ", R, 0.0, "kg m^2", "Product of inertia"),
        ("SIH_IYZ", R, 0.0, "kg m^2", "Product of inertia"),
        ("SIH_T_MAX", R, t_max, "N", "Max thrust per rotor"),
        ("SIH_Q_MAX", R, q_max, "N m", "Max drag torque per rotor"),
        ("SIH_L_ROLL", R, arm_roll, "m", "Roll arm length"),
        ("SIH_L_PITCH", R, arm_pitch, "m", "Pitch arm length"),
        ("SIH_KDV", R, airframe.drag_n_s_m, "N s/m", "Translational drag"),
        ("SIH_KDW", R, airframe.rotational_damping_n_m_s_rad, "N m s/rad", "Rotational damping"),
        ("SIH_T_TAU", R, airframe.motor_time_constant_s, "s", "Motor time constant"),
        ("SIH_LOC_LAT0", R, lat, "deg", "Origin latitude"),
        ("SIH_LOC_LON0", R, lon, "deg", "Origin longitude"),
        ("SIH_LOC_H0", R, alt, "m", "Origin altitude AMSL"),
        ("SIH_VEHICLE_TYPE", INT, 0, "", "0: multicopter"),
        ("CA_ROTOR_COUNT", INT, len(airframe.rotors), "", "Number of rotors"),
    ]
    km = airframe.torque_coeff_n_m_s2 / airframe.thrust_coeff_n_s2
    for i, rotor in enumerate(airframe.rotors):
        x, y, z = rotor.position_frd_m
        rows += [
            (f"CA_ROTOR{i}_PX", R, x, "m", "Rotor position x (FRD)"),
            (f"CA_ROTOR{i}_PY", R, y, "m", "Rotor position y (FRD)"),
            (f"CA_ROTOR{i}_PZ", R, z, "m", "Rotor position z (FRD)"),
            (f"CA_ROTOR{i}_KM", R, rotor.spin * km, "m", "Moment coefficient (> 0: CCW)"),
            (f"CA_ROTOR{i}_CT", R, t_max, "N", "Thrust coefficient (max thrust)"),
        ]
    return [
        ParamSpec(name, ptype, value, -BIG, BIG, unit, text, RO)
        for name, ptype, value, unit, text in rows
    ]


def vehicle_param_specs(
    airframe: Airframe, home: tuple[float, float, float] = (47.397743, 8.545594, 489.4)
) -> tuple[ParamSpec, ...]:
    """Every parameter of a vehicle flying ``airframe`` with origin ``home``
    (lat deg, lon deg, alt m AMSL). ``MPC_THR_HOVER`` defaults to the airframe's hover
    thrust (normalised), so the cascade needs no hover-thrust estimator."""
    specs: list[ParamSpec] = list(_VEHICLE_SPECS)
    specs += _cascade_specs(float32(airframe.hover_thrust_normalized))
    specs += _airframe_specs(airframe, home)
    return tuple(specs)


def vehicle_params(
    airframe: Airframe,
    overrides: Mapping[str, ParamValue] | None = None,
    home: tuple[float, float, float] = (47.397743, 8.545594, 489.4),
) -> ParamTable:
    """The ``ParamTable`` of a vehicle (see ``vehicle_param_specs``): the airframe's own
    tuning (``autopilot_params``) over the defaults, then ``overrides`` over both."""
    merged: dict[str, ParamValue] = dict(airframe.autopilot_params)
    merged.update(overrides or {})
    return ParamTable(vehicle_param_specs(airframe, home), merged)


def px4_params_from_table(table: ParamTable) -> Px4Params:
    """The cascade's parameters as currently set in ``table``."""
    return Px4Params.from_dict({name: table.get(name) for name in cascade_param_names()})


def describe(specs: Sequence[ParamSpec]) -> list[str]:
    """Markdown table rows ``| name | type | default | unit | description |`` (docs)."""
    rows = []
    for s in sorted(specs, key=lambda s: s.name):
        default = f"{s.default:g}" if isinstance(s.default, float) else str(s.default)
        rows.append(f"| {s.name} | {s.param_type.name} | {default} | {s.unit} | {s.description} |")
    return rows
