"""Unit tests of the SITL autopilot's pure parts: parameters, mode encoding, the
commander's state machine, the land detector, the battery and the truth log.

Reference values are PX4 v1.18 SIH's, from tests/data/px4-sih/px4-reference.json
(base_mode 29 idle in AUTO.LOITER, 157 armed, 145 armed in OFFBOARD; custom_mode
0x3040000 for AUTO.LOITER, 0x60000 for OFFBOARD; COMMAND_ACK sequences).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mission.airframes import load_airframe
from sitl_plant.arming_checks import PREARM_READY_S
from sitl_plant.battery import Battery, BatterySpec, ChargeState
from sitl_plant.commander import ArmDenial, Commander, CommanderInput
from sitl_plant.land_detector import Hysteresis, LandDetector, LandDetectorInput
from sitl_plant.modes import (
    AutoSubMode,
    CommandOutcome,
    LandedState,
    MainMode,
    MavResult,
    MavState,
    ModeFlag,
    NavState,
    custom_mode,
    desired_nav_state,
    nav_base_mode,
    nav_custom_mode,
    px4_mode_string,
    px4_set_mode_acks,
    split_custom_mode,
)
from sitl_plant.params import (
    ParamSpec,
    ParamTable,
    ParamType,
    cascade_param_names,
    float32,
    px4_params_from_table,
    vehicle_params,
)
from sitl_plant.pilot import Sticks
from sitl_plant.truth_log import TruthLogWriter, read_truth_log, truth_log_columns

CUSTOM = int(ModeFlag.CUSTOM_MODE_ENABLED)


@pytest.fixture(scope="module")
def airframe():
    return load_airframe("sih-quadx")


@pytest.fixture
def params(airframe) -> ParamTable:
    return vehicle_params(airframe)


def ground(t_s: float, **changes) -> CommanderInput:
    """A vehicle at rest on the ground at the origin."""
    inp = CommanderInput(
        t_s=t_s,
        pos_ned_m=(0.0, 0.0, 0.0),
        vel_ned_m_s=(0.0, 0.0, 0.0),
        tilt_rad=0.0,
        rates_xy_rad_s=0.0,
        specific_force_m_s2=9.81,
        height_above_ground_m=0.0,
        thrust_norm=0.0,
        climb_rate_controlled=True,
        in_descend=False,
        task_landing=False,
        battery_remaining=1.0,
        lat_lon_alt=(47.397743, 8.545594, 489.4),
    )
    return replace(inp, **changes)


def hovering(t_s: float, z: float = -5.0, **changes) -> CommanderInput:
    values = {"pos_ned_m": (0.0, 0.0, z), "height_above_ground_m": -z, "thrust_norm": 0.49}
    values.update(changes)
    return replace(ground(t_s), **values)


def run(commander: Commander, t0: float, t1: float, make, dt: float = 0.02) -> None:
    """Update the commander every ``dt`` from ``t0`` to ``t1`` with ``make(t)`` inputs."""
    for k in range(round((t1 - t0) / dt)):
        commander.update(make(t0 + k * dt))


def texts(commander: Commander) -> list[str]:
    return [text for _, text in commander.pop_statustexts()]


def airborne_commander(params: ParamTable, t_s: float = 3.0) -> Commander:
    """Armed on the ground at 2.5 s, then flying at 5 m; updated up to ``t_s``."""
    c = Commander(params, origin_alt_m=489.4)
    run(c, 0.0, 2.5, ground)
    assert c.arm(ground(2.5)).accepted
    run(c, 2.5, t_s, hovering)
    c.pop_statustexts()
    return c


# ---------------------------------------------------------------------------------------
# Parameters
# ---------------------------------------------------------------------------------------


def test_that_params_carry_px4_names_types_and_reference_values(params):
    assert params.get("COM_OF_LOSS_T") == 1.0
    assert params.get("COM_DISARM_LAND") == 2.0
    assert params.get("COM_DISARM_PRFLT") == 10.0
    assert params.get("MIS_TAKEOFF_ALT") == 2.5
    assert params.get("SYS_AUTOSTART") == 10040
    assert params.get("MAV_SYS_ID") == 1
    assert params.get("COM_OBL_RC_ACT") == 0
    assert params.param_type("COM_OBL_RC_ACT") is ParamType.INT32
    assert params.param_type("MPC_TKO_SPEED") is ParamType.REAL32
    # REAL32 values are stored as float32, exactly as a PARAM_VALUE carries them
    assert params.get("MPC_LAND_SPEED") == float32(0.7) == pytest.approx(0.699999988)
    assert params.get("SIH_MASS") == 1.0
    assert params.get("SIH_T_MAX") == pytest.approx(5.0)


def test_that_mpc_thr_hover_is_the_airframes_hover_thrust(airframe, params):
    assert params.get("MPC_THR_HOVER") == pytest.approx(airframe.hover_thrust_normalized, abs=1e-7)


def test_that_items_are_indexed_alphabetically_and_stably(params):
    items = params.items()
    names = [e.name for e in items]
    assert names == sorted(names)
    assert [e.index for e in items] == list(range(len(params)))
    assert params.index_of("COM_OF_LOSS_T") == names.index("COM_OF_LOSS_T")
    assert params.name_at(params.index_of("MPC_Z_P")) == "MPC_Z_P"
    assert all(len(n) <= 16 for n in names)
    with pytest.raises(IndexError):
        params.name_at(len(params))


def test_that_set_checks_range_type_enum_and_read_only(params):
    assert params.set("COM_OF_LOSS_T", 0.5) == (True, 0.5)
    assert params.set("COM_OF_LOSS_T", -1.0) == (False, 0.5)
    assert params.set("COM_OF_LOSS_T", math.nan) == (False, 0.5)
    assert params.set("COM_OBL_RC_ACT", 4.0) == (True, 4)
    assert params.set("COM_OBL_RC_ACT", 2.5) == (False, 4)  # not an integer
    assert params.set("COM_OBL_RC_ACT", 8) == (False, 4)  # not in the enum
    assert params.set("SIH_MASS", 2.0) == (False, 1.0)  # the airframe is read-only
    ok, value = params.set("NO_SUCH_PARAM", 1.0)
    assert not ok and math.isnan(value)
    assert params.why_refused("SIH_MASS", 2.0) == "SIH_MASS is read-only"


def test_that_listeners_see_accepted_changes_only(params):
    seen = []
    params.subscribe(lambda name, value: seen.append((name, value)))
    params.set("MC_ROLL_P", 5.0)
    params.set("MC_ROLL_P", 5.0)  # unchanged: no call
    params.set("MC_ROLL_P", 99.0)  # out of range
    assert seen == [("MC_ROLL_P", 5.0)]
    assert px4_params_from_table(params).mc_roll_p == 5.0


def test_that_every_cascade_parameter_is_in_the_table(params):
    for name in cascade_param_names():
        assert name in params


def test_that_overrides_are_validated(airframe):
    table = vehicle_params(airframe, {"COM_OF_LOSS_T": 0.3, "GF_ACTION": 5})
    assert table.get("COM_OF_LOSS_T") == float32(0.3)
    with pytest.raises(ValueError, match="COM_OF_LOSS_T"):
        vehicle_params(airframe, {"COM_OF_LOSS_T": 100.0})
    with pytest.raises(ValueError, match="unknown"):
        vehicle_params(airframe, {"COM_OF_LOSS": 1.0})


def test_that_a_spec_rejects_a_name_mavlink_cannot_carry():
    with pytest.raises(ValueError, match="16"):
        ParamSpec("A_NAME_LONGER_THAN_16", ParamType.INT32, 0, 0, 1)


# ---------------------------------------------------------------------------------------
# Mode encoding
# ---------------------------------------------------------------------------------------


def test_that_modes_encode_as_px4_custom_modes():
    assert nav_custom_mode(NavState.AUTO_LOITER) == 0x3040000 == 50593792
    assert nav_custom_mode(NavState.OFFBOARD) == 0x60000 == 393216
    assert nav_custom_mode(NavState.AUTO_TAKEOFF) == 0x2040000
    assert nav_custom_mode(NavState.AUTO_RTL) == 0x5040000
    assert nav_custom_mode(NavState.AUTO_LAND) == 0x6040000
    assert custom_mode(MainMode.POSCTL) == 3 << 16
    assert split_custom_mode(0x6040000) == (4, 6)
    assert px4_mode_string(NavState.AUTO_LOITER) == "AUTO.LOITER"
    assert px4_mode_string(NavState.OFFBOARD) == "OFFBOARD"


def test_that_base_mode_matches_the_px4_capture():
    assert nav_base_mode(NavState.AUTO_LOITER, armed=False) == 29
    assert nav_base_mode(NavState.AUTO_LOITER, armed=True) == 157
    assert nav_base_mode(NavState.AUTO_TAKEOFF, armed=True) == 157
    assert nav_base_mode(NavState.OFFBOARD, armed=True) == 145
    assert nav_base_mode(NavState.OFFBOARD, armed=False) == 17


def test_that_do_set_mode_is_decoded_like_px4():
    assert desired_nav_state(CUSTOM, MainMode.AUTO, AutoSubMode.LOITER) is NavState.AUTO_LOITER
    assert desired_nav_state(CUSTOM, MainMode.AUTO, 0) is NavState.AUTO_MISSION
    assert desired_nav_state(CUSTOM, MainMode.OFFBOARD, 0) is NavState.OFFBOARD
    assert desired_nav_state(CUSTOM, MainMode.AUTO, AutoSubMode.READY) is None
    assert desired_nav_state(CUSTOM, 42, 0) is None
    base = ModeFlag.MANUAL_INPUT_ENABLED | ModeFlag.GUIDED_ENABLED
    assert desired_nav_state(int(base), 0, 0) is NavState.POSCTL


def test_that_px4_acks_do_set_mode_twice():
    refused = CommandOutcome(MavResult.TEMPORARILY_REJECTED, "x")
    assert px4_set_mode_acks(refused) == (MavResult.ACCEPTED, MavResult.TEMPORARILY_REJECTED)
    assert px4_set_mode_acks(CommandOutcome(MavResult.ACCEPTED)) == (MavResult.ACCEPTED,) * 2


# ---------------------------------------------------------------------------------------
# Commander: boot, arming
# ---------------------------------------------------------------------------------------


def test_that_boot_starts_uninit_in_auto_loiter_then_standby(params):
    c = Commander(params, origin_alt_m=489.4)
    c.update(ground(0.0))
    assert c.nav_state is NavState.AUTO_LOITER
    assert c.system_status() is MavState.UNINIT
    run(c, 0.0, 1.2, ground)
    assert c.system_status() is MavState.STANDBY
    assert not c.home.valid
    run(c, 1.2, PREARM_READY_S + 0.1, ground, dt=0.02)
    assert c.home.valid and c.home.alt_m == pytest.approx(489.4)


def test_that_arming_is_refused_until_prearm_checks_pass(params):
    c = Commander(params, origin_alt_m=489.4)
    run(c, 0.0, 0.5, ground)
    outcome = c.arm(ground(0.5))
    assert outcome.result is MavResult.TEMPORARILY_REJECTED
    assert outcome.text == ArmDenial.NOT_READY.value
    assert (2, ArmDenial.NOT_READY.value + "\t") in c.pop_statustexts()
    run(c, 0.5, 2.1, ground)
    assert c.arm(ground(2.1)).accepted
    assert c.armed and c.system_status() is MavState.ACTIVE
    assert c.base_mode == 157
    assert texts(c) == ["Armed by external command\t"]


@pytest.mark.parametrize(
    ("changes", "denial"),
    [
        ({"tilt_rad": math.radians(40.0)}, ArmDenial.TILTED),
        ({"height_above_ground_m": 3.0, "pos_ned_m": (0.0, 0.0, -3.0)}, ArmDenial.NOT_LANDED),
        ({"battery_remaining": 0.05}, ArmDenial.BATTERY),
    ],
)
def test_that_unsafe_arming_is_refused_with_a_reason(params, changes, denial):
    c = Commander(params, origin_alt_m=489.4)
    run(c, 0.0, 2.5, ground)
    outcome = c.arm(ground(2.5, **changes))
    assert outcome.result is MavResult.TEMPORARILY_REJECTED and outcome.text == denial.value
    assert outcome.text.startswith("Arming denied:")
    assert not c.armed


def test_that_force_arming_skips_the_checks(params):
    c = Commander(params, origin_alt_m=489.4)
    c.update(ground(0.2))
    assert c.arm(ground(0.2, tilt_rad=1.0), force=True).accepted
    assert c.armed


def test_that_arming_outside_the_geofence_is_refused(params):
    params.set("GF_MAX_HOR_DIST", 10.0)
    c = Commander(params, origin_alt_m=489.4)
    run(c, 0.0, 2.5, ground)
    far = ground(2.5, pos_ned_m=(20.0, 0.0, 0.0))
    assert c.arm(far).text == ArmDenial.GEOFENCE.value


def test_that_disarming_in_the_air_is_refused_unless_forced(params):
    c = airborne_commander(params)
    outcome = c.disarm(hovering(3.0))
    assert outcome.result is MavResult.TEMPORARILY_REJECTED
    assert texts(c) == ["Disarming denied: not landed\t"]
    assert c.disarm(hovering(3.0), force=True).accepted
    assert not c.armed


# ---------------------------------------------------------------------------------------
# Commander: modes and offboard
# ---------------------------------------------------------------------------------------


def test_that_offboard_is_refused_without_a_setpoint_stream(params):
    c = airborne_commander(params)
    outcome = c.set_mode(hovering(3.0), CUSTOM, MainMode.OFFBOARD, 0)
    assert outcome.result is MavResult.TEMPORARILY_REJECTED
    assert c.pop_statustexts() == [(2, "Switching to Offboard is currently not available\t")]
    assert c.nav_state is NavState.AUTO_LOITER


def test_that_offboard_is_accepted_within_com_of_loss_t_of_a_setpoint(params):
    c = airborne_commander(params)
    c.setpoint_received(3.0)
    assert c.set_mode(hovering(3.9), CUSTOM, MainMode.OFFBOARD, 0).accepted
    assert c.nav_state is NavState.OFFBOARD and c.base_mode == 145
    c.set_mode(hovering(3.95), CUSTOM, MainMode.AUTO, AutoSubMode.LOITER)
    assert c.set_mode(hovering(4.1), CUSTOM, MainMode.OFFBOARD, 0).result is (
        MavResult.TEMPORARILY_REJECTED
    )


def test_that_the_offboard_signal_is_valid_strictly_less_than_com_of_loss_t(params):
    # PX4's offboardCheck: valid while now < last setpoint + COM_OF_LOSS_T
    params.set("COM_OF_LOSS_T", 0.5)
    c = airborne_commander(params)
    c.setpoint_received(3.0)
    assert c.offboard_signal_ok(3.49) and not c.offboard_signal_ok(3.5)
    assert c.set_mode(hovering(3.5), CUSTOM, MainMode.OFFBOARD, 0).result is (
        MavResult.TEMPORARILY_REJECTED
    )
    assert c.set_mode(hovering(3.49), CUSTOM, MainMode.OFFBOARD, 0).accepted


def test_that_com_of_loss_t_0_never_validates_an_offboard_signal(params):
    params.set("COM_OF_LOSS_T", 0.0)
    c = airborne_commander(params)
    c.setpoint_received(3.0)  # in the same instant as the request: still not valid
    assert c.set_mode(hovering(3.0), CUSTOM, MainMode.OFFBOARD, 0).result is (
        MavResult.TEMPORARILY_REJECTED
    )
    assert texts(c) == ["Switching to Offboard is currently not available\t"]
    assert c.nav_state is NavState.AUTO_LOITER
    # Left in OFFBOARD on the ground (set while the timeout was 1 s): arming is refused.
    params.set("COM_OF_LOSS_T", 1.0)
    d = Commander(params, origin_alt_m=489.4)
    run(d, 0.0, 2.5, ground)
    d.setpoint_received(2.5)
    assert d.set_mode(ground(2.5), CUSTOM, MainMode.OFFBOARD, 0).accepted
    params.set("COM_OF_LOSS_T", 0.0)
    d.setpoint_received(2.52)
    outcome = d.arm(ground(2.52))
    assert outcome.result is MavResult.TEMPORARILY_REJECTED
    assert outcome.text == ArmDenial.MODE.value
    assert not d.armed


def test_that_stick_modes_need_manual_control_and_missions_a_mission(params):
    c = airborne_commander(params)
    stick_modes = (MainMode.MANUAL, MainMode.STABILIZED, MainMode.ACRO, MainMode.ALTCTL,
                   MainMode.POSCTL)  # fmt: skip
    for main, sub in (*((m, 0) for m in stick_modes), (MainMode.AUTO, 4)):
        assert c.set_mode(hovering(3.0), CUSTOM, main, sub).result is (
            MavResult.TEMPORARILY_REJECTED
        )
    c.pilot.receive(Sticks(3.0, 0.0, 0.0, 0.0, 0.0))
    for main in stick_modes:
        assert c.set_mode(hovering(3.2), CUSTOM, main, 0).accepted
    assert c.set_mode(hovering(3.6), CUSTOM, MainMode.POSCTL, 0).result is (
        MavResult.TEMPORARILY_REJECTED  # the input is older than COM_RC_LOSS_T (0.5 s)
    )


def test_that_takeoff_without_altitude_uses_mis_takeoff_alt(params):
    c = Commander(params, origin_alt_m=489.4)
    run(c, 0.0, 2.5, ground)
    assert c.takeoff(ground(2.5), math.nan).accepted
    assert c.nav_state is NavState.AUTO_TAKEOFF
    assert c.takeoff_target_ned_z_m == pytest.approx(-2.5)
    assert texts(c) == ["Using default takeoff altitude: 2.5 m\t"]
    assert c.takeoff(ground(2.6), 489.4 + 7.0).accepted
    assert c.takeoff_target_ned_z_m == pytest.approx(-7.0)


# ---------------------------------------------------------------------------------------
# Commander: failsafes
# ---------------------------------------------------------------------------------------


def offboard_commander(params: ParamTable) -> Commander:
    """Flying in OFFBOARD, last setpoint at 4.0 s."""
    c = airborne_commander(params, t_s=3.5)
    c.setpoint_received(3.5)
    assert c.set_mode(hovering(3.5), CUSTOM, MainMode.OFFBOARD, 0).accepted
    for k in range(25):
        c.setpoint_received(3.5 + 0.02 * k)
        c.update(hovering(3.5 + 0.02 * k))
    c.pop_statustexts()
    return c


def test_that_offboard_loss_holds_then_lands(params):
    c = offboard_commander(params)
    last = 3.5 + 0.02 * 24
    t = last
    while c.nav_state is NavState.OFFBOARD:
        t += 0.02
        c.update(hovering(t))
    assert t - last == pytest.approx(1.0, abs=0.03)
    assert c.nav_state is NavState.AUTO_LOITER
    assert c.system_status() is MavState.CRITICAL
    assert texts(c) == ["Failsafe activated\t"]
    hold_start = t
    while c.nav_state is NavState.AUTO_LOITER:
        t += 0.02
        c.update(hovering(t))
    assert t - hold_start == pytest.approx(params.get("COM_FAIL_ACT_T"), abs=0.03)
    assert c.nav_state is NavState.AUTO_LAND
    assert texts(c) == ["Landing at current position\t"]
    assert c.user_intended is NavState.OFFBOARD


def test_that_a_resumed_stream_clears_the_offboard_failsafe(params):
    c = offboard_commander(params)
    run(c, 4.0, 5.2, hovering)
    assert c.nav_state is NavState.AUTO_LOITER
    c.setpoint_received(5.2)
    c.update(hovering(5.22))
    assert c.nav_state is NavState.OFFBOARD and not c.failsafe_active


def test_that_a_commanded_mode_takes_over_from_the_failsafe(params):
    c = offboard_commander(params)
    run(c, 4.0, 5.2, hovering)
    assert c.land(hovering(5.2)).accepted
    assert c.nav_state is NavState.AUTO_LAND and not c.failsafe_active
    assert c.system_status() is MavState.ACTIVE


@pytest.mark.parametrize(
    ("action", "nav"),
    [(3, NavState.AUTO_RTL), (4, NavState.AUTO_LAND), (5, NavState.AUTO_LOITER)],
)
def test_that_com_obl_rc_act_selects_the_offboard_loss_action(params, action, nav):
    params.set("COM_OBL_RC_ACT", action)
    c = offboard_commander(params)
    run(c, 4.0, 5.2, hovering)
    assert c.nav_state is nav
    run(c, 5.2, 12.0, hovering)
    assert c.nav_state is nav  # no delayed landing for these


def test_that_offboard_loss_action_7_disarms(params):
    params.set("COM_OBL_RC_ACT", 7)
    c = offboard_commander(params)
    run(c, 4.0, 5.2, hovering)
    assert not c.armed
    assert "Disarmed by failsafe\t" in texts(c)


@pytest.mark.parametrize(
    ("gf_action", "nav"),
    [(2, NavState.AUTO_LOITER), (3, NavState.AUTO_RTL), (5, NavState.AUTO_LAND)],
)
def test_that_a_geofence_breach_triggers_gf_action(params, gf_action, nav):
    params.set("GF_MAX_HOR_DIST", 10.0)
    params.set("GF_ACTION", gf_action)
    c = airborne_commander(params)
    run(c, 3.0, 3.5, lambda t: hovering(t, pos_ned_m=(9.0, 0.0, -5.0)))
    assert c.nav_state is NavState.AUTO_LOITER and not c.failsafe_active
    c.update(hovering(3.5, pos_ned_m=(10.5, 0.0, -5.0)))
    assert c.nav_state is nav and c.failsafe_active
    said = texts(c)
    assert said[0] == "Geofence exceeded max horizontal distance by 0.5 m\t"
    assert "Failsafe activated\t" in said


def test_that_the_geofence_limits_altitude_too(params):
    params.set("GF_MAX_VER_DIST", 6.0)
    params.set("GF_ACTION", 1)  # warning only
    c = airborne_commander(params)
    c.update(hovering(3.1, z=-8.0))
    assert texts(c) == ["Geofence exceeded max vertical distance by 2.0 m\t"]
    assert not c.failsafe_active


# ---------------------------------------------------------------------------------------
# Land detector and auto-disarm
# ---------------------------------------------------------------------------------------


def test_that_hysteresis_waits_for_the_delay():
    h = Hysteresis(False, delay_to_true_s=0.3)
    assert not h.update(True, 0.0)
    assert not h.update(True, 0.2)
    assert h.update(True, 0.3)
    assert not h.update(False, 0.31)  # no delay back


def landing_input(t_s: float, thrust: float, vz: float = 0.0) -> LandDetectorInput:
    return LandDetectorInput(
        armed=True,
        vz_m_s=vz,
        vxy_m_s=0.0,
        thrust_norm=thrust,
        rates_xy_rad_s=0.0,
        specific_force_m_s2=9.81,
        height_above_ground_m=0.0,
        climb_rate_controlled=True,
        in_descend=True,
    )


def test_that_the_land_detector_passes_its_three_stages(params):
    det = LandDetector(params)
    det.update(0.0, landing_input(0.0, thrust=0.5, vz=0.3))  # flying: leaves landed at once
    assert not det.state.landed and not det.state.ground_contact
    t = 0.0
    stages = {}
    while not det.state.landed:
        t += 0.02
        state = det.update(t, landing_input(t, thrust=0.12))
        for name in ("ground_contact", "maybe_landed", "landed"):
            if getattr(state, name) and name not in stages:
                stages[name] = t
    third = params.get("LNDMC_TRIG_TIME") / 3.0
    assert stages["ground_contact"] == pytest.approx(third, abs=0.03)
    assert stages["maybe_landed"] == pytest.approx(2 * third, abs=0.05)
    assert stages["landed"] == pytest.approx(3 * third, abs=0.07)


def test_that_the_land_detector_needs_low_thrust_and_no_motion(params):
    det = LandDetector(params)
    for k in range(200):
        det.update(0.02 * k, landing_input(0.02 * k, thrust=0.49))
    assert not det.state.landed  # hover thrust on the ground: not landed
    for k in range(200, 400):
        det.update(0.02 * k, landing_input(0.02 * k, thrust=0.12, vz=0.5))
    assert not det.state.landed  # still moving down


def test_that_takeoff_and_landing_are_announced_and_auto_disarm_follows(params):
    c = Commander(params, origin_alt_m=489.4)
    run(c, 0.0, 2.5, ground)
    c.arm(ground(2.5))
    c.pop_statustexts()
    run(c, 2.5, 3.0, lambda t: hovering(t, z=-1.0, vel_ned_m_s=(0.0, 0.0, -1.0)))
    assert texts(c) == ["Takeoff detected\t"]
    assert c.landed_state() is LandedState.IN_AIR
    run(c, 3.0, 4.2, lambda t: ground(t, thrust_norm=0.12, in_descend=True))
    assert texts(c) == ["Landing detected\t"]
    landed_at = 4.2
    t = landed_at
    while c.armed:
        c.update(ground(t, thrust_norm=0.0))
        t += 0.02
    assert t - landed_at == pytest.approx(2.0 - 0.2, abs=0.05)  # landed at ~4.0 s
    assert texts(c) == ["Disarmed by landing\t"]


def test_that_a_vehicle_armed_but_never_flown_disarms_after_com_disarm_prflt(params):
    c = Commander(params, origin_alt_m=489.4)
    run(c, 0.0, 2.5, ground)
    c.arm(ground(2.5))
    run(c, 2.5, 12.4, ground)
    assert c.armed
    run(c, 12.4, 12.6, ground)
    assert not c.armed
    assert texts(c)[-1] == "Disarmed by auto preflight disarming\t"


# ---------------------------------------------------------------------------------------
# Battery and truth log
# ---------------------------------------------------------------------------------------


def test_that_the_battery_starts_full_at_16_2_v_and_drains_with_thrust():
    battery = Battery(BatterySpec(min_soc=0.0), vehicle_mass_kg=1.0)
    assert battery.state.voltage_v == pytest.approx(16.2, abs=0.02)
    assert battery.state.remaining_pct == 100
    for _ in range(600):
        battery.step(thrust_n=9.81, dt_s=1.0)  # ten minutes of hover
    state = battery.state
    # 180 W at ~15 V for 600 s: about 2 Ah of 5 Ah
    assert 0.5 < state.remaining < 0.7
    assert state.current_a == pytest.approx(0.5 + 180.0 / 15.3, rel=0.05)
    assert state.charge_state is ChargeState.OK


def test_that_the_simulated_battery_never_drains_below_min_soc():
    battery = Battery(BatterySpec(min_soc=0.5, capacity_mah=100.0), vehicle_mass_kg=1.0)
    for _ in range(1000):
        battery.step(thrust_n=20.0, dt_s=1.0)
    assert battery.state.remaining == pytest.approx(0.5)


def test_that_the_truth_log_round_trips(tmp_path):
    path = tmp_path / "truth.csv"
    with TruthLogWriter(path, rotor_count=4) as log:
        for k in range(3):
            log.write(
                t_s=0.01 * k,
                pos_ned_m=(1.0, 2.0, -3.0 - k),
                vel_ned_m_s=(0.1, 0.2, 0.3),
                q_wxyz=(1.0, 0.0, 0.0, 0.0),
                rates_frd_rad_s=(0.0, 0.0, 0.01),
                wind_accel_ned_m_s2=(0.5, 0.0, 0.0),
                rotor_speeds_rad_s=(700.0, 700.0, 700.0, 700.0 + k),
                armed=True,
                nav_state=NavState.OFFBOARD,
                custom_main=6,
                custom_sub=0,
                landed_state=LandedState.IN_AIR,
            )
    data = read_truth_log(path)
    header = path.read_text().splitlines()[0].split(",")
    assert tuple(header) == truth_log_columns(4)
    assert_allclose(data["t_s"], [0.0, 0.01, 0.02])
    assert data["pos_ned_m"].shape == (3, 3)
    assert_allclose(data["pos_ned_m"][:, 2], [-3.0, -4.0, -5.0])
    assert_allclose(data["rotor_speeds_rad_s"][:, 3], [700.0, 701.0, 702.0])
    assert_allclose(data["nav_state"], 14)
    assert_allclose(data["q_wxyz"][0], [1.0, 0.0, 0.0, 0.0])


def test_that_a_truth_log_cut_mid_row_is_still_readable(tmp_path):
    path = tmp_path / "truth.csv"
    log = TruthLogWriter(path, rotor_count=4)
    for k in range(5):
        log.write(
            0.01 * k, (0, 0, 0), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0, 0),
            False, 4, 4, 3, 1,
        )  # fmt: skip
    log.flush()
    text = path.read_text()
    path.write_text(text + "0.05,1.5,2")  # a killed writer's half row
    data = read_truth_log(path)
    assert len(data["t_s"]) == 5
    assert np.all(np.isfinite(data["pos_ned_m"]))
