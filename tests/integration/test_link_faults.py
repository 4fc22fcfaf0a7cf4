"""The link under faults, through the impairment relay between the SITL and ``flmpc
offboard`` (each in its own process, as a user runs them): a total outage mid-flight ends
in the vehicle's failsafe (hold, then land), and neither process crashes; with
``resume_on_link`` the flight goes on when the link is back."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from offboard.outcome import ExitCode
from sitl_plant.truth_log import read_truth_log
from tests.helpers.offboard_cli import fly_offboard_cli, mission_file
from tests.helpers.ports import free_udp_ports
from tests.helpers.relay_process import RelayProcess
from tests.helpers.truth_tail import PX4_OFFBOARD, TruthTail

# real time: at a real-time priority where granted (conftest.realtime_priority)
pytestmark = [pytest.mark.integration, pytest.mark.usefixtures("realtime_priority")]

PX4_AUTO = 4
LOITER, LAND = 3, 6


def _outage_once_offboard(
    truth: Path, relay: RelayProcess, offboard_s: float
) -> tuple[threading.Thread, list[float]]:
    """A thread that waits until the truth log shows ``offboard_s`` of OFFBOARD flight, then
    has the relay process cut the link both ways (for its ``--outage-on-signal``); the list
    gets the vehicle time of the cut."""
    started: list[float] = []
    tail = TruthTail(truth)

    def cut_when_flying() -> None:
        t_s = tail.wait_offboard_for(offboard_s, lambda: time.sleep(0.05), hang_guard_s=60.0)
        if t_s is not None:
            started.append(t_s)
            relay.outage()

    cutter = threading.Thread(target=cut_when_flying, daemon=True)
    cutter.start()
    return cutter, started


def test_that_a_two_second_outage_ends_in_the_failsafe_hold_then_land(
    start_sitl, tmp_path: Path
) -> None:
    relay_port, offboard_port = free_udp_ports(2)
    truth = tmp_path / "truth.csv"
    sitl = None
    with RelayProcess(relay_port, offboard_port, seed=1, outage_s=2.0) as relay:
        sitl = start_sitl("--no-gcs", "--truth-log", str(truth), "--api-port", str(relay_port))
        cutter, outage_started = _outage_once_offboard(truth, relay, offboard_s=3.0)
        flight = fly_offboard_cli("helix-sih", offboard_port, tmp_path / "run", "--duration", "40")
        cutter.join(timeout=5)
    log = sitl.stop()
    assert outage_started, "the outage never started"
    assert flight.code is ExitCode.LINK_LOST, f"{flight.code!r}: {flight.stderr}"
    assert sitl.proc.returncode in (0, -15), log
    data = read_truth_log(truth)
    t = data["t_s"]
    after = t >= outage_started[0] - 0.5
    mode_main, mode_sub = data["custom_main"][after], data["custom_sub"][after]
    t_after = t[after]
    left = np.flatnonzero(mode_main != PX4_OFFBOARD)
    assert left.size, "the vehicle never left OFFBOARD"
    # The last setpoint reached the vehicle just before the cut: the failsafe within 1.0 + 0.2 s.
    assert t_after[left[0]] - outage_started[0] <= 1.0 + 0.2 + 0.1
    assert (mode_main[left[0]], mode_sub[left[0]]) == (PX4_AUTO, LOITER)
    assert np.any((mode_main == PX4_AUTO) & (mode_sub == LAND)), "no landing after the hold"
    assert data["armed"][-1] == 0
    on_ground = np.flatnonzero(-data["pos_d_m"] < 0.05)
    touchdown = on_ground[on_ground > np.flatnonzero(after)[0]][0]
    assert data["vel_d_m_s"][max(touchdown - 2, 0) : touchdown + 1].max() < 1.0


def test_that_with_resume_on_link_the_flight_goes_on_after_an_outage(
    start_sitl, tmp_path: Path
) -> None:
    """A 3 s outage mid-flight: the vehicle's failsafe holds; when telemetry returns the
    law streams its setpoints at once, PX4's failsafe clears and the vehicle is back in
    OFFBOARD (the process would ask for it otherwise), and the mission flies to its end
    (exit 0). The reference went on meanwhile: the tracking guard counts from the
    resumption, so the distance the hold built up is not a failure."""
    relay_port, offboard_port = free_udp_ports(2)
    truth = tmp_path / "truth.csv"
    with RelayProcess(relay_port, offboard_port, seed=2, outage_s=3.0) as relay:
        sitl = start_sitl("--no-gcs", "--truth-log", str(truth), "--api-port", str(relay_port))
        cutter, cut = _outage_once_offboard(truth, relay, offboard_s=12.0)
        # a tight guard: the hold alone takes the vehicle further than this from the reference
        mission = mission_file(tmp_path, "helix-sih", {"link": {"resume_on_link": True},
                                                       "safety": {"max_tracking_error_m": 1.0}})  # fmt: skip
        # judged in flight (--no-land): the landing would be 20 s more of wall time
        flight = fly_offboard_cli(
            mission, offboard_port, tmp_path / "run", "--duration", "25", "--no-land"
        )
        cutter.join(timeout=5)
    sitl.stop()
    assert cut, "the outage never started"
    assert flight.code is ExitCode.OK, f"{flight.code!r}: {flight.stderr}"
    assert flight.summary["timing"]["link_losses"] == 1
    series = flight.series
    t, d_hat = series["t_s"], series["d_hat_m_s2"]
    error = np.linalg.norm(series["pos_m"] - series["ref_pos_m"], axis=1)
    resumed = int(np.argmax(np.diff(t))) + 1  # the first step after the outage
    assert t[resumed] - t[resumed - 1] > 2.0
    # the distance when commanding resumed, well beyond the guard's 1 m from the start's
    assert error[resumed] > 1.0
    data = read_truth_log(truth)
    after = data["t_s"] >= cut[0]
    modes, vehicle_t = data["custom_main"][after], data["t_s"][after]
    held = np.flatnonzero(modes != PX4_OFFBOARD)
    assert held.size, "the failsafe never took over"
    back = held[0] + np.flatnonzero(modes[held[0] :] == PX4_OFFBOARD)
    assert back.size, "OFFBOARD never resumed"
    # PX4's failsafe clears when setpoints stream again: the law's, from the first sample
    # after the outage (a hold setpoint would have been flown open loop meanwhile)
    assert vehicle_t[back[0]] - (flight.offboard_t0_s + t[resumed]) < 0.3
    # the law took over where it left off: its wind estimate as before the outage (not
    # what the failsafe's flying, or the stale samples before the loss was declared,
    # would make of it), and back on the reference within a few seconds: a tenth of the
    # distance it resumed at, with room for CI's load (0.004-0.008 m on an idle machine,
    # 0.028 m seen under CI load; an undisturbed real-time helix is 0.025 m RMSE)
    assert np.linalg.norm(d_hat[resumed] - d_hat[resumed - 1]) < 0.02
    assert error[t > t[-1] - 5.0].mean() < 0.1
    # and it ended as asked (--no-land): holding, armed, in AUTO.LOITER
    assert data["armed"][-1] == 1
    assert (data["custom_main"][-1], data["custom_sub"][-1]) == (PX4_AUTO, LOITER)
