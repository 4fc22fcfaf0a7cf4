"""The helix in real time, ``flmpc offboard`` and the SITL through ``flmpc relay`` (each
in its own process, as a user runs them): clean, then with loss, delay and jitter each way (a file of its own: its two real-time flights take two minutes of wall
clock, run beside the other link-fault flights, not after them)."""

from __future__ import annotations

from pathlib import Path

import pytest

from offboard.outcome import ExitCode
from tests.helpers.offboard_cli import fly_offboard_cli
from tests.helpers.ports import free_udp_ports
from tests.helpers.relay_process import RelayProcess

# real time: at a real-time priority where granted (conftest.realtime_priority)
pytestmark = [pytest.mark.integration, pytest.mark.usefixtures("realtime_priority")]


def _realtime_helix(
    start_sitl, tmp_path: Path, name: str, mode: str, impairment: list[str] | None = None
) -> dict:
    """The helix for 20 s in real time, the SITL and ``flmpc offboard`` talking through
    ``flmpc relay`` with ``impairment`` flags; the summary with the figures against the
    vehicle's truth."""
    relay_port, offboard_port = free_udp_ports(2)
    with RelayProcess(relay_port, offboard_port, seed=3, flags=tuple(impairment or ())) as relay:
        sitl = start_sitl("--no-gcs", "--airframe", "paper", "--truth-log", str(tmp_path / f"{name}.csv"),
                          "--api-port", str(relay_port))  # fmt: skip
        flight = fly_offboard_cli("helix", offboard_port, tmp_path / name, "--duration", "20",
                                  "--setpoint-mode", mode, "--no-land")  # fmt: skip
        sitl.stop()
    assert flight.code is ExitCode.OK, f"{flight.code!r}: {flight.stderr}"
    assert relay.stats, f"the relay printed no stats: {relay.stderr}"
    truth = flight.truth_figures(tmp_path / f"{name}.csv")
    return {**flight.summary, **truth.as_json(), "relay": relay.stats}


def test_that_the_helix_flies_in_real_time_and_a_lossy_delayed_link_at_most_doubles_its_error(
    start_sitl, tmp_path: Path
) -> None:
    """Attitude setpoints (the default), 1x wall clock, through the relay: clean, then with
    10 % loss and 20 +- 10 ms delay each way."""
    clean = _realtime_helix(start_sitl, tmp_path, "clean", "attitude")
    timing = clean["timing"]
    # Deadline misses are counted; their rate on a quiet machine is bench/bench_realtime.py's.
    # Each stretch of them is logged (flight time, periods), all of them when under 100.
    stretches = timing["deadline_miss_events"]
    assert all(0.0 <= t <= 20.0 + 0.02 and periods >= 1 for t, periods in stretches)  # 20 s flown
    if len(stretches) < 100:
        assert sum(periods for _, periods in stretches) == timing["deadline_misses"]
    assert timing["steps"] >= 0.75 * 20.0 * 100.0  # most periods ran, even on a loaded machine
    assert clean["rmse_m"]["3d"] <= 0.25
    # That a step follows each sample at once (the loop is locked to the state stream) is
    # tests/offboard/test_realtime_loop.py's, on a scripted clock; how soon, on this
    # machine, bench/bench_latency.py's and bench/bench_realtime.py's.
    lossy = _realtime_helix(start_sitl, tmp_path, "lossy", "attitude",
                            ["--loss", "0.1", "--delay-ms", "20", "--jitter-ms", "10"])  # fmt: skip
    print(f"real time, attitude setpoints, 20 s helix: clean {clean['rmse_m']['3d']:.4f} m "
          f"(deadline misses {timing['deadline_misses']} of {timing['steps']}), "
          f"10 % loss + 20 +- 10 ms each way {lossy['rmse_m']['3d']:.4f} m")  # fmt: skip
    assert (
        lossy["relay"]["uplink"]["dropped_loss"] > 100
        and lossy["relay"]["downlink"]["dropped_loss"] > 100
    )
    assert lossy["rmse_m"]["3d"] <= 2.0 * clean["rmse_m"]["3d"]
