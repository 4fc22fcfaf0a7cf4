"""The SITL vehicle reads offboard setpoints as PX4 v1.18 does (tests/data/px4-sih/README.md):
SET_ATTITUDE_TARGET's body rates are a rate setpoint that races the attitude controller's,
unless type_mask bits 0-2 ignore them; the control mode follows the messages only when
Commander publishes its status (2 Hz, or a status change). Step figures against PX4 SIH's
(px4-attitude-step.json, px4-rate-step.json and the README's), each way the step is sent.

Run as a script for the SITL's figures beside PX4's (a few seconds)::

    python tests/sitl_plant/test_offboard_as_px4.py
"""

from __future__ import annotations

import copy
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from mission.airframes import load_airframe
from sitl_plant.modes import MainMode, ModeFlag, NavState
from sitl_plant.offboard_setpoints import (
    CONTROL_MODE_PERIOD_S,
    OffboardControl,
    SetpointKind,
    attitude_setpoint,
)
from sitl_plant.quat import quat_from_euler_zyx, quat_to_euler_zyx
from sitl_plant.vehicle import Vehicle

REFERENCE = Path(__file__).parents[1] / "data" / "px4-sih"
NAN3 = (math.nan, math.nan, math.nan)
ZERO3 = (0.0, 0.0, 0.0)
LEVEL = quat_from_euler_zyx(0.0, 0.0, 0.0)
SAMPLE_S = 0.002  # the response is read every 2 ms


def reference_figures(name: str) -> dict:
    return json.loads((REFERENCE / name).read_text())["figures"]


def hovering_at_5_m() -> Vehicle:
    """Taken off to 5 m in AUTO.LOITER and settled."""
    vehicle = Vehicle(load_airframe("sih-quadx"))
    vehicle.run_until(2.1)
    assert vehicle.command_arm(True).accepted
    assert vehicle.command_takeoff(vehicle.origin.alt_m + 5.0).accepted
    while vehicle.status.nav_state is not NavState.AUTO_LOITER:
        vehicle.step(0.02)
    vehicle.step(3.0)
    return vehicle


@pytest.fixture(scope="module")
def hovering_template() -> Vehicle:
    return hovering_at_5_m()


@pytest.fixture
def hovering(hovering_template: Vehicle) -> Vehicle:
    return copy.deepcopy(hovering_template)


def fly_offboard(vehicle: Vehicle, send, rate_hz: float, duration_s: float) -> None:
    """Stream ``send()`` for 1 s, switch to OFFBOARD, stream it ``duration_s`` more."""
    for _ in range(round(rate_hz)):
        send()
        vehicle.step(1.0 / rate_hz)
    custom = int(ModeFlag.CUSTOM_MODE_ENABLED)
    assert vehicle.command_set_mode(custom, MainMode.OFFBOARD, 0).accepted
    for _ in range(round(duration_s * rate_hz)):
        send()
        vehicle.step(1.0 / rate_hz)


def response(vehicle: Vehicle, send, rate_hz: float, duration_s: float, read) -> np.ndarray:
    """``read()`` every 2 ms while ``send()`` streams at ``rate_hz``."""
    out = []
    for _ in range(round(duration_s * rate_hz)):
        send()
        for _ in range(round(1.0 / rate_hz / SAMPLE_S)):
            vehicle.step(SAMPLE_S)
            out.append(read())
    return np.array(out)


def t90_s(y: np.ndarray) -> float:
    reached = np.flatnonzero(y >= 0.9)
    return float((reached[0] + 1) * SAMPLE_S) if reached.size else math.nan


def attitude_step_t90(vehicle: Vehicle, rate_hz: float, body_rates, axis: int) -> float:
    """A 10 deg roll (axis 0) or pitch (1) step in OFFBOARD, attitude setpoints at
    ``rate_hz`` with ``body_rates`` (NaN: ignored by type_mask)."""
    hover = float(vehicle.params.get("MPC_THR_HOVER"))
    angle = math.radians(10.0)
    euler = [0.0, 0.0, 0.0]
    euler[axis] = angle
    q = quat_from_euler_zyx(*euler)
    fly_offboard(
        vehicle, lambda: vehicle.set_attitude_target(LEVEL, body_rates, hover), rate_hz, 2.0
    )
    y = response(
        vehicle, lambda: vehicle.set_attitude_target(q, body_rates, hover), rate_hz, 1.0,
        lambda: quat_to_euler_zyx(vehicle.plant_state.q_wxyz)[axis] / angle,
    )  # fmt: skip
    return t90_s(y)


def rate_step(vehicle: Vehicle, before, lead_s: float, axis: int = 0) -> np.ndarray:
    """A 60 deg/s rate step of 0.25 s at 100 Hz, ``lead_s`` after OFFBOARD in which
    ``before(hover)`` streamed; the normalised response."""
    hover = float(vehicle.params.get("MPC_THR_HOVER"))
    rate = math.radians(60.0)
    rates = [0.0, 0.0, 0.0]
    rates[axis] = rate
    fly_offboard(vehicle, lambda: before(vehicle, hover), 100.0, lead_s)
    return response(
        vehicle, lambda: vehicle.set_attitude_target(None, tuple(rates), hover), 100.0, 0.25,
        lambda: vehicle.plant_state.rates_frd_rad_s[axis] / rate,
    )  # fmt: skip


def zero_rates(vehicle: Vehicle, hover: float) -> None:
    vehicle.set_attitude_target(None, ZERO3, hover)


def level_attitude(vehicle: Vehicle, hover: float) -> None:
    vehicle.set_attitude_target(LEVEL, NAN3, hover)


# ---------------------------------------------------------------------------------------
# The pure part: the rate setpoint topic and the control mode's refresh
# ---------------------------------------------------------------------------------------


def test_that_a_messages_body_rates_win_the_next_tick_and_the_attitude_controller_the_rest():
    control = OffboardControl()
    sp = attitude_setpoint(0.0, LEVEL, ZERO3, 0.5)
    assert sp is not None
    control.receive(sp)
    control.refresh(0.0, "offboard")
    assert control.kind is SetpointKind.ATTITUDE
    first, second = control.command(), control.command()
    assert first is not None and first.kind == "rates" and first.rates_frd_rad_s == ZERO3
    assert second is not None and second.kind == "attitude"


def test_that_body_rates_ignored_by_the_type_mask_leave_the_attitude_controller_alone():
    control = OffboardControl()
    sp = attitude_setpoint(0.0, LEVEL, NAN3, 0.5)
    assert sp is not None and sp.rates_command is None
    control.receive(sp)
    control.refresh(0.0, "offboard")
    commands = [control.command() for _ in range(3)]
    assert all(c is not None and c.kind == "attitude" for c in commands)


def test_that_the_control_mode_follows_the_messages_only_at_2_hz_or_on_a_status_change():
    control = OffboardControl()
    attitude, rates = (
        attitude_setpoint(0.0, LEVEL, NAN3, 0.5),
        attitude_setpoint(0.0, None, ZERO3, 0.5),
    )
    assert attitude is not None and rates is not None
    control.receive(attitude)
    control.refresh(0.0, "loiter")
    control.receive(rates)
    control.refresh(0.02, "loiter")
    control.refresh(CONTROL_MODE_PERIOD_S - 0.02, "loiter")
    assert control.kind is SetpointKind.ATTITUDE  # a new kind of message is no status change
    control.refresh(CONTROL_MODE_PERIOD_S, "loiter")
    assert control.kind is SetpointKind.RATES
    control.receive(attitude)
    control.refresh(CONTROL_MODE_PERIOD_S + 0.02, "offboard")
    assert control.kind is SetpointKind.ATTITUDE


# ---------------------------------------------------------------------------------------
# The vehicle against PX4 SIH's steps
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("axis", [0, 1], ids=["roll", "pitch"])
def test_that_an_attitude_step_with_body_rates_ignored_matches_px4(hovering, axis):
    # px4-attitude-step.json: 50 Hz, body rates ignored, 90 % at 0.434 s (roll and
    # pitch; README: 0.42-0.45 s). SITL: 0.416 s, PX4's figure has ~12 ms of link latency.
    px4 = reference_figures("px4-attitude-step.json")[("roll", "pitch")[axis] + "_step_10deg"]
    t90 = attitude_step_t90(hovering, 50.0, NAN3, axis)
    assert t90 == pytest.approx(px4["t90_s"], rel=0.08)


@pytest.mark.parametrize(
    ("rate_hz", "px4_t90_s"), [(50.0, (0.54, 0.60)), (100.0, (0.84, 0.90))], ids=["50Hz", "100Hz"]
)
def test_that_zero_body_rates_with_the_attitude_slow_the_step_as_on_px4(
    hovering, rate_hz, px4_t90_s
):
    # README: zero body rates sent with the attitude, 90 % at 0.54-0.60 s at 50 Hz and
    # 0.84-0.90 s at 100 Hz: each message's rates win the rate controller for a tick.
    # SITL (250 Hz inner loop): 0.584 s and 0.840 s.
    t90 = attitude_step_t90(hovering, rate_hz, ZERO3, axis=0)
    low, high = px4_t90_s
    assert 0.97 * low <= t90 <= 1.03 * high


@pytest.mark.parametrize("axis", [0, 1], ids=["roll", "pitch"])
def test_that_a_rate_step_flown_rates_only_matches_px4(hovering, axis):
    # px4-rate-step.json: rates only from the start (2 s before the step), 90 % at
    # 0.173 s (roll) / 0.143 s (pitch); README: 0.13 s. SITL: 0.132 s.
    px4 = reference_figures("px4-rate-step.json")
    y = rate_step(hovering, zero_rates, 2.0, axis)
    assert (
        0.9 * 0.13 <= t90_s(y) <= 1.1 * px4[("roll", "pitch")[axis] + "_rate_step_60dps"]["t90_s"]
    )
    assert 1.0 < y.max() < 1.3


def test_that_a_rate_step_right_after_attitude_setpoints_waits_for_the_control_mode(hovering):
    # README: a 0.25 s rate step sent right after attitude setpoints ran as a rate command
    # for ~50 ms or not at all. Entering OFFBOARD published the status; the next ones
    # follow every 0.5 s. Step 2.2 s after: none during it, only each message's tick
    # of rates moves the vehicle (0.39 of the step).
    late = rate_step(copy.deepcopy(hovering), level_attitude, 2.2)
    assert late.max() < 0.5
    # 2.3 s after: published 0.2 s into the step, the last 50 ms ran as a rate command
    # (0.54 of the step at its end, first above 0.5 at 0.242 s)
    short = rate_step(hovering, level_attitude, 2.3)
    assert math.isnan(t90_s(short))
    above = np.flatnonzero(short > 0.5)
    assert above.size and 0.2 <= above[0] * SAMPLE_S < 0.25


def main() -> int:
    template = hovering_at_5_m()
    attitude = reference_figures("px4-attitude-step.json")["roll_step_10deg"]["t90_s"]
    rates = reference_figures("px4-rate-step.json")
    print("10 deg roll step, t90 (SITL / PX4 SIH):")
    for hz, body_rates, label, px4 in (
        (50.0, NAN3, "body rates ignored, 50 Hz", f"{attitude} s (0.42-0.45)"),
        (100.0, NAN3, "body rates ignored, 100 Hz", "-"),
        (50.0, ZERO3, "zero body rates, 50 Hz", "0.54-0.60 s"),
        (100.0, ZERO3, "zero body rates, 100 Hz", "0.84-0.90 s"),
    ):
        t90 = attitude_step_t90(copy.deepcopy(template), hz, body_rates, axis=0)
        print(f"  {label}: {t90:.3f} s / {px4}")
    print("60 deg/s roll rate step at 100 Hz, t90 (SITL / PX4 SIH):")
    only = rate_step(copy.deepcopy(template), zero_rates, 2.0)
    px4 = rates["roll_rate_step_60dps"]["t90_s"], rates["pitch_rate_step_60dps"]["t90_s"]
    print(
        f"  rates only from 2 s before: {t90_s(only):.3f} s / 0.13 s ({px4[0]} / {px4[1]} s roll / pitch)"
    )
    for lead in (2.2, 2.3):
        y = rate_step(copy.deepcopy(template), level_attitude, lead)
        print(
            f"  {lead} s after attitude setpoints: t90 {t90_s(y):.3f} s, peak {y.max():.2f} of the step"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
