"""The SITL vehicle: physics + a PX4-like autopilot, advanced in simulated time.

``Vehicle`` is what ``sitl_plant.mavlink`` drives over MAVLink and what tests
drive directly. It joins the ``Plant`` (NED/FRD physics), ``Navigation`` (the state the
autopilot knows: ``sitl_plant.navigation``), the ``Commander`` (modes, arming,
failsafes, land detector), the navigator, ``FlightControl`` (the outer and inner loops:
``sitl_plant.flight_control``), a battery, the parameter table and the truth log.
Nothing here reads a clock or sleeps: ``step(duration_s)`` advances the simulation
deterministically.

Per control tick (``control_rate_hz``, >= 250 Hz; physics runs
``physics_rate_hz / control_rate_hz`` RK4 steps per tick):

- the navigation state (the truth, or the sensors sampled and the estimate updated);
- every ``OUTER_RATE_HZ`` (50 Hz) tick: commander update (land detector, failsafes,
  auto-disarm), the failure detector, the loops' outer step (flight task / offboard
  position setpoint -> takeoff handling -> ``PositionController`` -> attitude
  setpoint), battery;
- every tick: the inner step (attitude / rate controller and allocator, or in OFFBOARD
  the latest attitude, rate or actuator setpoint) -> rotor speeds -> physics;
- every ``truth_log_period_s``: one truth-log row.

Setpoints and commands may be given between ``step`` calls; setpoints are stamped with
the vehicle time on arrival (``last_setpoint_t_s``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from sitl_plant.airframe import Airframe
from sitl_plant.battery import Battery, BatteryState, battery_spec_from_params
from sitl_plant.commander import Commander, CommanderInput, HomePosition
from sitl_plant.ekf2.estimator import Estimator
from sitl_plant.failures import AttitudeFailureDetector, Failures
from sitl_plant.flight_control import OUTER_RATE_HZ, AttitudeTarget, FlightControl
from sitl_plant.flight_tasks import TakeoffState, TrajectorySetpoint
from sitl_plant.floats import Vec
from sitl_plant.geodetic import GeodeticOrigin, lat_lon_alt_from_ned, ned_from_lat_lon_alt
from sitl_plant.modes import (
    CommandOutcome,
    LandedState,
    MavResult,
    MavState,
    NavState,
    Severity,
    px4_mode_string,
)
from sitl_plant.navigation import Navigation, NavigationState
from sitl_plant.navigator import Navigator, VehicleSide
from sitl_plant.offboard_setpoints import (
    Floats,
    OffboardSetpoint,
    SetpointKind,
    actuator_setpoint,
    attitude_setpoint,
    position_setpoint,
)
from sitl_plant.params import (
    ParamTable,
    ParamValue,
    cascade_param_names,
    vehicle_params,
)
from sitl_plant.physics import Plant, PlantState
from sitl_plant.pilot import Sticks
from sitl_plant.quat import quat_to_euler_zyx
from sitl_plant.sensors import Sensors
from sitl_plant.truth_log import TruthLogWriter
from sitl_plant.wind import WindModel

__all__ = ["AttitudeTarget", "NavigationState", "Vehicle", "VehicleStatus"]


@dataclass(frozen=True)
class VehicleStatus:
    """Everything HEARTBEAT / SYS_STATUS / EXTENDED_SYS_STATE / HOME_POSITION /
    BATTERY_STATUS need."""

    t_s: float
    armed: bool
    nav_state: NavState
    mode: str  # "AUTO.LOITER", "OFFBOARD", ...
    custom_main: int
    custom_sub: int
    custom_mode: int  # main << 16 | sub << 24
    base_mode: int  # MAV_MODE_FLAG bits, SAFETY_ARMED when armed
    system_status: MavState
    landed_state: LandedState
    failsafe: bool
    prearm_ok: bool
    home: HomePosition
    battery: BatteryState


def physics_steps_per_tick(physics_rate_hz: float, control_rate_hz: float) -> int:
    """Physics steps per control tick; ValueError unless the control rate is >= 250 Hz
    and the physics rate a whole multiple of it."""
    if not control_rate_hz >= 250.0:
        raise ValueError(f"control_rate_hz {control_rate_hz!r}: must be >= 250 Hz")
    ratio = physics_rate_hz / control_rate_hz
    if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-9:
        raise ValueError(
            f"physics_rate_hz {physics_rate_hz!r} must be a whole multiple of "
            f"control_rate_hz {control_rate_hz!r}"
        )
    return round(ratio)


class Vehicle:
    """A PX4-like quadcopter in simulated time (see the module docstring).

    ``airframe``: the vehicle; ``wind``: a ``sitl_plant.wind`` model (NED acceleration);
    ``home_*``: the NED origin (WGS-84 deg, m AMSL; PX4 SIH's default location);
    ``params``: parameter overrides (PX4 names); ``truth_log_path``: CSV of the true
    state every ``truth_log_period_s`` (s, simulated); ``seed``: the sensor noise's (wind
    models carry their own seed);
    ``sensor_noise``: PX4 SIH's sensors and an EKF2-like estimator (``sitl_plant.sensors``,
    ``sitl_plant.ekf2``) instead of the true state for the loops and the telemetry;
    None takes the parameter ``SIM_SENS_NOISE`` (the airframe's ``autopilot_params`` or
    ``params`` may set it). The vehicle starts at the origin, on the ground, disarmed, in
    AUTO.LOITER. ``accept_actuator_setpoints``: take SET_ACTUATOR_CONTROL_TARGET (torque
    setpoints), which PX4 has no handler for since v1.14; off, as on PX4, they are
    ignored.

    The parts, each a module of its own: ``plant`` (physics), ``navigation`` (what the
    autopilot knows: truth, or sensors and estimate), ``commander`` (modes, arming,
    failsafes), ``navigator`` (missions, fence), ``control`` (the outer and inner loops),
    ``battery``, ``failures``, ``params``.
    """

    def __init__(
        self,
        airframe: Airframe,
        *,
        wind: WindModel | None = None,
        home_lat_deg: float = 47.397743,
        home_lon_deg: float = 8.545594,
        home_alt_m: float = 489.4,
        physics_rate_hz: float = 1000.0,
        control_rate_hz: float = 250.0,
        params: Mapping[str, ParamValue] | None = None,
        truth_log_path: str | Path | None = None,
        truth_log_period_s: float = 0.01,
        seed: int = 0,
        sensor_noise: bool | None = None,
        accept_actuator_setpoints: bool = False,
    ) -> None:
        self._physics_per_tick = physics_steps_per_tick(physics_rate_hz, control_rate_hz)
        self.airframe = airframe
        self.accept_actuator_setpoints = bool(accept_actuator_setpoints)
        self.seed = int(seed)
        self.origin = GeodeticOrigin(float(home_lat_deg), float(home_lon_deg), float(home_alt_m))
        self.params = self._load_params(params, sensor_noise)
        self.plant = Plant(airframe, wind, physics_rate_hz=physics_rate_hz)
        self._set_clock(control_rate_hz)
        self._build_autopilot()
        self._open_truth_log(truth_log_path, truth_log_period_s, physics_rate_hz)

    def _load_params(
        self, overrides: Mapping[str, ParamValue] | None, sensor_noise: bool | None
    ) -> ParamTable:
        """The parameter table: PX4's defaults, the airframe's, then ``overrides``."""
        values = dict(overrides or {})
        if sensor_noise is not None:
            values["SIM_SENS_NOISE"] = int(bool(sensor_noise))
        o = self.origin
        return vehicle_params(self.airframe, values, home=(o.lat_deg, o.lon_deg, o.alt_m))

    def _set_clock(self, control_rate_hz: float) -> None:
        """The control tick and the outer loop's share of it."""
        self.control_rate_hz = float(control_rate_hz)
        self.control_period_s = 1.0 / self.control_rate_hz
        self._outer_every = max(1, round(self.control_rate_hz / OUTER_RATE_HZ))
        self.outer_period_s = self._outer_every * self.control_period_s
        self._tick = 0
        self._pending_physics = 0.0  # fraction of a physics step carried between calls
        self._physics_to_tick = 0  # physics steps left before the next control tick
        self._rotor: list[float] = []

    def _build_autopilot(self) -> None:
        """Commander, navigator, battery, failures, the state source and the loops."""
        p = self.params
        self.commander = Commander(p, origin_alt_m=self.origin.alt_m)
        self.navigator = self._make_navigator()
        self.battery = Battery(battery_spec_from_params(p), vehicle_mass_kg=self.airframe.mass_kg)
        p.subscribe(self._on_param_changed)
        self.last_setpoint_t_s: float | None = None
        self.sensor_noise = p.get_int("SIM_SENS_NOISE") == 1
        n_rotors = len(self.airframe.rotors)
        self.failures = Failures(p, n_rotors, self.sensor_noise)
        self._failure_detector = AttitudeFailureDetector(p)
        self._critical = False
        self.navigation = Navigation(
            self.plant, self.failures, sensor_noise=self.sensor_noise, origin=self.origin,
            seed=self.seed, control_period_s=self.control_period_s,
        )  # fmt: skip
        self.control = FlightControl(
            self.airframe, p, self.commander, self.navigator, self.failures,
            control_rate_hz=self.control_rate_hz, outer_period_s=self.outer_period_s,
        )  # fmt: skip

    def _make_navigator(self) -> Navigator:
        """The navigator (``sitl_plant.navigator``), wired to the commander."""
        c = self.commander
        side = VehicleSide(
            to_ned=self.ned_from_lat_lon_alt, home_ned_m=lambda: c.home.pos_ned_m,
            home_alt_m=lambda: c.home.alt_m if c.home.valid else self.origin.alt_m,
            landed=lambda: c.landed, armed=lambda: c.armed, switch_mode=c.navigator_switch,
            announce=c.announce,
        )  # fmt: skip
        navigator = Navigator(self.params, side)
        c.mission_available = navigator.has_mission
        c.inside_fence = navigator.inside_fence
        return navigator

    def _open_truth_log(
        self, path: str | Path | None, period_s: float, physics_rate_hz: float
    ) -> None:
        """The truth log (none without ``path``), a row every ``period_s`` of physics."""
        self._log: TruthLogWriter | None = None
        self._log_every = max(1, round(period_s * physics_rate_hz))
        self._log_countdown = self._log_every
        if path is not None:
            self._log = TruthLogWriter(path, len(self.airframe.rotors), estimate=self.sensor_noise)
            self._write_log_row()

    # -- time -------------------------------------------------------------------------

    @property
    def t_s(self) -> float:
        """Simulated time since boot (s)."""
        return self.plant.t_s

    def step(self, duration_s: float) -> None:
        """Advance ``duration_s`` (s) of simulated time in whole physics steps (a remainder
        is carried to the next call). The control loops tick on their own grid, as an
        autopilot's do, whatever the caller's step: a 10 ms step with a 250 Hz loop stops
        between two ticks, the rotors keep the last command."""
        if duration_s < 0.0 or not math.isfinite(duration_s):
            raise ValueError(f"duration_s must be finite and >= 0, got {duration_s!r}")
        self._pending_physics += duration_s * self.plant.physics_rate_hz
        steps = math.floor(self._pending_physics + 1e-6)
        self._pending_physics = max(0.0, self._pending_physics - steps)
        while steps > 0:
            if self._physics_to_tick == 0:
                self._rotor = self._control_update()
                self._physics_to_tick = self._physics_per_tick
            n = min(steps, self._physics_to_tick)
            self._advance_physics(self._rotor, n)
            self._physics_to_tick -= n
            steps -= n

    def run_until(self, t_s: float) -> None:
        """Advance to simulated time ``t_s`` (s)."""
        if t_s > self.t_s:
            self.step(t_s - self.t_s)

    # -- observations -----------------------------------------------------------------

    @property
    def sensors(self) -> Sensors | None:
        """PX4 SIH's sensors (None without sensor noise)."""
        return self.navigation.sensors

    @property
    def estimator(self) -> Estimator | None:
        """The EKF2-like estimator (None without sensor noise)."""
        return self.navigation.estimator

    @property
    def plant_state(self) -> PlantState:
        """True state (NED/FRD)."""
        return self.plant.state

    @property
    def navigation_state(self) -> NavigationState:
        """The state the autopilot knows (NED / FRD float tuples): the true state now, or
        with ``sensor_noise`` the estimate of the last control tick, which the loops used
        and the telemetry sends."""
        return self.navigation.state

    def specific_force_frd(self) -> Vec:
        """Accelerometer reading (m/s^2, body FRD): the true specific force, or with
        ``sensor_noise`` the last IMU sample."""
        return self.navigation.specific_force_frd()

    @property
    def height_above_ground_m(self) -> float:
        """Distance from the vehicle down to the ground (m; DISTANCE_SENSOR)."""
        return self.navigation.height_above_ground(self.plant.rigid_body_state()[2])

    @property
    def motor_outputs(self) -> Vec:
        """Motor commands (n,), normalised 0..1 (0 when disarmed)."""
        return np.array(self.control.motor_outputs)

    @property
    def attitude_target(self) -> AttitudeTarget:
        return self.control.attitude_target

    @property
    def position_target(self) -> TrajectorySetpoint | None:
        """The trajectory setpoint the position controller tracks (POSITION_TARGET_LOCAL_NED);
        None when no position control runs (disarmed, OFFBOARD attitude/rates/actuators)."""
        return self.control.trajectory

    @property
    def nav_state(self) -> NavState:
        return self.commander.nav_state

    @property
    def takeoff_state(self) -> TakeoffState:
        return self.control.takeoff.state

    @property
    def offboard_setpoint_kind(self) -> SetpointKind | None:
        """The latest offboard setpoint's kind."""
        latest = self.control.offboard.latest
        return None if latest is None else latest.kind

    @property
    def control_mode_kind(self) -> SetpointKind | None:
        """The setpoint kind the control mode follows in OFFBOARD: the latest one when
        Commander last published its status (2 Hz, or a status change; PX4)."""
        return self.control.offboard.kind

    @property
    def status(self) -> VehicleStatus:
        c = self.commander
        return VehicleStatus(
            t_s=self.t_s,
            armed=c.armed,
            nav_state=c.nav_state,
            mode=px4_mode_string(c.nav_state),
            custom_main=c.custom_main,
            custom_sub=c.custom_sub,
            custom_mode=c.custom_mode,
            base_mode=c.base_mode,
            system_status=c.system_status(self.t_s),
            landed_state=c.landed_state(self.control.task_landing),
            failsafe=c.failsafe_active,
            prearm_ok=c.prearm_ok and c.home.valid,
            home=c.home,
            battery=self.battery.state,
        )

    def pop_statustexts(self) -> list[tuple[int, str]]:
        """Announcements since the last call, ``(MAV_SEVERITY, text)``, oldest first."""
        return self.commander.pop_statustexts()

    def lat_lon_alt(self, pos_ned_m: ArrayLike | None = None) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m AMSL) of ``pos_ned_m`` (default: the vehicle), by a
        flat-earth projection around the NED origin (``home_*``)."""
        pos = self.plant.rigid_body_state() if pos_ned_m is None else np.asarray(pos_ned_m)
        return lat_lon_alt_from_ned(self.origin, float(pos[0]), float(pos[1]), float(pos[2]))

    def ned_from_lat_lon_alt(self, lat_deg: float, lon_deg: float, alt_m: float) -> Vec:
        """Inverse of ``lat_lon_alt``: NED (3,) in m of a WGS-84 position (alt AMSL)."""
        return np.array(ned_from_lat_lon_alt(self.origin, lat_deg, lon_deg, alt_m))

    # -- commands ---------------------------------------------------------------------

    def commander_input(self) -> CommanderInput:
        """The commander's view of the vehicle now (for commands handled elsewhere)."""
        return self._commander_input()

    def command_arm(self, arm: bool, force: bool = False) -> CommandOutcome:
        """MAV_CMD_COMPONENT_ARM_DISARM (``force``: param2 == 21196)."""
        inp = self._commander_input()
        return self.commander.arm(inp, force) if arm else self.commander.disarm(inp, force)

    def command_set_mode(self, base_mode: int, custom_main: int, custom_sub: int) -> CommandOutcome:
        """MAV_CMD_DO_SET_MODE params 1-3. PX4 ACKs ACCEPTED first, then this result
        (``modes.px4_set_mode_acks``)."""
        return self.commander.set_mode(self._commander_input(), base_mode, custom_main, custom_sub)

    def command_takeoff(self, altitude_amsl_m: float = math.nan) -> CommandOutcome:
        """MAV_CMD_NAV_TAKEOFF param7 (m AMSL; NaN: home + MIS_TAKEOFF_ALT)."""
        return self.commander.takeoff(self._commander_input(), float(altitude_amsl_m))

    def command_land(self) -> CommandOutcome:
        """MAV_CMD_NAV_LAND at the current position."""
        return self.commander.land(self._commander_input())

    def command_inject_failure(self, unit: int, ftype: int, instance: int) -> CommandOutcome:
        """MAV_CMD_INJECT_FAILURE param1-3 (``sitl_plant.failures``)."""
        result, text = self.failures.inject(self.t_s, unit, ftype, instance)
        severity = Severity.WARNING if result is MavResult.ACCEPTED else Severity.ERROR
        self.commander.announce(severity, text)
        return CommandOutcome(result, None if result is MavResult.ACCEPTED else text)

    @property
    def position_valid(self) -> bool:
        """The local position is known (lost after GPS has been off EKF2_NOAID_TOUT)."""
        return self.failures.position_valid(self.t_s)

    def command_return_to_launch(self) -> CommandOutcome:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH."""
        return self.commander.return_to_launch(self._commander_input())

    def set_manual_control(self, roll: float, pitch: float, yaw: float, throttle: float) -> None:
        """MANUAL_CONTROL, decoded to PX4's ranges (``sitl_plant.pilot.Sticks``: each
        axis -1..1, throttle zero-centred), stamped with the vehicle time."""
        self.commander.pilot.receive(Sticks(self.t_s, roll, pitch, yaw, throttle))

    # -- offboard setpoints -----------------------------------------------------------

    def _accept_setpoint(self, sp: OffboardSetpoint | None) -> bool:
        if sp is None:
            return False  # ignored: not an offboard signal either
        self.control.offboard.receive(sp)
        self.last_setpoint_t_s = sp.t_s
        self.commander.setpoint_received(sp.t_s)
        return True

    def set_position_target_local_ned(
        self,
        pos_ned_m: ArrayLike,
        vel_ned_m_s: ArrayLike = (math.nan, math.nan, math.nan),
        acc_ned_m_s2: ArrayLike = (math.nan, math.nan, math.nan),
        yaw_rad: float = math.nan,
        yaw_rate_rad_s: float = math.nan,
    ) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED), NaN = ignored field.

        Every axis needs a position, velocity or acceleration, and north/east come in
        pairs (PX4's rule); otherwise the setpoint is ignored (returns False, not
        counted as an offboard signal). Yaw NaN holds the heading; a yaw rate is fed
        forward."""
        return self._accept_setpoint(
            position_setpoint(
                self.t_s, pos_ned_m, vel_ned_m_s, acc_ned_m_s2, yaw_rad, yaw_rate_rad_s
            )
        )

    def set_attitude_target(
        self,
        q_wxyz: Floats | None,
        body_rates_frd_rad_s: Floats = (math.nan, math.nan, math.nan),
        thrust_norm: float = math.nan,
    ) -> bool:
        """SET_ATTITUDE_TARGET, decoded: ``q_wxyz`` FRD -> NED (None: attitude ignored),
        body rates (3,) rad/s FRD (NaN: that rate ignored), collective thrust 0..1.

        With an attitude it drives the attitude controller; without, the rate controller
        (ignored axes hold their current rate). Body rates given with an attitude are
        not a feed-forward: as on PX4 they are a rate setpoint of their own, which the
        rate controller takes until the attitude controller's next one
        (``OffboardControl``). A non-finite thrust or a zero quaternion is ignored
        (returns False)."""
        return self._accept_setpoint(
            attitude_setpoint(self.t_s, q_wxyz, body_rates_frd_rad_s, thrust_norm)
        )

    def set_actuator_control_target(self, torque_norm: Floats, thrust_norm: float) -> bool:
        """SET_ACTUATOR_CONTROL_TARGET: normalised torque (3,) FRD in [-1, 1] and
        collective thrust 0..1, straight to the allocator. PX4 has no handler for this
        message since v1.14: ignored (returns False) unless the vehicle was built with
        ``accept_actuator_setpoints``, for direct torque control and older autopilots."""
        if not self.accept_actuator_setpoints:
            return False
        return self._accept_setpoint(actuator_setpoint(self.t_s, torque_norm, thrust_norm))

    @property
    def truth_log(self) -> TruthLogWriter | None:
        """The truth log being written (None without ``truth_log_path``)."""
        return self._log

    # -- lifecycle --------------------------------------------------------------------

    def close(self) -> None:
        """Flush and close the truth log."""
        if self._log is not None:
            self._log.close()

    def __enter__(self) -> Vehicle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- internals --------------------------------------------------------------------

    def _on_param_changed(self, name: str, value: ParamValue) -> None:
        if name == "MPC_THR_HOVER":
            # no thrust jump: the vertical integrator absorbs the change (PX4)
            self.control.position_controller.update_hover_thrust(float(value))
            self.control.rebuild_cascade()
        elif name in _CASCADE_NAMES:
            self.control.rebuild_cascade()
        elif name.startswith(("BAT", "SIM_BAT")):
            spec = battery_spec_from_params(self.params)
            self.battery.spec = spec
            self.battery.min_soc = spec.min_soc

    def _commander_input(self, state: NavigationState | None = None) -> CommanderInput:
        s = self.navigation_state if state is None else state
        _, x, y, _ = s.q_wxyz
        cos_tilt = min(max(1.0 - 2.0 * (x * x + y * y), -1.0), 1.0)
        pos = s.pos_ned_m
        fx, fy, fz = self.navigation.accelerometer()
        loops = self.control
        return CommanderInput(
            t_s=self.t_s,
            pos_ned_m=pos,
            vel_ned_m_s=s.vel_ned_m_s,
            tilt_rad=math.acos(cos_tilt),
            rates_xy_rad_s=math.hypot(s.rates_frd_rad_s[0], s.rates_frd_rad_s[1]),
            specific_force_m_s2=math.sqrt(fx * fx + fy * fy + fz * fz),
            height_above_ground_m=self.navigation.distance_to_ground(pos[2]),
            thrust_norm=loops.thrust_norm,
            climb_rate_controlled=loops.climb_rate_controlled,
            in_descend=loops.in_descend,
            task_landing=loops.task_landing,
            battery_remaining=self.battery.remaining,
            lat_lon_alt=lat_lon_alt_from_ned(self.origin, *pos),
            position_valid=self.failures.position_valid(self.t_s),
        )

    def _control_update(self) -> list[float]:
        """One control tick: outer loop when due, inner loop; the rotor command to hold."""
        state = self.navigation.update(self.t_s)
        if self._tick % self._outer_every == 0:
            self._outer_update(state)
        rotor = self.control.inner_step(state)
        self._tick += 1
        return rotor

    def _outer_update(self, state: NavigationState) -> None:
        """The commander and the failure detector on ``state``, then the loops' outer
        step, then the battery drawn by the motors' last outputs."""
        self.commander.update(self._commander_input(state))
        self._detect_failure(state)
        self.control.outer_step(state, self.navigation.task_state(self.t_s, state))
        self._step_battery()

    def _detect_failure(self, state: NavigationState) -> None:
        """PX4's failure detector on the attitude the autopilot knows; the commander
        hears each critical failure once."""
        roll, pitch, _ = quat_to_euler_zyx(state.q_wxyz)
        critical = self._failure_detector.update(self.t_s, roll, pitch)
        if critical and not self._critical:
            self.commander.critical_failure(self.t_s)
        self._critical = critical

    def _advance_physics(self, rotor: list[float], steps: int) -> None:
        remaining = steps
        dt = self.plant.dt_s
        if self._log is None:
            self.plant.step(rotor, remaining * dt)
            return
        while remaining > 0:
            n = min(remaining, self._log_countdown)
            self.plant.step(rotor, n * dt)
            remaining -= n
            self._log_countdown -= n
            if self._log_countdown == 0:
                self._log_countdown = self._log_every
                if self._log is not None:
                    self._write_log_row()

    def _step_battery(self) -> None:
        total = 0.0  # summed in order, as numpy's sum of a few values does
        for u in self.control.motor_outputs:
            total += u
        self.battery.step(total * self.airframe.max_rotor_thrust_n, self.outer_period_s)

    def _write_log_row(self) -> None:
        assert self._log is not None
        s = self.navigation.truth()
        c = self.commander
        self._log.write(
            t_s=self.t_s,
            pos_ned_m=s.pos_ned_m,
            vel_ned_m_s=s.vel_ned_m_s,
            q_wxyz=s.q_wxyz,
            rates_frd_rad_s=s.rates_frd_rad_s,
            wind_accel_ned_m_s2=self.plant.wind.accel_ned(self.t_s),
            rotor_speeds_rad_s=self.plant.rotor_speeds_floats(),
            armed=c.armed,
            nav_state=int(c.nav_state),
            custom_main=c.custom_main,
            custom_sub=c.custom_sub,
            landed_state=int(c.landed_state(self.control.task_landing)),
            estimate=self.navigation.estimate,
        )


_CASCADE_NAMES = frozenset(cascade_param_names())
