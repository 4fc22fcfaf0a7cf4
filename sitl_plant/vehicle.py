"""The SITL vehicle: physics + a PX4-like autopilot, advanced in simulated time.

``Vehicle`` is what ``sitl_plant.mavlink`` drives over MAVLink and what tests
drive directly. It owns the ``Plant`` (NED/FRD physics), the PX4 control cascade
(``sitl_plant.px4``), the flight tasks, the ``Commander`` (modes, arming, failsafes, land
detector), a battery, the parameter table and the truth log. Nothing here reads a clock
or sleeps: ``step(duration_s)`` advances the simulation deterministically.

Loop structure per control tick (``control_rate_hz``, >= 250 Hz; physics runs
``physics_rate_hz / control_rate_hz`` RK4 steps per tick):

- every ``OUTER_RATE_HZ`` (50 Hz) tick: commander update (land detector, failsafes,
  auto-disarm), flight task / offboard position setpoint -> takeoff handling ->
  ``PositionController`` -> attitude setpoint, battery;
- every tick: attitude / rate controller and allocator (or, in OFFBOARD, the latest
  attitude, rate or actuator setpoint directly) -> rotor speeds -> physics;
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
from numpy.typing import ArrayLike, NDArray

from sitl_plant.airframe import Airframe
from sitl_plant.battery import Battery, BatterySpec, BatteryState
from sitl_plant.commander import Commander, CommanderInput, HomePosition
from sitl_plant.ekf2.estimator import Estimator
from sitl_plant.ekf2.spec import EstimatedState, EstimatorSpec
from sitl_plant.failures import AttitudeFailureDetector, Failures
from sitl_plant.flight_tasks import (
    FlightTask,
    TakeoffHandling,
    TakeoffState,
    TakeoffTask,
    TaskState,
    TrajectorySetpoint,
    limit_climb,
    task_for_nav_state,
    wants_takeoff,
)
from sitl_plant.floats import quat4, vec3
from sitl_plant.geodetic import GeodeticOrigin, lat_lon_alt_from_ned, ned_from_lat_lon_alt
from sitl_plant.manual_tasks import ManualAltitudeTask, StabilizedControl, manual_task
from sitl_plant.modes import (
    PILOT_MODES,
    CommandOutcome,
    LandedState,
    MavResult,
    MavState,
    NavState,
    Severity,
    px4_mode_string,
)
from sitl_plant.navigator import Navigator, VehicleSide
from sitl_plant.offboard_setpoints import (
    OFF,
    Floats,
    InnerCommand,
    OffboardControl,
    OffboardSetpoint,
    SetpointKind,
    actuator_setpoint,
    attitude_setpoint,
    position_setpoint,
)
from sitl_plant.params import (
    ParamValue,
    cascade_param_names,
    px4_params_from_table,
    vehicle_params,
)
from sitl_plant.physics import Plant, PlantState
from sitl_plant.pilot import Sticks
from sitl_plant.px4.inner_loop import InnerLoop
from sitl_plant.px4.position import PositionController
from sitl_plant.quat import Quat, quat_from_euler_zyx, quat_to_euler_zyx
from sitl_plant.sensors import Sensors, SensorSpec
from sitl_plant.truth_log import TruthLogWriter
from sitl_plant.wind import WindModel

Vec = NDArray[np.float64]
V3 = tuple[float, float, float]

OUTER_RATE_HZ = 50.0  # commander, flight tasks and position controller


@dataclass(frozen=True)
class AttitudeTarget:
    """What the attitude / rate loop is tracking (ATTITUDE_TARGET).

    ``q_wxyz`` FRD -> NED (the current attitude when only rates are controlled),
    ``body_rates_frd_rad_s`` (3,) the rate setpoint, ``thrust_norm`` collective 0..1.
    """

    q_wxyz: Vec
    body_rates_frd_rad_s: Vec
    thrust_norm: float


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


_ZERO3: V3 = (0.0, 0.0, 0.0)


# The rigid-body state as the autopilot knows it, float tuples (NED / FRD): the true
# state, or with sensor noise the estimate (``sitl_plant.ekf2``) that the loops and
# the telemetry use, as PX4 uses EKF2's. One type for both: the loops take either.
NavigationState = EstimatedState
_Kinematics = NavigationState  # the control tick's state (true or estimated)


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
        if not control_rate_hz >= 250.0:
            raise ValueError(f"control_rate_hz {control_rate_hz!r}: must be >= 250 Hz")
        ratio = physics_rate_hz / control_rate_hz
        if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(
                f"physics_rate_hz {physics_rate_hz!r} must be a whole multiple of "
                f"control_rate_hz {control_rate_hz!r}"
            )
        self.airframe = airframe
        self.accept_actuator_setpoints = bool(accept_actuator_setpoints)
        self.seed = int(seed)
        self.origin = GeodeticOrigin(float(home_lat_deg), float(home_lon_deg), float(home_alt_m))
        overrides = dict(params or {})
        if sensor_noise is not None:
            overrides["SIM_SENS_NOISE"] = int(bool(sensor_noise))
        self.params = vehicle_params(
            airframe, overrides, home=(self.origin.lat_deg, self.origin.lon_deg, self.origin.alt_m)
        )
        self.plant = Plant(airframe, wind, physics_rate_hz=physics_rate_hz)
        self.control_rate_hz = float(control_rate_hz)
        self.control_period_s = 1.0 / self.control_rate_hz
        self._physics_per_tick = round(ratio)
        self._outer_every = max(1, round(self.control_rate_hz / OUTER_RATE_HZ))
        self.outer_period_s = self._outer_every * self.control_period_s

        px4 = px4_params_from_table(self.params)
        self.inner = InnerLoop(airframe, px4, rate_hz=self.control_rate_hz)
        self.position_controller = PositionController(px4)
        self.commander = Commander(self.params, origin_alt_m=self.origin.alt_m)
        self.takeoff = TakeoffHandling(self.params)
        self.navigator = self._make_navigator()
        self.battery = Battery(self._battery_spec(), vehicle_mass_kg=airframe.mass_kg)
        self.params.subscribe(self._on_param_changed)

        self._tick = 0
        self._pending_physics = 0.0  # fraction of a physics step carried between calls
        self._physics_to_tick = 0  # physics steps left before the next control tick
        self._rotor: list[float] = []
        self._task: FlightTask | None = None
        self._stabilized: StabilizedControl | None = None  # STABILIZED, MANUAL, ACRO
        self._task_epoch = -1
        self._offboard = OffboardControl()
        self._command = OFF
        self._thrust_norm = 0.0
        self._climb_rate_controlled = True
        self._in_descend = False
        self._was_motors_enabled = False
        self._zero_outputs = (0.0,) * len(airframe.rotors)
        self._motor_outputs = self._zero_outputs
        self._trajectory: TrajectorySetpoint | None = None
        # (q_wxyz, body rates, thrust) of ATTITUDE_TARGET; the dataclass is built on demand
        self._target_floats: tuple[Quat, V3, float] = ((1.0, 0.0, 0.0, 0.0), _ZERO3, 0.0)
        self._attitude_target: AttitudeTarget | None = None
        self.last_setpoint_t_s: float | None = None

        self.sensor_noise = self.params.get_int("SIM_SENS_NOISE") == 1
        self.sensors: Sensors | None = None
        self.estimator: Estimator | None = None
        self._nav: NavigationState | None = None  # the estimate of the last control tick
        if self.sensor_noise:
            self._start_sensing()
        self.failures = Failures(self.params, len(airframe.rotors), self.sensor_noise)
        self._failure_detector = AttitudeFailureDetector(self.params)
        self._critical = False

        self._log: TruthLogWriter | None = None
        self._log_every = max(1, round(truth_log_period_s * physics_rate_hz))
        self._log_countdown = self._log_every
        if truth_log_path is not None:
            self._log = TruthLogWriter(
                truth_log_path, len(airframe.rotors), estimate=self.sensor_noise
            )
            self._write_log_row()

    def _start_sensing(self) -> None:
        """PX4 SIH's sensors and the estimator the loops then fly on (``SIM_SENS_NOISE``)."""
        self.sensors = Sensors(SensorSpec(), self.seed, self.origin)
        self.estimator = Estimator(
            EstimatorSpec(), self.control_period_s, home_alt_m=self.origin.alt_m,
            mag_field_ned_gauss=self.sensors.spec.mag_field_ned_gauss,
            earth_rate_ned_rad_s=self.sensors.earth_rate_ned_rad_s,
        )  # fmt: skip
        self._nav = self.estimator.state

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
    def plant_state(self) -> PlantState:
        """True state (NED/FRD)."""
        return self.plant.state

    @property
    def navigation_state(self) -> NavigationState:
        """The state the autopilot knows (NED / FRD float tuples): the true state now, or
        with ``sensor_noise`` the estimate of the last control tick, which the loops used
        and the telemetry sends."""
        if self._nav is not None:
            return self._nav
        return self._kinematics()

    def specific_force_frd(self) -> Vec:
        """Accelerometer reading (m/s^2, body FRD): the true specific force, or with
        ``sensor_noise`` the last IMU sample."""
        if self.sensors is not None and self.sensors.latest_imu is not None:
            return np.array(self.sensors.latest_imu.accel_frd_m_s2)
        return self.plant.specific_force_frd()

    @property
    def height_above_ground_m(self) -> float:
        """Distance from the vehicle down to the ground (m; DISTANCE_SENSOR)."""
        return self._height_above_ground(self.plant.rigid_body_state()[2])

    @property
    def motor_outputs(self) -> Vec:
        """Motor commands (n,), normalised 0..1 (0 when disarmed)."""
        return np.array(self._motor_outputs)

    @property
    def attitude_target(self) -> AttitudeTarget:
        if self._attitude_target is None:
            q, rates, thrust = self._target_floats
            self._attitude_target = AttitudeTarget(np.array(q), np.array(rates), thrust)
        return self._attitude_target

    @property
    def position_target(self) -> TrajectorySetpoint | None:
        """The trajectory setpoint the position controller tracks (POSITION_TARGET_LOCAL_NED);
        None when no position control runs (disarmed, OFFBOARD attitude/rates/actuators)."""
        return self._trajectory

    @property
    def nav_state(self) -> NavState:
        return self.commander.nav_state

    @property
    def takeoff_state(self) -> TakeoffState:
        return self.takeoff.state

    @property
    def offboard_setpoint_kind(self) -> SetpointKind | None:
        """The latest offboard setpoint's kind."""
        latest = self._offboard.latest
        return None if latest is None else latest.kind

    @property
    def control_mode_kind(self) -> SetpointKind | None:
        """The setpoint kind the control mode follows in OFFBOARD: the latest one when
        Commander last published its status (2 Hz, or a status change; PX4)."""
        return self._offboard.kind

    @property
    def status(self) -> VehicleStatus:
        c = self.commander
        task_landing = self._task is not None and self._task.landing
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
            landed_state=c.landed_state(task_landing),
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
        self._offboard.receive(sp)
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

    def _battery_spec(self) -> BatterySpec:
        p = self.params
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

    def _on_param_changed(self, name: str, value: ParamValue) -> None:
        if name == "MPC_THR_HOVER":
            # no thrust jump: the vertical integrator absorbs the change (PX4)
            self.position_controller.update_hover_thrust(float(value))
            self._rebuild_cascade()
        elif name in _CASCADE_NAMES:
            self._rebuild_cascade()
        elif name.startswith(("BAT", "SIM_BAT")):
            spec = self._battery_spec()
            self.battery.spec = spec
            self.battery.min_soc = spec.min_soc

    def _rebuild_cascade(self) -> None:
        """New gains for the cascade; the integrators carry over so that a change in
        flight does not bump the vehicle."""
        px4 = px4_params_from_table(self.params)
        old_inner, old_pos = self.inner, self.position_controller
        self.inner = InnerLoop(self.airframe, px4, rate_hz=self.control_rate_hz)
        self.position_controller = PositionController(px4)
        self.inner.rate.set_integral(old_inner.rate.integral)
        self.position_controller.set_velocity_integral(old_pos.velocity_integral)

    def _height_above_ground(self, z: float) -> float:
        ground = self.plant.ground_down_m
        return math.inf if ground is None else max(ground - z, 0.0)

    def _kinematics(self) -> _Kinematics:
        y = self.plant.rigid_body_state()
        return _Kinematics(y[0:3], y[3:6], y[6:10], y[10:13])  # type: ignore[arg-type]

    def _distance_to_ground(self, nav_down_m: float) -> float:
        """Height over the ground as the autopilot knows it: from ``nav_down_m`` on the
        true state; with sensor noise the distance sensor's (SIH's is noise-free: the
        true height)."""
        if self._nav is not None:
            return self._height_above_ground(self.plant.rigid_body_state()[2])
        return self._height_above_ground(nav_down_m)

    def _accelerometer(self) -> tuple[float, float, float]:
        if self.sensors is not None and self.sensors.latest_imu is not None:
            return self.sensors.latest_imu.accel_frd_m_s2
        return self.plant.specific_force_frd_floats()

    def _navigate(self, truth: _Kinematics) -> _Kinematics:
        """Sample the sensors on this control tick and update the estimate."""
        sensors, estimator = self.sensors, self.estimator
        assert sensors is not None and estimator is not None
        t = self.t_s
        imu = sensors.imu(
            t, self.plant.specific_force_frd_floats(), truth.rates_frd_rad_s, truth.q_wxyz
        )
        slow = sensors.sample_slow(t, truth.pos_ned_m, truth.vel_ned_m_s, truth.q_wxyz)
        gps, baro, mag = self.failures.slow(*slow)
        sample = self.failures.imu(imu)
        if sample is not None:  # no IMU: the estimate stops where it was
            estimator.update(sample, gps, baro, mag)
        nav = self._nav = estimator.state
        return nav

    def _commander_input(self, state: _Kinematics | None = None) -> CommanderInput:
        s = self.navigation_state if state is None else state
        _, x, y, _ = s.q_wxyz
        cos_tilt = min(max(1.0 - 2.0 * (x * x + y * y), -1.0), 1.0)
        pos = s.pos_ned_m
        fx, fy, fz = self._accelerometer()
        task_landing = self._task is not None and self._task.landing
        return CommanderInput(
            t_s=self.t_s,
            pos_ned_m=pos,
            vel_ned_m_s=s.vel_ned_m_s,
            tilt_rad=math.acos(cos_tilt),
            rates_xy_rad_s=math.hypot(s.rates_frd_rad_s[0], s.rates_frd_rad_s[1]),
            specific_force_m_s2=math.sqrt(fx * fx + fy * fy + fz * fz),
            height_above_ground_m=self._distance_to_ground(pos[2]),
            thrust_norm=self._thrust_norm,
            climb_rate_controlled=self._climb_rate_controlled,
            in_descend=self._in_descend,
            task_landing=task_landing,
            battery_remaining=self.battery.remaining,
            lat_lon_alt=lat_lon_alt_from_ned(self.origin, *pos),
            position_valid=self.failures.position_valid(self.t_s),
        )

    def _task_state(self, s: _Kinematics) -> TaskState:
        _, _, yaw = quat_to_euler_zyx(s.q_wxyz)
        return TaskState(
            t_s=self.t_s,
            pos_ned_m=s.pos_ned_m,
            vel_ned_m_s=s.vel_ned_m_s,
            yaw_rad=yaw,
            height_above_ground_m=self._distance_to_ground(s.pos_ned_m[2]),
        )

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

    def _start_task(self, ts: TaskState) -> None:
        c = self.commander
        task = self.navigator.task_for(c.nav_state, ts)
        if task is None:
            task = manual_task(c.nav_state, ts, self.params, c.pilot.sticks)
        self._stabilized = None
        if c.nav_state in PILOT_MODES and task is None:
            self._stabilized = StabilizedControl(self.params, c.nav_state)
        elif task is None:
            task = task_for_nav_state(
                c.nav_state, ts, self.params, self._task, c.takeoff_target_ned_z_m,
                c.home.pos_ned_m,
            )  # fmt: skip
        self._task = task
        self._task_epoch = c.mode_epoch

    def _control_update(self) -> list[float]:
        """One control tick: outer loop when due, inner loop; the rotor command to hold."""
        state = self._kinematics()
        if self.estimator is not None:
            state = self._navigate(state)
        if self._tick % self._outer_every == 0:
            self._outer_update(state)
        rotor = self._inner_update(state)
        self._tick += 1
        return rotor

    def _detect_failure(self, state: _Kinematics) -> None:
        """PX4's failure detector on the attitude the autopilot knows; the commander
        hears each critical failure once."""
        roll, pitch, _ = quat_to_euler_zyx(state.q_wxyz)
        critical = self._failure_detector.update(self.t_s, roll, pitch)
        if critical and not self._critical:
            self.commander.critical_failure(self.t_s)
        self._critical = critical

    def _outer_update(self, state: _Kinematics) -> None:
        c = self.commander
        c.update(self._commander_input(state))
        self._detect_failure(state)
        self._offboard.refresh(self.t_s, (c.nav_state, c.armed))
        ts = self._task_state(state)
        if c.mode_epoch != self._task_epoch:
            self._start_task(ts)
        motors = c.motors_enabled
        if motors and not self._was_motors_enabled:
            self.position_controller.reset()
            self.inner.reset()
        self._was_motors_enabled = motors

        trajectory: TrajectorySetpoint | None = None
        if c.nav_state is NavState.OFFBOARD:
            trajectory = self._offboard.trajectory
        elif self._task is not None:
            trajectory = self._task.update(ts)
            if isinstance(self._task, TakeoffTask) and self._task.done:
                c.takeoff_complete()

        if trajectory is None:
            self.takeoff.update(self.t_s, motors, c.landed, False)
        else:
            want = wants_takeoff(trajectory, state.pos_ned_m)
            if isinstance(self._task, ManualAltitudeTask):
                want = self._task.want_takeoff  # the throttle stick's (PX4)
            self.takeoff.update(self.t_s, motors, c.landed, want)

        if not motors:
            self._set_idle(state, position_controlled=True)
            self._command = OFF
            self._trajectory = trajectory
        elif self._stabilized is not None:
            self._trajectory = None
            cmd = self._stabilized.command(
                c.pilot.sticks(self.t_s), state.q_wxyz, self.outer_period_s
            )
            self._command, self._thrust_norm = cmd, cmd.thrust_norm
            self._climb_rate_controlled = self._in_descend = False
        elif c.nav_state is NavState.OFFBOARD and trajectory is None:
            self._trajectory = None
            self._climb_rate_controlled = False
            self._in_descend = False
            self._command = InnerCommand("offboard")  # resolved every tick in _inner_update
        elif trajectory is None:
            self._set_idle(state, position_controlled=True)
        else:
            self._position_control(state, ts, trajectory)

        self._step_battery()

    def _set_idle(self, state: _Kinematics, position_controlled: bool) -> None:
        """Zero thrust, level at the current heading (PX4 before takeoff / on the ground)."""
        _, _, yaw = quat_to_euler_zyx(state.q_wxyz)
        self.position_controller.reset()
        self._command = InnerCommand("attitude", q_wxyz=quat4(quat_from_euler_zyx(0.0, 0.0, yaw)))
        self._thrust_norm = 0.0
        self._climb_rate_controlled = position_controlled
        self._in_descend = False

    def _position_control(self, state: _Kinematics, ts: TaskState, sp: TrajectorySetpoint) -> None:
        self._trajectory = sp
        vz_sp = float(sp.vel_ned_m_s[2])
        self._in_descend = math.isfinite(vz_sp) and vz_sp > 0.1
        self._climb_rate_controlled = True
        tk = self.takeoff
        ground_contact = self.commander.land_detector.ground_contact.state
        if tk.not_taken_off or (tk.state is TakeoffState.FLIGHT and ground_contact):
            in_descend = self._in_descend
            self._set_idle(state, position_controlled=True)
            self._in_descend = in_descend
            return
        desired_up = sp.speed_up_max_m_s
        if not math.isfinite(desired_up):
            desired_up = self.params.get_float("MPC_Z_VEL_MAX_UP")
        rampup = tk.state is TakeoffState.RAMPUP
        pos, vel, acc = sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2
        if rampup or math.isfinite(sp.speed_up_max_m_s):
            pos, vel, acc = limit_climb(
                sp, state.pos_ned_m, tk.speed_up_limit(desired_up),
                self.params.get_float("MPC_Z_P"), rampup,
            )  # fmt: skip
        try:
            q_sp, thrust, _ = self.position_controller.update_floats(
                vec3(pos), vec3(vel), vec3(acc), sp.yaw_rad, state.pos_ned_m,
                state.vel_ned_m_s, self.outer_period_s, yaw_rad=ts.yaw_rad,
            )  # fmt: skip
        except ValueError:
            self._set_idle(state, position_controlled=True)  # invalid setpoint: PX4 idles too
            return
        yaw_rate = sp.yaw_rate_rad_s if math.isfinite(sp.yaw_rate_rad_s) else 0.0
        self._command = InnerCommand(
            "attitude", q_wxyz=q_sp, thrust_norm=thrust, yaw_rate_ff_rad_s=yaw_rate
        )
        self._thrust_norm = thrust

    def _inner_update(self, state: _Kinematics) -> list[float]:
        cmd = self._command
        self._attitude_target = None
        if cmd.kind == "off":
            self._motor_outputs = self._zero_outputs
            self._target_floats = (state.q_wxyz, _ZERO3, 0.0)
            return list(self._zero_outputs)
        if cmd.kind == "offboard":
            cmd = self._offboard_command(state)
        detector = self.commander.land_detector
        landed = detector.landed.state or detector.maybe_landed.state
        dt = self.control_period_s
        inner = self.inner
        if cmd.kind == "attitude":
            assert cmd.q_wxyz is not None
            rotor = inner.step_attitude_floats(
                cmd.q_wxyz, cmd.thrust_norm, cmd.yaw_rate_ff_rad_s, state.q_wxyz,
                state.rates_frd_rad_s, dt, landed,
            )  # fmt: skip
            self._target_floats = (cmd.q_wxyz, inner.last_rates_sp_floats, cmd.thrust_norm)
        elif cmd.kind == "rates":
            assert cmd.rates_frd_rad_s is not None
            rotor = inner.step_rates_floats(
                cmd.rates_frd_rad_s, cmd.thrust_norm, state.rates_frd_rad_s, dt, landed
            )
            self._target_floats = (state.q_wxyz, inner.last_rates_sp_floats, cmd.thrust_norm)
        else:
            assert cmd.torque_norm is not None
            rotor = inner.step_torque_floats(
                cmd.torque_norm, cmd.thrust_norm, state.rates_frd_rad_s, dt
            )
            self._target_floats = (state.q_wxyz, _ZERO3, cmd.thrust_norm)
        self._motor_outputs = inner.last_motor_commands_floats
        if self.failures.motor_stop_mask:  # a stopped motor: PX4's allocator does not know
            rotor = [0.0 if self.failures.stopped(i) else r for i, r in enumerate(rotor)]
            outputs = self._motor_outputs
            self._motor_outputs = tuple(
                0.0 if self.failures.stopped(i) else u for i, u in enumerate(outputs)
            )
        return rotor

    def _offboard_command(self, state: _Kinematics) -> InnerCommand:
        command = self._offboard.command()
        if command is None:  # nothing for the control mode's loop yet: hold the attitude
            return InnerCommand("attitude", q_wxyz=state.q_wxyz, thrust_norm=self._thrust_norm)
        self._thrust_norm = command.thrust_norm
        return command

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
        for u in self._motor_outputs:
            total += u
        self.battery.step(total * self.airframe.max_rotor_thrust_n, self.outer_period_s)

    def _write_log_row(self) -> None:
        assert self._log is not None
        s = self._kinematics()
        c = self.commander
        task_landing = self._task is not None and self._task.landing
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
            landed_state=int(c.landed_state(task_landing)),
            estimate=self._nav,
        )


_CASCADE_NAMES = frozenset(cascade_param_names())
