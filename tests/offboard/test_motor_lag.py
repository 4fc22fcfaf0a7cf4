"""The motors' lag between the thrust sent and the thrust the rotors give: the law sends
its thrust the motor time constant ahead, and what it models the vehicle to have flown
(the observer's and the hover thrust estimate's thrust) is the sent thrust through that
lag. A vehicle three times slower than its file oscillated (thrust 0.42-0.58 at 0.8 Hz)
when neither was."""

import math

import numpy as np
import pytest

from mission.trajectories import Helix
from offboard.controller import FLMPCController, SentThrust
from offboard.controller_params import ControllerParams
from offboard.model import VehicleModel
from offboard.state import VehicleState

TAU = 0.05
MODEL = VehicleModel(1.0, (0.025, 0.025, 0.03), 0.0, 20.0, (1.4, 1.4, 0.2),
                     motor_time_constant_s=TAU)  # fmt: skip
PERIOD = 0.01


def test_that_the_rotors_value_is_a_first_order_lag_of_each_value_sent_held() -> None:
    sent = SentThrust(TAU, keep=10)
    assert sent.at(0.0, default=7.0) == 7.0  # nothing sent yet
    sent.append(0.0, 1.0)  # the rotors start at the first value
    sent.append(0.01, 2.0)
    assert sent.at(0.005, default=7.0) == 1.0
    at_step = sent.at(0.01 + 1e-12, default=7.0)
    assert at_step == pytest.approx(1.0, abs=1e-9)  # a lag does not jump
    expected = 2.0 + (1.0 - 2.0) * math.exp(-0.015 / TAU)
    assert sent.at(0.025, default=7.0) == pytest.approx(expected, rel=1e-12)
    sent.append(0.02, 2.0)  # the state carries over the steps
    assert sent.at(0.025, default=7.0) == pytest.approx(expected, rel=1e-12)


def test_that_without_a_lag_the_rotors_value_is_the_last_one_sent_before() -> None:
    sent = SentThrust(0.0, keep=10)
    sent.append(0.0, 1.0)
    sent.append(0.01, 2.0)
    assert sent.at(0.01, default=7.0) == 1.0  # the step at 0.01 is not before 0.01
    assert sent.at(0.015, default=7.0) == 2.0
    assert sent.at(-1.0, default=7.0) == 1.0  # older than the history: its oldest


def _rotors_through_lag(times: list[float], sent: list[float], start: float) -> list[float]:
    """The exact first-order lag of the held values, at each step's time."""
    rotors, out = start, []
    for k, value in enumerate(sent):
        out.append(rotors)
        dt = times[k + 1] - times[k] if k + 1 < len(times) else PERIOD
        rotors = value + (rotors - value) * math.exp(-dt / TAU)
    return out


@pytest.mark.parametrize("lead", [True, False])
def test_that_the_thrust_sent_ahead_gives_the_rotors_the_laws_own_thrust(lead: bool) -> None:
    """The vehicle 1 m below the reference: the law ramps its thrust. Sent as
    ``xi1 + tau xi2``, a first-order motor lag gives the rotors ``xi1`` (to the period's
    discretisation); sent as ``xi1``, the rotors fall ``tau xi2`` behind."""
    params = ControllerParams(motor_lead=lead)
    law = FLMPCController(MODEL, params, Helix())
    times, sent, xi1, rate = [], [], [], 0.0
    for k in range(30):
        t = k * PERIOD
        state = VehicleState(t, np.array([0.0, 0.0, -1.0]), np.zeros(3),
                             np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3))  # fmt: skip
        xi1_before = law.xi1
        rate = max(rate, abs(law.xi2))
        out = law.update(state)
        times.append(t)
        sent.append(out.thrust_n)
        xi1.append(xi1_before)
    rotors = _rotors_through_lag(times, sent, start=xi1[0])
    behind = np.abs(np.array(rotors) - np.array(xi1)).max()
    assert rate > 10.0  # N/s: a ramp whose lag matters
    if lead:
        assert behind < 0.01 * TAU * rate
    else:
        assert behind > 0.3 * TAU * rate
