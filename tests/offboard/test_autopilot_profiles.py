"""The autopilot profile table, the choice from the heartbeat, what a profile refuses
before anything flies, and the link's parameter and telemetry requests against a
scripted ArduCopter-like vehicle (``tests/helpers/ardupilot_vehicle.py``)."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Iterator
from types import SimpleNamespace

import pytest

from mission.airframes import controller_model, load_airframe
from offboard import autopilot, connect
from offboard.autopilot import ARDUPILOT, PROFILES, PX4, profile_for, profile_named
from offboard.link import MavLink
from offboard.process import ExitCode, MissionAbort, OffboardConfig, OffboardProcess
from offboard.telemetry import StateEstimator
from tests.helpers.ardupilot_vehicle import ArduCopterLike

# -- the table ---------------------------------------------------------------------------


def test_that_the_px4_profile_holds_the_constants_the_sequence_used_before_profiles():
    assert PX4.fly_mode == 6 << 16  # OFFBOARD
    assert PX4.hold_mode == 4 << 16 | 3 << 24  # AUTO.LOITER
    assert PX4.takeoff_done_mode == PX4.hold_mode
    assert PX4.land_mode is None  # MAV_CMD_NAV_LAND
    assert PX4.set_mode_params(PX4.fly_mode) == (1, 6, 0)
    assert PX4.set_mode_params(PX4.hold_mode) == (1, 4, 3)
    assert PX4.custom_mode_mask == 0xFFFF0000
    assert PX4.setpoints_before_switch and PX4.request_odometry and PX4.lockstep
    assert PX4.thrust_option is None and PX4.hover_thrust_param == "MPC_THR_HOVER"
    assert PX4.arm_window_s == 0.0 and PX4.link_loss_mode is None
    assert set(PX4.setpoint_modes) == {"attitude", "rates"}  # torque: the bundled SITL, asked


def test_that_the_ardupilot_profile_has_arducopters_mode_numbers_and_checks():
    assert (ARDUPILOT.fly_mode, ARDUPILOT.hold_mode, ARDUPILOT.land_mode) == (
        4,
        17,
        9,
    )  # GUIDED, BRAKE, LAND
    assert autopilot.COPTER_LOITER == 5
    assert ARDUPILOT.takeoff == "guided" and ARDUPILOT.takeoff_done_mode == 4
    assert ARDUPILOT.set_mode_params(4) == (1, 4, 0)  # the mode number in param 2
    assert ARDUPILOT.custom_mode_mask == 0xFFFFFFFF
    assert not ARDUPILOT.setpoints_before_switch  # GUIDED would fly them instead of the takeoff
    assert not ARDUPILOT.request_odometry and not ARDUPILOT.lockstep
    assert ARDUPILOT.thrust_option == ("GUID_OPTIONS", 8)  # bit 3
    assert ARDUPILOT.hover_thrust_param == "MOT_THST_HOVER"
    assert ARDUPILOT.arm_window_s >= 40.0  # measured: refused for 31-37 s after start
    assert ARDUPILOT.link_loss_mode == 9
    assert "torque" not in ARDUPILOT.setpoint_modes


def test_that_profiles_are_frozen_and_named_as_the_cli_takes_them():
    with pytest.raises(dataclasses.FrozenInstanceError):
        ARDUPILOT.fly_mode = 5  # type: ignore[misc]
    assert PROFILES == {"px4": PX4, "ardupilot": ARDUPILOT}
    assert autopilot.AUTOPILOT_CHOICES == ("auto", "px4", "ardupilot")
    assert profile_named("auto") is None
    assert profile_named("ardupilot") is ARDUPILOT
    with pytest.raises(ValueError, match="autopilot 'inav'"):
        profile_named("inav")


@pytest.mark.parametrize(
    ("heartbeat_autopilot", "expected"), [(3, "ardupilot"), (12, "px4"), (0, "px4"), (4, "px4")]
)
def test_that_the_profile_follows_heartbeat_autopilot(heartbeat_autopilot, expected):
    assert profile_for(heartbeat_autopilot).name == expected


# -- the choice in the process -----------------------------------------------------------


def _process(
    *, lockstep: bool = False, setpoint_mode: str = "attitude", given=None, actuator_setpoints=False
) -> tuple[OffboardProcess, list[str]]:
    said: list[str] = []
    cfg = OffboardConfig(setpoint_mode=setpoint_mode, rate_hz=50.0, duration_s=1.0,  # type: ignore[arg-type]
                         takeoff_altitude_m=1.5, lead_s=0.02, lockstep=lockstep,
                         actuator_setpoints=actuator_setpoints)  # fmt: skip
    model = controller_model(load_airframe("sih-quadx"))
    link = SimpleNamespace(attitude_body_rates=None)  # what the profile sets on it
    process = OffboardProcess(link, model, cfg, lambda s: None, say=said.append, autopilot=given)  # type: ignore[arg-type]
    return process, said


def test_that_an_ardupilot_heartbeat_selects_the_ardupilot_profile():
    process, said = _process()
    assert process.profile is PX4  # until a heartbeat
    connect.choose_profile(process, 3)
    assert process.profile is ARDUPILOT
    assert said == ["autopilot profile: ardupilot (fly in GUIDED, hold in BRAKE)"]


def test_that_a_named_profile_wins_over_the_heartbeat():
    process, _ = _process(given=PX4)
    connect.choose_profile(process, 3)
    assert process.profile is PX4


def test_that_ardupilot_refuses_torque_setpoints_before_anything_flies():
    process, _ = _process(setpoint_mode="torque")
    with pytest.raises(MissionAbort) as abort:
        connect.choose_profile(process, 3)
    assert abort.value.code is ExitCode.BAD_INPUT
    assert (
        "GUIDED takes no actuator setpoints (SET_ACTUATOR_CONTROL_TARGET): use --setpoint-mode "
        "attitude or rates" in str(abort.value)
    )


def test_that_px4_refuses_torque_setpoints_before_take_off_unless_the_vehicle_takes_them():
    """PX4 1.14+ has no SET_ACTUATOR_CONTROL_TARGET handler: the one line says so and how to
    fly (exit 2, BAD_INPUT) when the heartbeat shows PX4; the bundled SITL run with
    --accept-actuator-setpoints takes them (--actuator-setpoints)."""
    process, _ = _process(setpoint_mode="torque")
    with pytest.raises(MissionAbort) as abort:
        connect.choose_profile(process, 12)  # MAV_AUTOPILOT_PX4
    assert abort.value.code is ExitCode.BAD_INPUT
    text = str(abort.value)
    assert text.startswith("PX4 1.14 and later take no actuator setpoints")
    assert "use --setpoint-mode attitude or rates" in text and "--actuator-setpoints" in text
    asked, said = _process(setpoint_mode="torque", actuator_setpoints=True)
    connect.choose_profile(asked, 12)
    assert asked.profile is PX4 and said[-1].startswith("autopilot profile: px4")


def test_that_lockstep_becomes_real_time_on_ardupilot_and_stays_on_px4():
    # flmpc identify flies lockstep; on ArduPilot that would answer every sample with a
    # hold setpoint during the takeoff
    process, said = _process(lockstep=True)
    connect.choose_profile(process, 3)
    assert process.cfg.lockstep is False
    assert (
        said[-1]
        == "ardupilot does not run lockstep with flmpc (that is the bundled SITL): flying in real time"
    )
    process, said = _process(lockstep=True)
    connect.choose_profile(process, 12)
    assert process.cfg.lockstep is True and len(said) == 1


# -- the link against the scripted vehicle -----------------------------------------------


@pytest.fixture
def linked(request) -> Iterator[tuple[MavLink, ArduCopterLike]]:
    options = getattr(request, "param", {})
    link = MavLink("udpin://127.0.0.1:0", StateEstimator())
    port = link.local_port
    vehicle = ArduCopterLike(port, heartbeat_s=0.1, **options).start()
    deadline = time.monotonic() + 30.0  # hang guards here: the loops end on the event
    while not link.target_system and time.monotonic() < deadline:
        link.poll(0.05)
    assert link.target_system == 1 and link.vehicle is not None and link.vehicle.autopilot == 3
    yield link, vehicle
    link.close()
    vehicle.stop()


@pytest.mark.parametrize("linked", [{"guid_options": 1, "hover_thrust": 0.37}], indirect=True)
@pytest.mark.integration  # over loopback UDP
def test_that_parameters_are_read_and_set_with_their_values_read_back(linked):
    link, vehicle = linked
    assert link.read_param("GUID_OPTIONS") == 1.0
    assert link.read_param("MOT_THST_HOVER") == pytest.approx(0.37, abs=1e-6)
    assert link.set_param("GUID_OPTIONS", 9.0, 6) == 9.0
    assert link.read_param("GUID_OPTIONS") == 9.0
    assert vehicle.param_sets == [("GUID_OPTIONS", 9.0)]
    t0 = time.monotonic()
    assert (
        link.read_param("NO_SUCH_PARAM", timeout_s=0.2, retries=2) is None
    )  # ArduPilot stays silent
    assert time.monotonic() - t0 > 0.35  # asked three times (0.2 s each), not once


@pytest.mark.parametrize(("linked", "expected"), [({"quaternion": True}, "local_position+attitude_quaternion"),
                                                 ({"quaternion": False}, "local_position+attitude")],
                         indirect=["linked"])  # fmt: skip
@pytest.mark.integration  # over loopback UDP
def test_that_the_state_pair_is_asked_without_odometry_and_falls_back_to_euler_attitude(
    linked, expected
):
    link, vehicle = linked
    assert link.request_telemetry(50.0, odometry=False) == expected
    requested = [int(params[0]) for command, params in vehicle.commands if command == 511]
    assert 331 not in requested  # no ODOMETRY request
    assert vehicle.intervals_us[32] == 20_000  # LOCAL_POSITION_NED at 50 Hz
    deadline = time.monotonic() + 30.0
    while link.estimator.state is None and time.monotonic() < deadline:
        link.poll(0.05)
    state = link.estimator.state
    assert state is not None
    # the vehicle's yaw 0.3 rad (NED, FRD) is 90 deg - 0.3 rad in ENU
    w, _, _, z = state.q_wxyz
    assert 2.0 * math.atan2(z, w) == pytest.approx(math.pi / 2 - 0.3, abs=1e-3)


def test_that_the_first_position_is_waited_for_longer_than_arducopters_ekf_takes():
    # measured: no LOCAL_POSITION_NED for 41.5-42 s after a SITL's first client
    assert ARDUPILOT.position_wait_s >= 60.0 and "EKF" in ARDUPILOT.position_hint
    assert PX4.position_wait_s == 10.0  # as before profiles had one


def test_that_the_profiles_name_the_modes_an_end_of_flight_shows():
    assert [ARDUPILOT.mode_name(m) for m in (4, 17, 9, None)] == [
        "GUIDED",
        "BRAKE",
        "LAND",
        "unknown mode",
    ]
    assert PX4.mode_name(4 << 16 | 6 << 24) == "AUTO.LAND" and PX4.mode_name(7) == "custom mode 7"
    assert ARDUPILOT.angle_boost_param == "ATC_ANGLE_BOOST" and PX4.angle_boost_param is None
    assert (
        ARDUPILOT.hover_learn_param == "MOT_HOVER_LEARN" and 0.39 in ARDUPILOT.hover_param_defaults
    )
