"""The lockstep loop (``offboard.flight_loops.fly_lockstep``) on a scripted clock and link:
the vehicle waits for each answer, so a step that takes seconds (a full NMPC solve on a
loaded machine) is not a lost link; a link that stays silent is."""

from __future__ import annotations

import numpy as np
import pytest

from mission.airframes import controller_model, load_airframe
from offboard import flight_loops
from offboard.flight_loops import fly_lockstep
from offboard.link import StateUpdate
from offboard.process import OffboardConfig, OffboardProcess
from offboard.state import VehicleState
from tests.helpers.scripted_clock import Clock

PERIOD_S = 0.01


class WaitingVehicle:
    """A lockstep vehicle: the next sample comes a period of simulated time after the
    last answer, at once on the wall clock; none after ``samples``."""

    spin_missed = False

    def __init__(self, clock: Clock, samples: int) -> None:
        self.clock, self.left, self.k = clock, samples, 0

    def poll(self, timeout_s: float = 0.0, spin_s: float = 0.0) -> list[StateUpdate]:
        if self.left == 0:
            self.clock.t += timeout_s  # silence
            return []
        self.left -= 1
        self.k += 1
        t = self.k * PERIOD_S
        state = VehicleState(t, np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3))
        return [StateUpdate(state, round(t * 1000))]


def fly(step_costs_s: list[float], samples: int, monkeypatch: pytest.MonkeyPatch) -> list[float]:
    """The loop over ``samples`` samples, step ``k`` taking ``step_costs_s[k]`` of the
    clock; returns the clock times at which the link was declared lost."""
    clock = Clock()
    vehicle = WaitingVehicle(clock, samples)
    config = OffboardConfig(setpoint_mode="attitude", rate_hz=1.0 / PERIOD_S, duration_s=1e6,
                            takeoff_altitude_m=5.0, lead_s=0.0, lockstep=True)  # fmt: skip
    model = controller_model(load_airframe("paper"))
    process = OffboardProcess(vehicle, model, config, make_pilot=lambda _: None, clock=clock)  # type: ignore[arg-type]
    process.offboard_t0_s = 0.0
    steps: list[int] = []
    lost: list[float] = []

    def step(state: VehicleState, stamp_ms: int, received_wall_s: float) -> None:
        clock.t += step_costs_s[len(steps)] if len(steps) < len(step_costs_s) else 1e-3
        steps.append(stamp_ms)

    def link_lost(_: OffboardProcess) -> None:
        lost.append(clock.t)
        process.request_stop()

    process.step = step  # type: ignore[method-assign]
    monkeypatch.setattr(flight_loops.link_recovery, "link_lost", link_lost)
    monkeypatch.setattr(process, "_note_tick", lambda event: None)
    fly_lockstep(process)
    return lost


def test_that_a_step_of_seconds_in_lockstep_is_not_a_lost_link(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    lost = fly([1e-3, 12.0, 7.0, 1e-3], samples=10, monkeypatch=monkeypatch)
    # only the silence after the last sample ends the flight, 5 s after the last answer
    assert len(lost) == 1
    assert lost[0] == pytest.approx(12.0 + 7.0 + 8 * 1e-3 + 5.0, abs=0.06)


def test_that_a_silent_lockstep_link_is_lost_after_5_s(monkeypatch: pytest.MonkeyPatch) -> None:
    lost = fly([], samples=1, monkeypatch=monkeypatch)
    assert lost == [pytest.approx(5.0 + 1e-3, abs=0.06)]
