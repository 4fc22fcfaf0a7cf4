"""The offboard process on the scripted ArduCopter doing what the measured SITL does
(``tests/data/ardupilot-sitl/README.md``): no position until its EKF uses GPS, a takeoff
still climbing near its height, disarm refused in flight, the angle boost, the hover
thrust learned only in its own level hover, the GCS failsafe. In process
(``run_offboard``), in real time on a short flight; nothing here bounds the wall clock."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import offboard.connect
from mission.airframes import controller_model, load_airframe
from mission.config import load_mission
from mission.offboard_run import run_offboard
from offboard.process import ExitCode
from offboard.rotations import rotmat_from_euler_zyx, rotmat_to_quat
from tests.helpers.ardupilot_vehicle import (
    BRAKE,
    GUIDED,
    LAND,
    ArduCopterLike,
    Setpoint,
    _euler_from_quat,
    ml,
)
from tests.helpers.fixed_pilot import FixedAttitudePilot
from tests.helpers.ports import free_udp_ports

TAKEOFF_M = 1.5
HOVER = controller_model(load_airframe("ardupilot-quad")).hover_thrust_normalized
TRUE_HOVER = 0.364  # the measured SITL's learned MOT_THST_HOVER


def _mission(tmp: Path, port: int, duration_s: float = 2.0, guard_m: float = 5.0):
    tmp.mkdir(parents=True, exist_ok=True)
    path = tmp / "mission.yaml"
    path.write_text(f"""name: ardupilot-as-measured
airframe: ardupilot-quad
duration_s: {duration_s}
connect: udpin://127.0.0.1:{port}
start: {{takeoff_altitude_m: {TAKEOFF_M}}}
safety: {{max_tracking_error_m: {guard_m}}}
trajectory: {{kind: waypoint, target_m: [0.0, 0.0, 0.0]}}
""")
    return load_mission(path)


def _fly(tmp: Path, *, pilot=None, duration_s: float = 2.0, guard_m: float = 5.0,
         position_timeout_s: float | None = None, land_at_end: bool = False, **vehicle):  # fmt: skip
    """One flight against the scripted vehicle (guid_options 8 unless given); returns
    (exit code, summary, the lines said, the vehicle, the process). It ends holding in
    BRAKE (``--no-land``) unless ``land_at_end``: a flight that fails lands anyway."""
    (port,) = free_udp_ports(1)
    mission = _mission(tmp, port, duration_s, guard_m)
    vehicle.setdefault("guid_options", 8)
    vehicle.setdefault("hover_thrust", TRUE_HOVER)
    v = ArduCopterLike(port, heartbeat_s=0.25, **vehicle).start()
    said: list[str] = []
    try:
        code, summary, process = run_offboard(mission, mission.connect, tmp / "run", say=said.append,
                                              lockstep=False, pilot_factory=pilot,
                                              position_timeout_s=position_timeout_s, land_at_end=land_at_end)  # fmt: skip
    finally:
        v.stop()
    return code, summary, said, v, process


def _lines(said: list[str], needle: str) -> list[str]:
    return [line for line in said if needle in line]


def test_that_a_cold_start_waits_for_the_ekf_says_so_and_flies(tmp_path, monkeypatch):
    monkeypatch.setattr(offboard.connect, "POSITION_PROGRESS_S", 1.0)
    code, summary, said, v, _ = _fly(tmp_path, ekf_gps_s=2.5, land_at_end=True)  # 42 s on the SITL
    assert code is ExitCode.OK, said
    waiting = _lines(said, "waiting for a position from the vehicle")
    assert waiting and "of up to 90 s" in waiting[0] and "EKF uses GPS" in waiting[0]
    armed_t = next(t for t, e in v.events if e == "armed")
    assert armed_t >= 2.5  # refused before ("Need Position Estimate"), accepted after
    assert summary["timing"]["offboard_t0_s"] > armed_t
    assert [e for _, e in v.events][-1] == "disarmed"


def test_that_the_takeoff_is_handed_over_settled_without_overshoot(tmp_path):
    code, summary, said, v, process = _fly(tmp_path)
    assert code is ExitCode.OK, said
    assert v.max_height_m - TAKEOFF_M < 0.05  # 0.31-0.40 m handed over climbing at ~1 m/s
    t0 = summary["timing"]["offboard_t0_s"]
    start = process.log.series()["vel_m_s"][0]
    assert np.linalg.norm(start) < 0.1 and t0 > 0.0


def test_that_a_guard_trip_near_the_ground_lands_and_disarms_and_says_so(tmp_path):
    # thrust well under hover: the vehicle sinks from 1.5 m, the guard trips at 1.3 m from
    # the start, 0.2 m above the ground, where ArduCopter refuses a disarm
    code, _, said, v, _ = _fly(tmp_path, guard_m=1.3, duration_s=10.0,
                               pilot=lambda f: FixedAttitudePilot(f.state, 0.0, 0.7 * TRUE_HOVER, HOVER))  # fmt: skip
    assert code is ExitCode.FLIGHT_FAILED
    assert _lines(said, "tracking error")
    (end,) = _lines(said, "end of offboard at")
    height = float(end.split("end of offboard at ")[1].split(" m")[0])
    assert height < 0.3
    assert "asked for LAND (MAV_RESULT_ACCEPTED)" in end and "landed and disarmed" in end
    assert v.modes_requested[-1] == LAND and BRAKE not in v.modes_requested
    assert [e for _, e in v.events][-1] == "disarmed" and v.height_m() == 0.0
    assert not any(c == 400 and p[0] == 0.0 for c, p in v.commands)  # no DISARM it would refuse


def test_that_a_guard_trip_at_height_brakes_lands_and_disarms_and_says_so(tmp_path):
    code, _, said, v, _ = _fly(tmp_path, guard_m=0.5, duration_s=10.0,
                               pilot=lambda f: FixedAttitudePilot(f.state, math.radians(15.0), TRUE_HOVER, HOVER))  # fmt: skip
    assert code is ExitCode.FLIGHT_FAILED
    (end,) = _lines(said, "end of offboard at")
    assert float(end.split("end of offboard at ")[1].split(" m")[0]) > 1.0
    assert "asked for BRAKE (MAV_RESULT_ACCEPTED), then LAND (MAV_RESULT_ACCEPTED)" in end
    assert "the vehicle (BRAKE, LAND) landed and disarmed" in end
    assert v.modes_requested == [GUIDED, BRAKE, LAND]
    assert [e for _, e in v.events][-1] == "disarmed" and v.height_m() == 0.0


@pytest.mark.parametrize("boost", [1, 0])
def test_that_the_thrust_sent_undoes_the_angle_boost_when_it_is_on(tmp_path, boost):
    roll, thrust = math.radians(20.0), 0.4
    code, summary, said, v, _ = _fly(tmp_path, angle_boost=boost, duration_s=0.5,
                               pilot=lambda f: FixedAttitudePilot(f.state, roll, thrust, HOVER))  # fmt: skip
    assert code is ExitCode.OK, said
    assert _lines(said, f"ATC_ANGLE_BOOST = {boost}")
    assert summary["angle_boost_compensated"] is bool(boost)
    expected = thrust * (math.cos(roll) if boost else 1.0)
    assert v.setpoints and all(sp.thrust == pytest.approx(expected, abs=1e-6) for sp in v.setpoints)


def test_that_the_default_mot_thst_hover_is_not_taken_and_the_estimate_starts_from_the_file(
    tmp_path,
):
    code, summary, said, _, _ = _fly(tmp_path, mot_thst_hover=0.390)
    assert code is ExitCode.OK, said
    (line,) = _lines(said, "MOT_THST_HOVER 0.390 is ArduCopter's default")
    assert "not taken" in line and f"{HOVER:.3f}" in line
    assert not _lines(said, "warning: MOT_THST_HOVER")
    hover = summary["hover_thrust"]
    assert hover["start"] == pytest.approx(HOVER) and hover["vehicle_trusted"] is False
    assert hover["vehicle_reads"] == [pytest.approx(0.390, abs=1e-6)]


def test_that_a_mot_thst_hover_still_moving_is_not_taken_and_a_learned_one_is(tmp_path):
    # 10 s time constant: from 0.380 towards 0.364, 0.0016 in a second of its own hover
    _, summary, said, _, _ = _fly(tmp_path / "moving", mot_thst_hover=0.380)
    assert _lines(said, "MOT_THST_HOVER still being learned (0.380, then 0.37")
    assert summary["hover_thrust"]["vehicle_trusted"] is False
    _, summary, said, _, _ = _fly(tmp_path / "learned", mot_thst_hover=TRUE_HOVER)
    hover = summary["hover_thrust"]
    assert hover["vehicle_trusted"] is True and len(hover["vehicle_reads"]) == 2
    assert hover["start"] == pytest.approx(TRUE_HOVER, abs=1e-4)


def test_that_without_a_gcs_failsafe_for_flmpc_a_warning_names_the_parameters(tmp_path):
    _, summary, said, _, _ = _fly(tmp_path / "off", duration_s=0.5)
    (line,) = _lines(said, "warning: FS_GCS_ENABLE is 0")
    assert summary["companion_failsafe"] is False
    assert "set FS_GCS_ENABLE 5 (Land) and MAV_GCS_SYSID 245" in line
    _, _, said, _, _ = _fly(tmp_path / "other", duration_s=0.5, fs_gcs_enable=5)
    assert _lines(
        said, "warning: MAV_GCS_SYSID is 255: the failsafe watches system 255, not flmpc's 245"
    )
    _, summary, said, _, _ = _fly(tmp_path / "on", duration_s=0.5, fs_gcs_enable=5, gcs_sysid=245)
    assert _lines(said, "FS_GCS_ENABLE 5: the vehicle's GCS failsafe lands it")
    assert not _lines(said, "warning: FS_GCS")
    assert summary["companion_failsafe"] is True


def _hovering(**options) -> ArduCopterLike:
    """The scripted vehicle armed in GUIDED's own hold at 2 m, stepped by hand (its
    thread not started: its time is what the test gives ``_step``)."""
    v = ArduCopterLike(0, guid_options=8, hover_thrust=TRUE_HOVER, **options)
    v.armed, v.flown, v.mode, v.pos = True, True, GUIDED, [0.0, 0.0, -2.0]
    return v


def _run(v: ArduCopterLike, t0: float, t1: float, dt: float = 0.01) -> None:
    for i in range(round((t1 - t0) / dt)):
        v._step(t0 + (i + 1) * dt, dt)


def test_that_the_scripted_vehicle_learns_its_hover_thrust_only_in_its_own_level_hover():
    v = _hovering(mot_thst_hover=0.390)
    _run(v, 0.0, 6.0)
    assert v.params["MOT_THST_HOVER"][0] == pytest.approx(0.364 + 0.026 * math.exp(-0.6), abs=5e-4)
    flown = _hovering(mot_thst_hover=0.390)  # SET_ATTITUDE_TARGET flies it: nothing learned
    flown.sub, flown.target = (
        "angle",
        Setpoint(0.0, 0, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), TRUE_HOVER),
    )
    _run(flown, 0.0, 2.0)
    assert flown.params["MOT_THST_HOVER"][0] == pytest.approx(0.390)
    for vehicle in (v, flown):
        vehicle.sock.close()


@pytest.mark.parametrize(("boost", "sinks"), [(1, False), (0, True)])
def test_that_the_scripted_vehicle_boosts_thrust_by_the_cosine_of_the_target_tilt(boost, sinks):
    roll = math.radians(25.0)
    v = _hovering(angle_boost=boost)
    q = rotmat_to_quat(rotmat_from_euler_zyx(roll, 0.0, 0.0))  # the same in FRD/NED for a roll
    v.sub, v.target = "angle", Setpoint(0.0, 0, tuple(q), (0.0, 0.0, 0.0), TRUE_HOVER)
    v.euler = [roll, 0.0, 0.0]
    _run(v, 0.0, 1.0)
    # boosted, hover thrust at 25 deg holds the height; without, it sinks (1 - cos 25 deg) g
    assert (v.vel[2] > 0.5) is sinks and abs(v.vel[2]) < (1.0 if sinks else 0.05)
    v.sock.close()


def _attitude_target(v: ArduCopterLike, type_mask: int, rates: tuple[float, float, float]) -> None:
    """A level SET_ATTITUDE_TARGET with ``rates`` (FRD rad/s), through the vehicle's handler."""
    msg = ml.MAVLink_set_attitude_target_message(
        0, 1, 1, type_mask, [1.0, 0.0, 0.0, 0.0], *rates, TRUE_HOVER
    )
    v._handle(msg)


def test_that_the_scripted_vehicle_runs_its_attitude_target_on_with_the_body_rates():
    # ArduCopter's input_quaternion advances GUIDED's stored target by the message's body
    # rates every attitude-loop tick until the next message: 0.5 rad/s of roll for 0.2 s
    # turns a level target 0.1 rad; with the rates ignored (type_mask 7) it stays level
    sent, ignored = _hovering(), _hovering()
    _attitude_target(sent, 0, (0.5, 0.0, 0.0))
    _attitude_target(ignored, 7, (0.5, 0.0, 0.0))
    assert sent.sub == ignored.sub == "angle"
    _run(sent, sent.now(), sent.now() + 0.2, dt=0.0025)
    _run(ignored, ignored.now(), ignored.now() + 0.2, dt=0.0025)
    roll, pitch, _ = _euler_from_quat(sent.target_q)
    assert roll == pytest.approx(0.1, abs=1e-6) and abs(pitch) < 1e-9
    assert ignored.target_q == (1.0, 0.0, 0.0, 0.0)
    assert sent.euler[0] > 0.03 and abs(ignored.euler[0]) < 1e-9  # the vehicle follows it
    for v in (sent, ignored):
        v.sock.close()


@pytest.mark.parametrize("type_mask", [1, 2, 4, 3, 6, 64])
def test_that_the_scripted_vehicle_holds_on_partly_ignored_body_rates_or_ignored_thrust(type_mask):
    # ArduCopter: some but not all of the three rates, or no thrust, is ill-defined and
    # GUIDED holds its position (mode_guided.hold_position)
    v = _hovering()
    _attitude_target(v, 0, (0.0, 0.0, 0.0))
    assert v.sub == "angle"
    _attitude_target(v, type_mask, (0.1, 0.1, 0.1))
    assert v.sub == "hold" and v.target is None
    v.sock.close()


def test_that_the_scripted_vehicle_lands_on_its_gcs_failsafe_after_the_timeout():
    v = _hovering(fs_gcs_enable=5, gcs_sysid=245, fs_gcs_timeout_s=5.0)
    _run(v, 0.0, 10.0)
    assert v.mode == GUIDED  # never saw its GCS: no failsafe (ArduCopter waits for a first one)
    v.gcs_seen_s = 10.0
    _run(v, 10.0, 14.9)
    assert v.mode == GUIDED
    _run(v, 14.9, 15.2)
    assert v.mode == LAND and "gcs failsafe" in [e for _, e in v.events]
    v.sock.close()


def test_that_the_scripted_vehicle_refuses_a_disarm_in_flight():
    v = ArduCopterLike(0)
    v.armed, v.flown, v.pos = True, True, [0.0, 0.0, -0.2]
    assert v._command(400, (0.0,) * 7, 1.0) == 4  # MAV_RESULT_FAILED
    assert v.armed
    v.pos, v.landed_since = [0.0, 0.0, 0.0], 0.0
    assert v._command(400, (0.0,) * 7, 2.0) == 0 and not v.armed
    v.sock.close()


def test_that_no_position_within_the_timeout_ends_with_exit_3_naming_the_option(tmp_path):
    code, _, said, v, _ = _fly(tmp_path, ekf_gps_s=1e9, position_timeout_s=1.5)
    assert code is ExitCode.NO_VEHICLE
    (line,) = _lines(said, "no valid position from the vehicle within 1.5 s")
    assert "EKF uses GPS" in line and "--position-timeout" in line
    assert v.modes_requested == [] and not v.armed
