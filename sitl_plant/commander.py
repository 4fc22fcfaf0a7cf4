"""PX4 commander semantics for the SITL vehicle: modes, arming, failsafes, land detector.

Pure state machines: every method takes the simulated time (or a snapshot carrying it);
nothing here reads a clock, a socket or a file. ``sitl_plant.vehicle.Vehicle`` feeds a
``CommanderInput`` snapshot every outer-loop tick and forwards commands; the MAVLink
server (``sitl_plant.mavlink``) only ever talks to the vehicle.

What it mirrors (PX4 v1.18, checked against the SIH capture in
``tests/data/px4-sih/px4-reference.json``):

- modes: PX4's custom mode ``main << 16 | sub << 24`` and the base_mode flags PX4 sends
  (AUTO.* 29 disarmed / 157 armed; OFFBOARD 17 / 145, as measured);
- initial mode AUTO.LOITER; system_status UNINIT for the first second, then STANDBY
  (disarmed), ACTIVE (armed), CRITICAL while a failsafe holds the vehicle;
- arming: refused (TEMPORARILY_REJECTED, "Arming denied: ..." statustext) during the
  first ``PREARM_READY_S`` (no home yet; PX4 measured 2.04 s), when not on the ground,
  tilted, battery critical, outside the geofence, or in a mode that cannot run;
  ``force`` (param2 21196) skips every check. Disarm is refused in the air unless forced;
- OFFBOARD: only while a setpoint arrived less than ``COM_OF_LOSS_T`` ago (PX4's strict
  comparison: 0 s means never); otherwise TEMPORARILY_REJECTED with "Switching to
  Offboard is currently not available" (PX4 sends ACCEPTED first, then that: see
  ``px4_set_mode_acks``);
- offboard loss (no setpoint for ``COM_OF_LOSS_T`` or more while armed in OFFBOARD):
  "Failsafe activated", then ``COM_OBL_RC_ACT``; the default (0) holds (AUTO.LOITER) for
  ``COM_FAIL_ACT_T`` and then lands. As PX4's mode fallback, the failsafe clears when
  the stream comes back (back to OFFBOARD) or a mode is commanded;
- land detector: PX4's three stages (ground contact -> maybe landed -> landed, each
  ``LNDMC_TRIG_TIME / 3``), "Takeoff detected" / "Landing detected", auto-disarm
  ``COM_DISARM_LAND`` after landing ("Disarmed by landing") or ``COM_DISARM_PRFLT``
  after arming without taking off ("Disarmed by auto preflight disarming");
- geofence: ``GF_MAX_HOR_DIST`` / ``GF_MAX_VER_DIST`` from home, ``GF_ACTION``.
- pilot (``sitl_plant.pilot``): the stick modes (POSCTL, ALTCTL, STABILIZED, MANUAL,
  ACRO) only while MANUAL_CONTROL arrives; arming in them needs the throttle centred or
  below (POSCTL, ALTCTL) or low (the others); manual control loss (no input for
  ``COM_RC_LOSS_T``, armed with a pilot) is ``NAV_RCL_ACT`` (default Return, after a
  Hold of ``COM_FAIL_ACT_T``), unless ``COM_RCL_EXCEPT`` excepts the mode.

The modes and the enums shared with the wire are ``sitl_plant.modes``; the failsafe
actions ``sitl_plant.failsafes``; the arming checks and the geofence's limits
``sitl_plant.arming_checks``; the land detector is ``sitl_plant.land_detector``.

Statustexts end in a tab, as PX4's event-backed messages do on the wire (the reference
capture has "Failsafe activated\\t"); ``CommandOutcome.text`` has no tab.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from sitl_plant.arming_checks import (
    PREARM_READY_S,
    arm_denial,
    geofence_breach_text,
    pilot_available,
)
from sitl_plant.failsafes import (
    GF_ACTIONS,
    OBL_ACTIONS,
    RCL_ACTIONS,
    ArmDenial,
    Failsafe,
    FailsafeAction,
    FailsafeCause,
    rc_loss_ignored,
)
from sitl_plant.land_detector import Hysteresis, LandDetector, LandDetectorInput
from sitl_plant.modes import (
    NAV_MODES,
    PILOT_MODES,
    CommandOutcome,
    LandedState,
    MainMode,
    MavResult,
    MavState,
    NavState,
    Severity,
    desired_nav_state,
    mode_name,
    nav_base_mode,
    nav_custom_mode,
)
from sitl_plant.params import ParamTable
from sitl_plant.pilot import ManualControl

CBRK_FLIGHTTERM_KEY = 121212  # PX4: the breaker engaged, no flight termination
_POSITION_MODES = frozenset(
    {NavState.OFFBOARD, NavState.AUTO_MISSION, NavState.AUTO_LOITER, NavState.AUTO_RTL,
     NavState.AUTO_TAKEOFF, NavState.POSCTL, NavState.ORBIT}
)  # fmt: skip
BOOT_UNINIT_S = 1.0  # system_status is UNINIT before this (s after boot)


@dataclass(frozen=True)
class HomePosition:
    """HOME_POSITION: where the vehicle was armed (or first got a position)."""

    valid: bool
    pos_ned_m: tuple[float, float, float]
    lat_deg: float
    lon_deg: float
    alt_m: float  # AMSL


@dataclass(frozen=True)
class CommanderInput:
    """What the commander sees each tick (true state; the SITL's 'estimator' is perfect)."""

    t_s: float
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    tilt_rad: float  # angle between body z and world down
    rates_xy_rad_s: float
    specific_force_m_s2: float
    height_above_ground_m: float
    thrust_norm: float  # collective thrust being commanded
    climb_rate_controlled: bool
    in_descend: bool
    task_landing: bool  # the flight task is in a landing phase (AUTO.LAND, RTL's descent)
    battery_remaining: float  # 0..1
    lat_lon_alt: tuple[float, float, float]  # of pos_ned_m
    position_valid: bool = True  # the estimator's local position (lost without GPS)


class Commander:
    """PX4-like commander. ``update`` every outer-loop tick with a ``CommanderInput``;
    the command methods return a ``CommandOutcome``; ``pop_statustexts`` drains the
    announcements ``(severity, text)``.

    ``nav_state`` is what runs (the failsafe's mode while one is active), and
    ``user_intended`` what was last commanded. ``mode_epoch`` increments whenever the
    vehicle must (re)start its flight task: a new nav state, or a new takeoff target.
    """

    def __init__(self, params: ParamTable, origin_alt_m: float) -> None:
        self.params = params
        self.origin_alt_m = float(origin_alt_m)
        self.land_detector = LandDetector(params)
        self.armed = False
        self.terminated = False
        self.user_intended = NavState.AUTO_LOITER
        self.nav_state = NavState.AUTO_LOITER
        self.mode_epoch = 0
        self.takeoff_target_ned_z_m: float | None = None
        self.home = HomePosition(False, (0.0, 0.0, 0.0), math.nan, math.nan, math.nan)
        self.failsafe: Failsafe | None = None
        self.pilot = ManualControl(params)  # the sticks (MANUAL_CONTROL)
        self._pilot_lost_at_arming = True
        self._armed_t_s = 0.0
        self.last_input: CommanderInput | None = None
        self.have_taken_off_since_arming = False
        self._offboard_last_t_s: float | None = None
        self._auto_disarm = Hysteresis(False)
        self._geofence_breached = False
        self._queue: list[tuple[int, str]] = []
        self._t_s = 0.0
        # the navigator's (``sitl_plant.navigator``): is there a mission to fly, is a
        # position inside the fence list's geofence (lat, lon deg)
        self.mission_available: Callable[[], bool] = lambda: False
        self.inside_fence: Callable[[float, float], bool] = lambda lat, lon: True

    # -- announcements ----------------------------------------------------------------

    def announce(self, severity: Severity, text: str) -> None:
        """Queue a statustext; PX4's tab is appended."""
        self._queue.append((int(severity), text + "\t"))

    def pop_statustexts(self) -> list[tuple[int, str]]:
        out, self._queue = self._queue, []
        return out

    # -- observations -----------------------------------------------------------------

    @property
    def landed(self) -> bool:
        return self.land_detector.landed.state

    @property
    def failsafe_active(self) -> bool:
        return self.failsafe is not None

    @property
    def prearm_ok(self) -> bool:
        return self._t_s >= PREARM_READY_S

    @property
    def motors_enabled(self) -> bool:
        """Armed and not terminated (lockdown)."""
        return self.armed and not self.terminated

    @property
    def custom_main(self) -> int:
        return int(NAV_MODES[self.nav_state][0])

    @property
    def custom_sub(self) -> int:
        return int(NAV_MODES[self.nav_state][1])

    @property
    def custom_mode(self) -> int:
        return nav_custom_mode(self.nav_state)

    @property
    def base_mode(self) -> int:
        return nav_base_mode(self.nav_state, self.armed)

    def system_status(self, t_s: float | None = None) -> MavState:
        t = self._t_s if t_s is None else t_s
        if t < BOOT_UNINIT_S:
            return MavState.UNINIT
        if self.nav_state is NavState.TERMINATION:
            return MavState.FLIGHT_TERMINATION
        if self.armed and self.failsafe is not None:
            return MavState.CRITICAL
        return MavState.ACTIVE if self.armed else MavState.STANDBY

    def landed_state(self, task_landing: bool | None = None) -> LandedState:
        if self.landed:
            return LandedState.ON_GROUND
        if self.nav_state is NavState.AUTO_TAKEOFF:
            return LandedState.TAKEOFF
        landing = task_landing
        if landing is None:
            landing = self.last_input.task_landing if self.last_input is not None else False
        if self.nav_state is NavState.AUTO_LAND or landing:
            return LandedState.LANDING
        return LandedState.IN_AIR

    def offboard_signal_ok(self, t_s: float) -> bool:
        """A setpoint arrived less than COM_OF_LOSS_T (s) before ``t_s``. Strictly less,
        as PX4's offboard check (``now < last + COM_OF_LOSS_T``): with COM_OF_LOSS_T = 0
        no stream is ever valid, even one arriving in the same tick."""
        last = self._offboard_last_t_s
        return last is not None and t_s - last < self.params.get_float("COM_OF_LOSS_T")

    # -- inputs -----------------------------------------------------------------------

    def setpoint_received(self, t_s: float) -> None:
        """An offboard setpoint arrived at vehicle time ``t_s``."""
        self._offboard_last_t_s = t_s

    def update(self, inp: CommanderInput) -> None:
        """One commander tick."""
        t = inp.t_s
        self._t_s = t
        self.last_input = inp
        if not self.home.valid and t >= PREARM_READY_S:
            self._set_home(inp)
        self._update_land_detector(inp)
        self._update_auto_disarm(t)
        if self.armed:
            self._update_offboard_loss(t)
            self._update_manual_control_loss(t)
            self._update_position_loss(inp)
            self._update_geofence(inp)
            self._update_failsafe_progress(t)

    def _update_land_detector(self, inp: CommanderInput) -> None:
        was_landed = self.landed
        vel = inp.vel_ned_m_s
        det = self.land_detector.update(
            inp.t_s,
            LandDetectorInput(
                armed=self.motors_enabled,
                vz_m_s=vel[2],
                vxy_m_s=math.hypot(vel[0], vel[1]),
                thrust_norm=inp.thrust_norm,
                rates_xy_rad_s=inp.rates_xy_rad_s,
                specific_force_m_s2=inp.specific_force_m_s2,
                height_above_ground_m=inp.height_above_ground_m,
                climb_rate_controlled=inp.climb_rate_controlled,
                in_descend=inp.in_descend,
            ),
        )
        if self.armed and was_landed and not det.landed:
            self.have_taken_off_since_arming = True
            self.announce(Severity.INFO, "Takeoff detected")
        elif self.armed and not was_landed and det.landed:
            self.announce(Severity.INFO, "Landing detected")

    def _update_auto_disarm(self, t: float) -> None:
        if not self.armed:
            self._auto_disarm = Hysteresis(False)
            return
        if self.have_taken_off_since_arming:
            delay = self.params.get_float("COM_DISARM_LAND")
        else:
            delay = self.params.get_float("COM_DISARM_PRFLT")
        self._auto_disarm.delay_to_true_s = max(delay, 0.0)
        if self._auto_disarm.update(self.landed, t) and delay > 0.0:
            if self.have_taken_off_since_arming:
                self._disarm("landing")
            else:
                self._disarm("auto preflight disarming")

    def _update_offboard_loss(self, t: float) -> None:
        fs = self.failsafe
        if self.user_intended is not NavState.OFFBOARD:
            return
        ok = self.offboard_signal_ok(t)
        if fs is not None and fs.cause is FailsafeCause.OFFBOARD_LOSS and ok:
            # PX4's mode fallback clears with its condition: back to the intended mode
            self.failsafe = None
            self._resolve_nav_state()
        elif fs is None and not ok:
            action, delayed = OBL_ACTIONS[self.params.get_int("COM_OBL_RC_ACT")]
            delay = self.params.get_float("COM_FAIL_ACT_T") if delayed else 0.0
            self._trigger_failsafe(FailsafeCause.OFFBOARD_LOSS, action, t, delay)

    def _update_manual_control_loss(self, t: float) -> None:
        """PX4's manual control loss: NAV_RCL_ACT once the sticks are older than
        COM_RC_LOSS_T, unless the mode is excepted (COM_RCL_EXCEPT), input is disabled
        (COM_RC_IN_MODE 4) or there was none at arming (then it is optional until it
        comes)."""
        ok = self.pilot.signal_ok(t)
        if ok:
            self._pilot_lost_at_arming = False
        p = self.params
        ignored = rc_loss_ignored(self.user_intended, p.get_int("COM_RCL_EXCEPT"))
        if ok or ignored or self._pilot_lost_at_arming or p.get_int("COM_RC_IN_MODE") == 4:
            return
        fs = self.failsafe
        if fs is not None and fs.cause is FailsafeCause.MANUAL_CONTROL_LOSS:
            return
        action, delayed = RCL_ACTIONS.get(p.get_int("NAV_RCL_ACT"), (None, False))
        if action is not None:
            delay = p.get_float("COM_FAIL_ACT_T") if delayed else 0.0
            self._trigger_failsafe(FailsafeCause.MANUAL_CONTROL_LOSS, action, t, delay)

    def _update_position_loss(self, inp: CommanderInput) -> None:
        """No local position in a mode that needs one: land (PX4 descends)."""
        fs = self.failsafe
        if inp.position_valid or self.user_intended not in _POSITION_MODES:
            return
        if fs is None or fs.cause is not FailsafeCause.POSITION_LOSS:
            self._trigger_failsafe(FailsafeCause.POSITION_LOSS, FailsafeAction.LAND, inp.t_s)

    def critical_failure(self, t_s: float) -> None:
        """The failure detector's verdict (PX4 failsafe.cpp): disarm within COM_LKDOWN_TKO
        of the spool-up, terminate when CBRK_FLIGHTTERM allows, else only warn."""
        if not self.armed:
            return
        p = self.params
        early = p.get_float("COM_LKDOWN_TKO") + p.get_float("COM_SPOOLUP_TIME")
        self.announce(Severity.CRITICAL, "Critical failure detected (attitude)")
        if t_s - self._armed_t_s < early:
            self._disarm("failure detector")
        elif p.get_int("CBRK_FLIGHTTERM") != CBRK_FLIGHTTERM_KEY:
            self._trigger_failsafe(FailsafeCause.CRITICAL_FAILURE, FailsafeAction.TERMINATE, t_s)

    def _update_geofence(self, inp: CommanderInput) -> None:
        if not self.home.valid:
            return
        breach = self._geofence_breach_text(inp)
        if breach is None:
            self._geofence_breached = False
            return
        if self._geofence_breached or self.landed:
            return
        self._geofence_breached = True
        action = self.params.get_int("GF_ACTION")
        if action == 0:
            return
        self.announce(Severity.CRITICAL, breach)
        if action in GF_ACTIONS:
            self._trigger_failsafe(FailsafeCause.GEOFENCE, GF_ACTIONS[action], inp.t_s)

    def geofence_breached(self, inp: CommanderInput) -> bool:
        return self.home.valid and self._geofence_breach_text(inp) is not None

    def _geofence_breach_text(self, inp: CommanderInput) -> str | None:
        lat, lon, _ = inp.lat_lon_alt
        return geofence_breach_text(
            self.params, self.home.pos_ned_m, inp.pos_ned_m, (lat, lon), self.inside_fence
        )

    def _update_failsafe_progress(self, t: float) -> None:
        fs = self.failsafe
        if fs is None or fs.acting:
            return
        if t - fs.start_t_s >= fs.delay_s:
            fs.acting = True
            self._resolve_nav_state()

    # -- failsafe machinery -----------------------------------------------------------

    def _trigger_failsafe(
        self, cause: FailsafeCause, action: FailsafeAction, t: float, delay_s: float = 0.0
    ) -> None:
        current = self.failsafe
        if current is not None and current.action > action:
            return  # a more severe failsafe already acts
        self.failsafe = Failsafe(cause, action, t, delay_s, acting=delay_s <= 0.0)
        if delay_s > 0.0 and cause is not FailsafeCause.OFFBOARD_LOSS:
            # PX4's delayed failsafe (the offboard-loss text is the reference capture's)
            self.announce(
                Severity.CRITICAL,
                f"Failsafe activated: entering Hold for {int(delay_s + 0.5)} seconds",
            )
        else:
            self.announce(Severity.CRITICAL, "Failsafe activated")
        if action is FailsafeAction.DISARM:
            self.failsafe = None
            self._disarm("failsafe")
            return
        if action is FailsafeAction.TERMINATE:
            self.terminated = True
        self._resolve_nav_state()

    def _resolve_nav_state(self, force_new_task: bool = False) -> None:
        nav = self.user_intended if self.failsafe is None else self.failsafe.nav_state()
        if nav is not self.nav_state or force_new_task:
            self.nav_state = nav
            self.mode_epoch += 1
            self._on_enter(nav)

    def _on_enter(self, nav: NavState) -> None:
        """Announcements the navigator makes when a mode starts (while flying)."""
        if not self.armed or self.landed or self.last_input is None:
            return
        if nav is NavState.AUTO_LAND:
            self.announce(Severity.INFO, "Landing at current position")
        elif nav is NavState.AUTO_RTL:
            alt = self.last_input.lat_lon_alt[2]
            above = alt - self.home.alt_m if self.home.valid else math.nan
            self.announce(
                Severity.INFO, f"RTL: start return at {alt:.0f} m ({above:.0f} m above destination)"
            )

    # -- commands ---------------------------------------------------------------------

    def _set_home(self, inp: CommanderInput) -> None:
        lat, lon, alt = inp.lat_lon_alt
        self.home = HomePosition(True, tuple(float(v) for v in inp.pos_ned_m), lat, lon, alt)  # type: ignore[arg-type]

    def _arm_denial(self, inp: CommanderInput) -> ArmDenial | None:
        return arm_denial(
            inp, self.params, self.pilot, mode=self.user_intended,
            offboard_ok=self.offboard_signal_ok(inp.t_s),
            geofence_breached=self.geofence_breached(inp),
        )  # fmt: skip

    def arm(self, inp: CommanderInput, force: bool = False) -> CommandOutcome:
        """MAV_CMD_COMPONENT_ARM_DISARM param1 = 1 (``force``: param2 = 21196)."""
        if self.armed:
            return CommandOutcome(MavResult.ACCEPTED)
        if not force:
            denial = self._arm_denial(inp)
            if denial is not None:
                return self._reject(denial.value)
        self.armed = True
        self.terminated = False
        self.have_taken_off_since_arming = False
        self.failsafe = None
        self._geofence_breached = False
        self._auto_disarm = Hysteresis(False)
        self._set_home(inp)
        self._pilot_lost_at_arming = not self.pilot.signal_ok(inp.t_s)
        self._armed_t_s = inp.t_s
        self.announce(Severity.INFO, "Armed by external command")
        self._resolve_nav_state(force_new_task=True)
        return CommandOutcome(MavResult.ACCEPTED)

    def disarm(self, inp: CommanderInput, force: bool = False) -> CommandOutcome:
        """MAV_CMD_COMPONENT_ARM_DISARM param1 = 0; refused in the air unless forced."""
        if not self.armed:
            return CommandOutcome(MavResult.ACCEPTED)
        det = self.land_detector.state
        if not force and not (det.landed or det.maybe_landed):
            return self._reject("Disarming denied: not landed")
        self._disarm("external command")
        return CommandOutcome(MavResult.ACCEPTED)

    def _disarm(self, reason: str) -> None:
        self.armed = False
        self.terminated = False
        self.failsafe = None  # every failsafe clears on disarm
        self.announce(Severity.INFO, f"Disarmed by {reason}")
        self._resolve_nav_state(force_new_task=True)

    def set_mode(self, inp: CommanderInput, base_mode: int, main: int, sub: int) -> CommandOutcome:
        """MAV_CMD_DO_SET_MODE (param1 base_mode, param2 custom main, param3 custom sub)."""
        nav = desired_nav_state(base_mode, main, sub)
        if nav is None:
            text = "Unsupported auto mode" if main == MainMode.AUTO else "Unsupported mode"
            self.announce(Severity.ERROR, text)
            return CommandOutcome(MavResult.TEMPORARILY_REJECTED, text)
        if nav is NavState.AUTO_TAKEOFF:
            return self.takeoff(inp, math.nan)
        return self._request_mode(nav, inp)

    def _mode_available(self, nav: NavState, inp: CommanderInput) -> bool:
        if nav in PILOT_MODES:
            return pilot_available(self.params, self.pilot, inp.t_s)
        if nav is NavState.AUTO_MISSION:
            return self.mission_available()
        if nav is NavState.OFFBOARD:
            return self.offboard_signal_ok(inp.t_s)
        return True

    def _request_mode(self, nav: NavState, inp: CommanderInput) -> CommandOutcome:
        if not self._mode_available(nav, inp):
            return self._reject(f"Switching to {mode_name(nav)} is currently not available")
        return self._take_over(nav)

    def _take_over(self, nav: NavState, force_new_task: bool = False) -> CommandOutcome:
        """The user's mode ``nav``: a failsafe (unless terminated) yields to it."""
        self.user_intended = nav
        if self.failsafe is not None and not self.terminated:
            self.failsafe = None
        self._resolve_nav_state(force_new_task)
        return CommandOutcome(MavResult.ACCEPTED)

    def _reject(self, text: str) -> CommandOutcome:
        """TEMPORARILY_REJECTED with a CRITICAL statustext, as PX4 refuses."""
        self.announce(Severity.CRITICAL, text)
        return CommandOutcome(MavResult.TEMPORARILY_REJECTED, text)

    def takeoff(self, inp: CommanderInput, altitude_amsl_m: float) -> CommandOutcome:
        """MAV_CMD_NAV_TAKEOFF: climb to ``altitude_amsl_m`` (m AMSL; NaN: home +
        MIS_TAKEOFF_ALT) over the current position, then hold (AUTO.LOITER)."""
        if not self.home.valid:
            return self._reject("Takeoff denied: no home position yet")
        if math.isfinite(altitude_amsl_m):
            target_z = -(altitude_amsl_m - self.origin_alt_m)
        else:
            default = self.params.get_float("MIS_TAKEOFF_ALT")
            self.announce(Severity.INFO, f"Using default takeoff altitude: {default:.1f} m")
            target_z = self.home.pos_ned_m[2] - default
        if not self.landed and inp.pos_ned_m[2] <= target_z:
            self.announce(Severity.CRITICAL, "Already higher than takeoff altitude")
            return self._request_mode(NavState.AUTO_LOITER, inp)
        self.takeoff_target_ned_z_m = target_z
        return self._take_over(NavState.AUTO_TAKEOFF, force_new_task=True)

    def land(self, inp: CommanderInput) -> CommandOutcome:
        """MAV_CMD_NAV_LAND at the current position."""
        return self._request_mode(NavState.AUTO_LAND, inp)

    def return_to_launch(self, inp: CommanderInput) -> CommandOutcome:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH."""
        return self._request_mode(NavState.AUTO_RTL, inp)

    def mission_start(self, inp: CommanderInput) -> CommandOutcome:
        """MAV_CMD_MISSION_START: AUTO.MISSION and arm (PX4); DENIED without a mission."""
        if not self.mission_available():
            text = "Mission start denied! No valid mission"
            self.announce(Severity.CRITICAL, text)
            return CommandOutcome(MavResult.DENIED, text)
        outcome = self._request_mode(NavState.AUTO_MISSION, inp)
        if outcome.accepted and not self.armed:
            armed = self.arm(inp)
            if not armed.accepted:
                return armed
        return outcome

    def navigator_task(self, nav: NavState, inp: CommanderInput) -> CommandOutcome:
        """A mode whose task the navigator sets up anew (DO_REPOSITION's Hold, DO_ORBIT),
        restarted when already in it."""
        if not self.home.valid:
            return self._reject(f"Switching to {mode_name(nav)} is currently not available")
        return self._take_over(nav, force_new_task=True)

    def set_home(self, inp: CommanderInput, home: HomePosition | None) -> CommandOutcome:
        """MAV_CMD_DO_SET_HOME: ``home`` (None: the current position, refused before there
        is one, as PX4's ``setHomePosition``)."""
        if home is None:
            if inp.t_s < PREARM_READY_S:
                return CommandOutcome(MavResult.TEMPORARILY_REJECTED)
            self._set_home(inp)
        else:
            self.home = home
        return CommandOutcome(MavResult.ACCEPTED)

    def navigator_switch(self, nav: NavState) -> None:
        """The navigator's own mode change (a mission's RTL item)."""
        self.user_intended = nav
        self._resolve_nav_state()

    def takeoff_complete(self) -> None:
        """The takeoff task reached its altitude: PX4's navigator goes to Hold."""
        if self.user_intended is NavState.AUTO_TAKEOFF:
            self.user_intended = NavState.AUTO_LOITER
            self._resolve_nav_state()
