"""``flmpc identify`` on ArduPilot (the scripted ArduCopter of tests/helpers): the same
``--autopilot`` and ``--set-guid-options`` as ``flmpc offboard``, so that its exit-8
message's remedy exists; its help names both autopilots' modes."""

from __future__ import annotations

import math

import pytest

from mission.cli import build_parser, main
from mission.identify import identify
from offboard.identification import StepPlan
from offboard.process import ExitCode
from tests.helpers.ardupilot_vehicle import ArduCopterLike
from tests.helpers.ports import free_udp_ports


def test_that_identify_refuses_without_guid_options_and_names_the_option_it_has(capsys):
    (port,) = free_udp_ports(1)
    vehicle = ArduCopterLike(port, guid_options=0, heartbeat_s=0.25).start()
    try:
        code = main(
            ["identify", "--connect", f"udpin://127.0.0.1:{port}", "--autopilot", "ardupilot"]
        )
    finally:
        vehicle.stop()
    assert code == ExitCode.VEHICLE_SETUP == 8
    err = capsys.readouterr().err
    assert "GUID_OPTIONS is 0" in err and "or run with --set-guid-options" in err
    assert vehicle.param_sets == [] and not vehicle.armed
    assert (
        build_parser()
        .parse_args(["identify", "--connect", "x", "--set-guid-options"])
        .set_guid_options
    )


def test_that_identify_with_set_guid_options_flies_the_steps_in_guided_and_fits(tmp_path):
    (port,) = free_udp_ports(1)
    vehicle = ArduCopterLike(port, guid_options=0, heartbeat_s=0.25, hover_thrust=0.364).start()
    plan = StepPlan(settle_s=0.6, hold_s=0.8, rate_step_s=0.15)  # 4.5 s of steps
    try:
        code, fit = identify(f"udpin://127.0.0.1:{port}", "ardupilot-quad", 1.5, tmp_path, plan,
                             set_guid_options=True)  # fmt: skip
    finally:
        vehicle.stop()
    assert code is ExitCode.OK
    assert vehicle.param_sets == [("GUID_OPTIONS", 8.0)]
    assert vehicle.setpoints and vehicle.modes_requested[0] == 4  # GUIDED
    # (the scripted ArduCopter flies no rate steps: those are named in fit.problems)
    assert fit is not None
    assert math.isfinite(fit.figures["attitude_time_constant_s"])
    assert fit.figures["attitude_time_constant_s"] == pytest.approx(
        0.15, abs=0.15
    )  # its first-order lag


def test_that_identify_help_says_offboard_for_px4_and_guided_for_ardupilot(capsys):
    with pytest.raises(SystemExit):
        main(["identify", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "PX4: in OFFBOARD" in text and "ArduPilot: in GUIDED" in text
    assert "--autopilot" in text and "--set-guid-options" in text
