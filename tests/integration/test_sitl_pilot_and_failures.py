"""Pilot input and failure injection over loopback UDP with pymavlink, against an
in-process SITL server stepped by the test (deterministic, simulated time only):
MANUAL_CONTROL flying POSCTL, ALTCTL, STABILIZED and ACRO, the manual control loss
failsafe, and MAV_CMD_INJECT_FAILURE's answers and effects."""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as ml

from sitl_plant.modes import MainMode, custom_mode
from tests.helpers.sitl_client import Client, stepped_sitl

pytestmark = pytest.mark.integration

FAILURES = {"SYS_FAILURE_EN": 1}
MPC_LAND_ALT1_M = 10.0


@pytest.fixture
def client() -> Iterator[Client]:
    with stepped_sitl() as c:
        yield c


def command(c: Client, cmd: int, *params: float) -> int:
    p = (list(params) + [0.0] * 7)[:7]
    c.send(ml.MAVLink_command_long_message(1, 1, cmd, 0, *p))
    return int(c.take("COMMAND_ACK")[-1].result)


def fly(c: Client, seconds: float, x: int = 0, y: int = 0, z: int = 500, r: int = 0) -> None:
    """MANUAL_CONTROL at 50 Hz (x pitch, y roll, r yaw -1000..1000, z throttle 0..1000)."""
    for _ in range(round(seconds / 0.02)):
        c.send(ml.MAVLink_manual_control_message(1, x, y, z, r, 0))
        c.ticks(0.02)


def mode(c: Client, main: MainMode) -> int:
    return command(c, ml.MAV_CMD_DO_SET_MODE, 1, int(main), 0)


def heartbeat_mode(c: Client) -> int:
    c.ticks(1.0)
    return int(c.take("HEARTBEAT")[-1].custom_mode)


def test_that_stick_modes_are_refused_without_manual_control(client):
    c = client
    for main in (MainMode.POSCTL, MainMode.ALTCTL, MainMode.STABILIZED):
        assert mode(c, main) == ml.MAV_RESULT_TEMPORARILY_REJECTED
    fly(c, 0.1, z=0)
    assert mode(c, MainMode.STABILIZED) == ml.MAV_RESULT_ACCEPTED


def test_that_arming_in_posctl_needs_the_throttle_not_above_centre(client):
    c = client
    fly(c, 0.1)
    assert mode(c, MainMode.POSCTL) == ml.MAV_RESULT_ACCEPTED
    fly(c, 0.1, z=700)
    assert command(c, ml.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ml.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("throttle above center" in t.text for t in c.take("STATUSTEXT"))
    fly(c, 0.1, z=500)
    assert command(c, ml.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ml.MAV_RESULT_ACCEPTED


def test_that_arming_in_stabilized_needs_the_throttle_low(client):
    c = client
    fly(c, 0.1)
    assert mode(c, MainMode.STABILIZED) == ml.MAV_RESULT_ACCEPTED
    assert command(c, ml.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ml.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("high throttle" in t.text for t in c.take("STATUSTEXT"))
    fly(c, 0.1, z=0)
    assert command(c, ml.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ml.MAV_RESULT_ACCEPTED


def state(c: Client) -> Any:
    c.ticks(0.02)
    return c.take("ODOMETRY")[-1]


def take_off_in(c: Client, main: MainMode, climb_z: int = 1000, seconds: float = 8.0) -> Any:
    fly(c, 0.1, z=0 if main in (MainMode.STABILIZED, MainMode.ACRO) else 500)
    assert mode(c, main) == ml.MAV_RESULT_ACCEPTED
    assert command(c, ml.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ml.MAV_RESULT_ACCEPTED
    fly(c, seconds, z=climb_z)
    return state(c)


def land_and_disarm(c: Client, seconds: float = 25.0) -> bool:
    for _ in range(round(seconds)):
        fly(c, 1.0, z=0)
        c.take("STATUSTEXT")
        if not c.take("HEARTBEAT")[-1].base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED:
            return True
    return False


def test_that_posctl_sticks_are_velocities_and_centred_sticks_hold(client):
    c = client
    climbing = take_off_in(c, MainMode.POSCTL)
    assert climbing.vz < -1.0  # full throttle: climbing (MPC_TKO_SPEED 1.5 m/s near ground)
    fly(c, 3.0)
    hold = state(c)
    assert abs(hold.vz) < 0.2 and hold.z < -4.0
    fly(c, 12.0, x=1000)  # full forward: MPC_VEL_MANUAL (10 m/s) in the heading frame
    fast = state(c)
    target = c.take("POSITION_TARGET_LOCAL_NED")[-1]
    assert target.vx == pytest.approx(10.0, abs=0.05) and abs(target.vy) < 0.05
    # the airframe's drag is left to the velocity integrator, as on PX4: 90 % after 12 s
    assert 8.5 < fast.vx < 10.0 and abs(fast.vy) < 0.3
    fly(c, 10.0)  # released: brakes (PX4's brake boost), then holds the point it locked
    stop = state(c)
    assert math.hypot(stop.vx, stop.vy) < 0.5 and stop.z == pytest.approx(hold.z, abs=0.5)
    fly(c, 2.0, r=1000)  # full yaw right: up to MPC_MAN_Y_MAX 150 deg/s
    assert state(c).yawspeed == pytest.approx(math.radians(150.0), rel=0.1)
    assert land_and_disarm(c)


def test_that_altctl_throttle_is_a_climb_rate_and_the_stick_a_tilt(client):
    c = client
    take_off_in(c, MainMode.ALTCTL)
    while state(c).z > -MPC_LAND_ALT1_M:
        fly(c, 0.5, z=1000)
    fly(c, 1.0, z=1000)  # above MPC_LAND_ALT1 (10 m): the full MPC_Z_VEL_MAX_UP
    assert state(c).vz == pytest.approx(-3.0, abs=0.2)
    fly(c, 3.0)
    level = state(c)
    assert abs(level.vz) < 0.2
    fly(c, 2.0, y=1000)  # full right: tilt MPC_MAN_TILT_MAX 35 deg -> east acceleration
    rolled = state(c)
    assert rolled.vy > 5.0 and abs(rolled.z - level.z) < 1.0
    assert land_and_disarm(c, 40.0)


def test_that_stabilized_sticks_are_attitude_and_throttle_is_thrust(client):
    c = client
    climbing = take_off_in(c, MainMode.STABILIZED, climb_z=700, seconds=3.0)
    assert climbing.vz < -0.5
    fly(c, 1.0, x=1000, z=550)
    c.take("ATTITUDE")
    fly(c, 0.1, x=1000, z=550)
    att = c.take("ATTITUDE")[-1]
    assert att.pitch == pytest.approx(-math.radians(35.0), abs=math.radians(3.0))
    fly(c, 0.6, z=550)  # centred: level again
    assert land_and_disarm(c)


def test_that_acro_sticks_are_body_rates(client):
    c = client
    take_off_in(c, MainMode.ACRO, climb_z=750, seconds=2.0)
    fly(c, 0.3, y=300, z=600)
    assert state(c).rollspeed == pytest.approx(math.radians(30.0), rel=0.15)  # 0.3 x 100 deg/s


def test_that_losing_manual_control_holds_then_returns(client):
    c = client
    take_off_in(c, MainMode.POSCTL)
    fly(c, 3.0)
    last_input_t = c.server.vehicle.t_s
    c.take("STATUSTEXT")
    texts: list[tuple[float, str]] = []
    for _ in range(800):
        c.ticks(0.01)
        texts += [(c.server.vehicle.t_s, t.text) for t in c.take("STATUSTEXT")]
    first_t, first = texts[0]
    assert first == "Failsafe activated: entering Hold for 5 seconds\t"
    # COM_RC_LOSS_T 0.5 s, seen by the next 50 Hz commander tick
    assert 0.5 < first_t - last_input_t <= 0.52 + 1e-9
    rtl = [t for t, text in texts if text.startswith("RTL: start return")]
    assert rtl and rtl[0] - first_t == pytest.approx(5.0, abs=0.03)  # COM_FAIL_ACT_T
    assert heartbeat_mode(c) == custom_mode(4, 5)  # AUTO.RTL


def test_that_failure_injection_is_denied_unless_sys_failure_en(client):
    assert command(client, ml.MAV_CMD_INJECT_FAILURE, 101, 1, 1) == ml.MAV_RESULT_DENIED


def hover(c: Client) -> None:
    assert command(c, ml.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ml.MAV_RESULT_ACCEPTED
    assert command(c, ml.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 6), 489.4 + 5.0) == 0
    c.ticks(10.0)
    c.take("STATUSTEXT")


@pytest.mark.parametrize(
    ("unit", "ftype", "result"),
    [(101, 1, 0), (101, 2, 0), (101, 3, 3), (4, 1, 0), (4, 0, 0), (4, 2, 3), (1, 1, 3), (8, 1, 3)],
)
def test_that_inject_failure_answers_as_px4_sitl_on_the_true_state(unit, ftype, result):
    with stepped_sitl(params=FAILURES) as c:
        assert command(c, ml.MAV_CMD_INJECT_FAILURE, unit, ftype, 1) == result


def test_that_a_stopped_motor_brings_the_vehicle_down_and_the_failure_detector_warns():
    with stepped_sitl(params=FAILURES) as c:
        hover(c)
        assert command(c, ml.MAV_CMD_INJECT_FAILURE, 101, 1, 1) == ml.MAV_RESULT_ACCEPTED
        c.ticks(3.0)
        texts = [t.text for t in c.take("STATUSTEXT")]
        assert "Critical failure detected (attitude)\t" in texts
        assert state(c).z > -0.3  # on the ground


def test_that_gps_off_loses_the_position_after_ekf2_noaid_tout_and_lands():
    with stepped_sitl(params=FAILURES) as c:
        hover(c)
        assert command(c, ml.MAV_CMD_INJECT_FAILURE, 4, 1, 0) == ml.MAV_RESULT_ACCEPTED
        c.ticks(4.9)
        assert math.isfinite(c.take("ODOMETRY")[-1].x) and c.take("LOCAL_POSITION_NED")
        c.ticks(0.2)
        assert math.isnan(c.take("ODOMETRY")[-1].x)
        c.take("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT")
        c.ticks(1.0)
        assert not c.take("LOCAL_POSITION_NED") and not c.take("GLOBAL_POSITION_INT")
        assert heartbeat_mode(c) == custom_mode(4, 6)  # AUTO.LAND
