"""The real-time loop (``offboard.flight_loops.fly_realtime``) on a scripted clock and link:
when it steps relative to the samples' arrivals, what it counts as a step without new
telemetry and as a deadline miss."""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
import pytest

from mission.airframes import controller_model, load_airframe
from offboard.flight_loops import STALE_CONFIRM_S, fly_realtime
from offboard.link import StateUpdate
from offboard.process import OffboardConfig, OffboardProcess
from offboard.realtime_schedule import CREDIT_GAIN, CREDIT_MAX, FALLBACK, MIN_GAP
from offboard.state import VehicleState
from tests.helpers.scripted_clock import Clock

PERIOD_S = 0.01  # 100 Hz


class ScriptedLink:
    """``poll(timeout)`` lets the clock run to the next sample's arrival (returning every
    sample due by then, as one burst) or to the end of the timeout."""

    def __init__(
        self, clock: Clock, arrivals_s: list[float], freeze: tuple[float, float] | None = None
    ) -> None:
        self.clock = clock
        self.arrivals = deque(sorted(arrivals_s))
        self.freeze = freeze  # (from, for): the first wait from then on returns that much late

    def poll(self, timeout_s: float = 0.0, spin_s: float = 0.0) -> list[StateUpdate]:
        until = self.clock.t + max(timeout_s, 0.0)
        if not self.arrivals or self.arrivals[0] > until:
            self.clock.t = until
            return []
        self.clock.t = max(self.clock.t, self.arrivals[0])
        if self.freeze is not None and timeout_s > 0.0 and self.clock.t >= self.freeze[0]:
            self.clock.t += self.freeze[1]
            self.freeze = None
        burst = []
        while self.arrivals and self.arrivals[0] <= self.clock.t:
            t = self.arrivals.popleft()
            burst.append(StateUpdate(_state(t), round(t * 1000)))
        return burst

    def send_timesync(self) -> None:
        pass

    def one_way_latency_s(self) -> float:
        return 0.0


def _state(t_s: float) -> VehicleState:
    return VehicleState(t_s, np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3))


def _process(link: ScriptedLink, clock: Clock, make_pilot: Any = lambda _: None,
             telemetry_loss_s: float = 0.5) -> OffboardProcess:  # fmt: skip
    """An offboard process in its flight phase on ``link``, at the first sample (t = 0)."""
    config = OffboardConfig(setpoint_mode="attitude", rate_hz=1.0 / PERIOD_S, duration_s=1e6,
                            takeoff_altitude_m=5.0, lead_s=0.0, lockstep=False,
                            telemetry_loss_s=telemetry_loss_s)  # fmt: skip
    model = controller_model(load_airframe("paper"))
    process = OffboardProcess(link, model, config, make_pilot=make_pilot, clock=clock)  # type: ignore[arg-type]
    process.state, process.state_stamp_ms, process.state_wall_s = _state(0.0), 0, 0.0
    process.offboard_t0_s = 0.0
    return process


def fly(arrivals_s: list[float], steps: int, step_cost_s: dict[int, float] | None = None,
        freeze: tuple[float, float] | None = None) -> tuple[OffboardProcess, list[tuple[float, int]]]:  # fmt: skip
    """Run the loop for ``steps`` steps; each step takes ``step_cost_s[k]`` (default 0.3 ms)
    of the clock; ``freeze`` (from, for) makes a wait return late. Returns the process and
    (clock, sample stamp) of every step."""
    clock = Clock()
    link = ScriptedLink(clock, arrivals_s, freeze)
    process = _process(link, clock)
    taken: list[tuple[float, int]] = []
    costs = step_cost_s or {}

    def step(state: VehicleState, stamp_ms: int, received_wall_s: float) -> None:
        taken.append((clock.t, stamp_ms))
        clock.t += costs.get(len(taken) - 1, 3e-4)
        if len(taken) >= steps:
            process.request_stop()

    process.step = step  # type: ignore[method-assign]
    fly_realtime(process)
    return process, taken


def test_that_each_fresh_sample_is_stepped_on_as_it_arrives():
    arrivals = [0.0037 + PERIOD_S * k for k in range(1, 60)]
    process, taken = fly(arrivals, steps=50)
    # the first step is on the initial state at once, the second on the fallback just
    # before the first sample; then a step on every sample, within a period of its
    # arrival while the credit re-locks the loop, and as it arrives from then on
    assert taken[1][0] == pytest.approx(FALLBACK * PERIOD_S)
    on_samples = taken[2:]
    assert [stamp for _, stamp in on_samples] == [
        round(t * 1000) for t in arrivals[: len(on_samples)]
    ]
    waits = np.array([t for t, _ in on_samples]) - arrivals[: len(on_samples)]
    assert waits.min() >= 0.0 and waits.max() < PERIOD_S
    assert waits[20:] == pytest.approx(0.0, abs=1e-9)
    assert process.log.setpoint_gaps == 1  # the fallback's
    assert process.log.deadline_misses == 0


def test_that_after_a_gap_the_next_sample_is_stepped_on_at_once():
    # 30 ms without samples: fallback steps; the first sample after them is not held back
    arrivals = [PERIOD_S * k for k in range(1, 6)] + [0.0853 + PERIOD_S * k for k in range(10)]
    _, taken = fly(arrivals, steps=20)
    times = [t for t, _ in taken]
    assert any(np.isclose(times, 0.0853))
    after = [t for t in times if 0.0853 - 1e-9 <= t <= arrivals[-1] + 1e-9]
    assert after == pytest.approx(arrivals[5 : 5 + len(after)])


def test_that_a_stream_on_a_4_ms_grid_is_followed_sample_by_sample():
    # a 100 Hz stream from an autopilot ticking at 250 Hz: 8 and 12 ms apart
    arrivals = list(np.cumsum([0.008, 0.012] * 30))
    process, taken = fly(arrivals, steps=40)
    assert [stamp for _, stamp in taken[1:]] == [round(t * 1000) for t in arrivals[:39]]
    assert process.log.deadline_misses == 0


def test_that_a_faster_stream_is_stepped_on_at_most_once_per_min_gap():
    arrivals = [0.0025 * k for k in range(1, 400)]  # 400 Hz
    _, taken = fly(arrivals, steps=60)
    gaps = np.diff([t for t, _ in taken])
    assert gaps.min() >= MIN_GAP * PERIOD_S - 1e-12
    assert np.median(gaps) == pytest.approx(PERIOD_S, rel=0.05)  # the control rate, not 133 Hz
    assert len(taken) - 1 <= (1 + CREDIT_GAIN) * taken[-1][0] / PERIOD_S + CREDIT_MAX


def test_that_jittery_samples_never_make_it_step_faster_than_the_rate():
    rng = np.random.default_rng(3)
    arrivals = sorted(PERIOD_S * k + rng.uniform(-0.003, 0.003) for k in range(1, 300))
    _, taken = fly(arrivals, steps=250)
    times = np.array([t for t, _ in taken])
    assert len(times) - 1 <= (1 + CREDIT_GAIN) * times[-1] / PERIOD_S + CREDIT_MAX
    assert np.count_nonzero(np.diff(times) < 0.25 * PERIOD_S) <= 2  # no back-to-back pairs


def test_that_slow_steps_still_take_in_telemetry_and_fly_on_the_newest_sample():
    # every step takes 13 ms: the loop runs at 77 Hz, but on fresh samples and never
    # mistakes the queued stream for a lost link
    arrivals = [PERIOD_S * k for k in range(1, 200)]
    process, taken = fly(arrivals, steps=100, step_cost_s={k: 0.013 for k in range(100)})
    assert process.link_losses == 0
    ages = [t - stamp / 1000 for t, stamp in taken[1:]]
    assert max(ages) < PERIOD_S + 1e-9


def test_that_without_samples_it_steps_on_the_newest_at_the_fallback_and_a_burst_is_one_step():
    # 10 samples, then nothing for 100 ms, then the 10 ms that were held back, at once
    arrivals = (
        [PERIOD_S * k for k in range(1, 11)]
        + [0.2] * 10
        + [0.2 + PERIOD_S * k for k in range(1, 10)]
    )
    process, taken = fly(arrivals, steps=30)
    times = np.array([t for t, _ in taken])
    quiet = times[(times > 0.1 + 1e-9) & (times < 0.2 - 1e-9)]
    assert np.diff(quiet) == pytest.approx(FALLBACK * PERIOD_S)
    assert process.log.setpoint_gaps >= len(quiet)
    assert np.count_nonzero(np.isclose(times, 0.2)) == 1  # the burst: one step
    assert process.log.deadline_misses == 0  # the loop itself was never late


def test_that_a_step_that_overruns_counts_the_periods_it_missed():
    arrivals = [PERIOD_S * k for k in range(1, 30)]
    # step 5 takes 50 ms: the next one starts at once, 5 periods after it began
    process, taken = fly(arrivals, steps=12, step_cost_s={5: 0.050})
    assert taken[6][0] - taken[5][0] == pytest.approx(0.050)
    assert process.log.deadline_misses == 4
    # logged as one stretch, at the flight time of the step that came late
    assert process.log.deadline_miss_events == [(pytest.approx(taken[6][1] / 1000), 4)]


@pytest.mark.parametrize(
    "cost_periods, expected_share", [(1.5, 1 / 3), (1.3, 0.3 / 1.3), (2.2, 1.2 / 2.2)]
)
def test_that_sustained_slow_steps_count_the_periods_without_a_step(cost_periods, expected_share):
    # every step takes longer than a period: the loop is never idle, and the share of
    # periods it missed is 1 - 1/cost
    arrivals = [PERIOD_S * k for k in range(1, 1000)]
    steps = 300
    process, taken = fly(
        arrivals, steps=steps, step_cost_s={k: cost_periods * PERIOD_S for k in range(steps)}
    )
    periods = (taken[-1][0] - taken[0][0]) / PERIOD_S + 1
    assert process.log.deadline_misses / periods == pytest.approx(expected_share, abs=0.01)
    assert process.log.deadline_misses + steps == pytest.approx(periods, abs=1.0)


def test_that_waking_late_from_a_wait_counts_the_periods_overslept():
    # the machine froze 80 ms during a wait for the next sample (a loaded VM): the loop
    # was ready by its wake (the fallback) at the latest, and the misses are counted from
    # there (a lower bound: when the sample came in during the freeze is unknown)
    arrivals = [PERIOD_S * k for k in range(1, 40)]
    process, taken = fly(arrivals, steps=30, freeze=(0.1005, 0.080))
    late = next(k for k in range(1, len(taken)) if taken[k][0] - taken[k - 1][0] > 0.05)
    overslept = taken[late][0] - (taken[late - 1][0] + FALLBACK * PERIOD_S)
    assert overslept == pytest.approx(0.080 - (FALLBACK - 1) * PERIOD_S, abs=1e-3)
    assert process.log.deadline_misses == int(overslept / PERIOD_S)


def test_that_the_trajectory_starts_with_the_first_step_however_long_the_pilot_took_to_build():
    # building the law takes 0.3 s of the clock (OSQP's set-up on a loaded machine) while
    # the stream runs on: the first step is at the trajectory's start, as in lockstep,
    # not 0.3 s into it (a reference that had run ahead of a hovering vehicle)
    build_s = 0.3
    clock = Clock()
    link = ScriptedLink(clock, [PERIOD_S * k for k in range(1, 100)])

    def make_pilot(_: object) -> None:
        clock.t += build_s

    process = _process(link, clock, make_pilot)
    process.offboard_t0_s = None  # set by the switch
    local_times: list[float] = []

    def step(state: VehicleState, stamp_ms: int, received_wall_s: float) -> None:
        assert process.offboard_t0_s is not None
        local_times.append(state.t_s - process.offboard_t0_s)
        clock.t += 3e-4
        if len(local_times) >= 5:
            process.request_stop()

    process.step = step  # type: ignore[method-assign]
    process._fly()
    assert process.offboard_t0_s == pytest.approx(build_s)  # the newest sample's time
    assert local_times[0] == pytest.approx(0.0)
    assert local_times[-1] < 5 * PERIOD_S


class StalledMachineLink(ScriptedLink):
    """The whole machine stops for ``stall_s`` during the first wait from ``from_s`` on:
    the loop wakes that late and finds nothing, because the vehicle stopped too (its
    samples stop with the stall and resume ``resume_after_s`` after it)."""

    def __init__(self, clock: Clock, from_s: float, stall_s: float, resume_after_s: float) -> None:
        self.stall_from_s, self.stall_s = from_s, stall_s
        end = from_s + stall_s  # the stall begins at the wait's start, at from_s at the latest
        before = [PERIOD_S * k for k in range(1, int(from_s / PERIOD_S) + 1)]
        after = [end + resume_after_s + PERIOD_S * k for k in range(100)]
        super().__init__(clock, before + after)

    def poll(self, timeout_s: float = 0.0, spin_s: float = 0.0) -> list[StateUpdate]:
        if self.stall_s and timeout_s > 0.0 and self.clock.t >= self.stall_from_s:
            self.clock.t = self.stall_from_s + self.stall_s
            self.stall_s = 0.0
            return []
        return super().poll(timeout_s, spin_s)


def _record_link_losses(monkeypatch: pytest.MonkeyPatch, clock: Clock) -> list[float]:
    """The clock's reading at each link loss the loop declares; the first ends the flight."""
    lost: list[float] = []

    def link_lost(process: OffboardProcess) -> None:
        lost.append(clock.t)
        process.request_stop()

    monkeypatch.setattr("offboard.flight_loops.link_recovery.link_lost", link_lost)
    return lost


@pytest.mark.parametrize("stall_s", [0.6, 1.02, 3.0])
def test_that_a_stall_of_the_whole_machine_is_not_taken_for_a_lost_link(monkeypatch, stall_s):
    # CI (4 workers on 2 cores): "telemetry stale for 1.02 s" with stale_telemetry_s 0.5:
    # the loop itself had not run for a second, and its socket was empty because the
    # vehicle's process had not run either; its stream came back 5 ms after the loop
    clock = Clock()
    link = StalledMachineLink(clock, from_s=0.2, stall_s=stall_s, resume_after_s=0.005)
    lost = _record_link_losses(monkeypatch, clock)
    process = _process(link, clock)
    stamps: list[int] = []

    def step(state: VehicleState, stamp_ms: int, received_wall_s: float) -> None:
        stamps.append(stamp_ms)
        clock.t += 3e-4
        if stamp_ms > round(1000 * (0.2 + stall_s)) + 50:
            process.request_stop()

    process.step = step  # type: ignore[method-assign]
    fly_realtime(process)
    assert lost == []
    assert process.stale_telemetry_recovered == 1
    assert stamps[-1] > round(1000 * (0.2 + stall_s))  # flying on the stream after the stall


def test_that_telemetry_that_stays_away_is_a_lost_link_after_the_confirmation(monkeypatch):
    # the stream stops at 0.2 s and never comes back: the link is lost 0.5 s after the
    # last sample, plus the confirmation's listening
    clock = Clock()
    link = ScriptedLink(clock, [PERIOD_S * k for k in range(1, 21)])
    lost = _record_link_losses(monkeypatch, clock)
    process = _process(link, clock)
    process.step = lambda state, stamp_ms, received_wall_s: None  # type: ignore[method-assign]
    fly_realtime(process)
    assert lost == [pytest.approx(0.2 + 0.5 + STALE_CONFIRM_S, abs=2 * PERIOD_S)]
    assert process.stale_telemetry_recovered == 0
