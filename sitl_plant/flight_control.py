"""The vehicle's control loops: what runs after the commander has decided the mode.

``FlightControl.outer_step`` (50 Hz, ``OUTER_RATE_HZ``): the mode's flight task (or the
OFFBOARD position setpoint, or the pilot's sticks), PX4's takeoff handling and the
``PositionController``, into the command the inner loop holds. ``FlightControl.inner_step``
(every control tick): that command (or, in OFFBOARD, the latest attitude, rate or
actuator setpoint) through the attitude -> rate -> allocation cascade
(``sitl_plant.px4.inner_loop``) into rotor speeds. Pure: every call takes the state and
the time it runs on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl_plant.airframe import Airframe
from sitl_plant.commander import Commander
from sitl_plant.failures import Failures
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
from sitl_plant.floats import V3, Quat, Vec, vec3
from sitl_plant.manual_tasks import ManualAltitudeTask, StabilizedControl, manual_task
from sitl_plant.modes import PILOT_MODES, NavState
from sitl_plant.navigation import NavigationState
from sitl_plant.navigator import Navigator
from sitl_plant.offboard_setpoints import OFF, InnerCommand, OffboardControl
from sitl_plant.params import ParamTable, px4_params_from_table
from sitl_plant.px4.inner_loop import InnerLoop
from sitl_plant.px4.position import PositionController
from sitl_plant.quat import qfrom_euler_zyx, quat_to_euler_zyx

OUTER_RATE_HZ = 50.0  # commander, flight tasks and position controller

_ZERO3: V3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class AttitudeTarget:
    """What the attitude / rate loop is tracking (ATTITUDE_TARGET).

    ``q_wxyz`` FRD -> NED (the current attitude when only rates are controlled),
    ``body_rates_frd_rad_s`` (3,) the rate setpoint, ``thrust_norm`` collective 0..1.
    """

    q_wxyz: Vec
    body_rates_frd_rad_s: Vec
    thrust_norm: float


class FlightControl:
    """The outer and inner loops of one vehicle (see the module docstring).

    ``commander``, ``navigator`` and ``failures`` are the vehicle's, shared; the cascade
    (``inner``, ``position_controller``) is built from ``params`` and rebuilt by
    ``rebuild_cascade`` when its gains change. ``offboard`` holds the offboard setpoints
    the vehicle receives.
    """

    def __init__(
        self,
        airframe: Airframe,
        params: ParamTable,
        commander: Commander,
        navigator: Navigator,
        failures: Failures,
        *,
        control_rate_hz: float,
        outer_period_s: float,
    ) -> None:
        self.airframe = airframe
        self.params = params
        self.commander = commander
        self.navigator = navigator
        self.failures = failures
        self.control_rate_hz = control_rate_hz
        self.control_period_s = 1.0 / control_rate_hz
        self.outer_period_s = outer_period_s
        px4 = px4_params_from_table(params)
        self.inner = InnerLoop(airframe, px4, rate_hz=control_rate_hz)
        self.position_controller = PositionController(px4)
        self.takeoff = TakeoffHandling(params)
        self.offboard = OffboardControl()
        self.task: FlightTask | None = None
        self._stabilized: StabilizedControl | None = None  # STABILIZED, MANUAL, ACRO
        self._task_epoch = -1
        self._command = OFF
        # what the commander's land detector hears of the loops
        self.thrust_norm = 0.0
        self.climb_rate_controlled = True
        self.in_descend = False
        self._was_motors_enabled = False
        self._zero_outputs = (0.0,) * len(airframe.rotors)
        self.motor_outputs = self._zero_outputs  # 0..1 per motor
        self.trajectory: TrajectorySetpoint | None = None  # what the position loop tracks
        # (q_wxyz, body rates, thrust) of ATTITUDE_TARGET; the dataclass is built on demand
        self._target_floats: tuple[Quat, V3, float] = ((1.0, 0.0, 0.0, 0.0), _ZERO3, 0.0)
        self._attitude_target: AttitudeTarget | None = None

    # -- observations -----------------------------------------------------------------

    @property
    def attitude_target(self) -> AttitudeTarget:
        if self._attitude_target is None:
            q, rates, thrust = self._target_floats
            self._attitude_target = AttitudeTarget(np.array(q), np.array(rates), thrust)
        return self._attitude_target

    @property
    def task_landing(self) -> bool:
        """The flight task is in a landing phase (AUTO.LAND, RTL's descent)."""
        return self.task is not None and self.task.landing

    # -- gains ------------------------------------------------------------------------

    def rebuild_cascade(self) -> None:
        """New gains for the cascade; the integrators carry over so that a change in
        flight does not bump the vehicle."""
        px4 = px4_params_from_table(self.params)
        old_inner, old_pos = self.inner, self.position_controller
        self.inner = InnerLoop(self.airframe, px4, rate_hz=self.control_rate_hz)
        self.position_controller = PositionController(px4)
        self.inner.rate.set_integral(old_inner.rate.integral)
        self.position_controller.set_velocity_integral(old_pos.velocity_integral)

    # -- outer loop -------------------------------------------------------------------

    def outer_step(self, state: NavigationState, ts: TaskState) -> None:
        """One outer-loop tick on ``state`` (``ts``: the flight task's view of it), after
        the commander's update: the command the inner loop holds until the next one."""
        c = self.commander
        t = ts.t_s
        self.offboard.refresh(t, (c.nav_state, c.armed))
        if c.mode_epoch != self._task_epoch:
            self._start_task(ts)
        motors = c.motors_enabled
        if motors and not self._was_motors_enabled:
            self.position_controller.reset()
            self.inner.reset()
        self._was_motors_enabled = motors
        trajectory = self._trajectory_setpoint(ts)
        self._handle_takeoff(state, trajectory, t, motors)

        if not motors:
            self._set_idle(state, position_controlled=True)
            self._command = OFF
            self.trajectory = trajectory
        elif self._stabilized is not None:
            self.trajectory = None
            cmd = self._stabilized.command(c.pilot.sticks(t), state.q_wxyz, self.outer_period_s)
            self._command, self.thrust_norm = cmd, cmd.thrust_norm
            self.climb_rate_controlled = self.in_descend = False
        elif c.nav_state is NavState.OFFBOARD and trajectory is None:
            self.trajectory = None
            self.climb_rate_controlled = False
            self.in_descend = False
            self._command = InnerCommand("offboard")  # resolved every tick in inner_step
        elif trajectory is None:
            self._set_idle(state, position_controlled=True)
        else:
            self._position_control(state, ts, trajectory)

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
                c.nav_state, ts, self.params, self.task, c.takeoff_target_ned_z_m,
                c.home.pos_ned_m,
            )  # fmt: skip
        self.task = task
        self._task_epoch = c.mode_epoch

    def _trajectory_setpoint(self, ts: TaskState) -> TrajectorySetpoint | None:
        """The OFFBOARD position setpoint, or the flight task's (None: no position loop)."""
        if self.commander.nav_state is NavState.OFFBOARD:
            return self.offboard.trajectory
        if self.task is None:
            return None
        trajectory = self.task.update(ts)
        if isinstance(self.task, TakeoffTask) and self.task.done:
            self.commander.takeoff_complete()
        return trajectory

    def _handle_takeoff(
        self, state: NavigationState, sp: TrajectorySetpoint | None, t_s: float, motors: bool
    ) -> None:
        landed = self.commander.landed
        if sp is None:
            self.takeoff.update(t_s, motors, landed, False)
            return
        want = wants_takeoff(sp, state.pos_ned_m)
        if isinstance(self.task, ManualAltitudeTask):
            want = self.task.want_takeoff  # the throttle stick's (PX4)
        self.takeoff.update(t_s, motors, landed, want)

    def _set_idle(self, state: NavigationState, position_controlled: bool) -> None:
        """Zero thrust, level at the current heading (PX4 before takeoff / on the ground)."""
        _, _, yaw = quat_to_euler_zyx(state.q_wxyz)
        self.position_controller.reset()
        self._command = InnerCommand("attitude", q_wxyz=qfrom_euler_zyx(0.0, 0.0, yaw))
        self.thrust_norm = 0.0
        self.climb_rate_controlled = position_controlled
        self.in_descend = False

    def _position_control(
        self, state: NavigationState, ts: TaskState, sp: TrajectorySetpoint
    ) -> None:
        self.trajectory = sp
        vz_sp = float(sp.vel_ned_m_s[2])
        self.in_descend = math.isfinite(vz_sp) and vz_sp > 0.1
        self.climb_rate_controlled = True
        tk = self.takeoff
        ground_contact = self.commander.land_detector.ground_contact.state
        if tk.not_taken_off or (tk.state is TakeoffState.FLIGHT and ground_contact):
            in_descend = self.in_descend
            self._set_idle(state, position_controlled=True)
            self.in_descend = in_descend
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
        self.thrust_norm = thrust

    # -- inner loop -------------------------------------------------------------------

    def inner_step(self, state: NavigationState) -> list[float]:
        """One control tick of the held command on ``state``: the rotor speeds (rad/s)."""
        cmd = self._command
        self._attitude_target = None
        if cmd.kind == "off":
            self.motor_outputs = self._zero_outputs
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
        self.motor_outputs = inner.last_motor_commands_floats
        return self._stop_failed_motors(rotor)

    def _offboard_command(self, state: NavigationState) -> InnerCommand:
        command = self.offboard.command()
        if command is None:  # nothing for the control mode's loop yet: hold the attitude
            return InnerCommand("attitude", q_wxyz=state.q_wxyz, thrust_norm=self.thrust_norm)
        self.thrust_norm = command.thrust_norm
        return command

    def _stop_failed_motors(self, rotor: list[float]) -> list[float]:
        """A stopped motor (``MAV_CMD_INJECT_FAILURE``): PX4's allocator does not know."""
        failures = self.failures
        if not failures.motor_stop_mask:
            return rotor
        outputs = self.motor_outputs
        self.motor_outputs = tuple(0.0 if failures.stopped(i) else u for i, u in enumerate(outputs))
        return [0.0 if failures.stopped(i) else r for i, r in enumerate(rotor)]
