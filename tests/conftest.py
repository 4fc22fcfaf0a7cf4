"""The suite's layers, as markers (``pyproject.toml``): ``integration`` (processes or
sockets talking MAVLink over loopback UDP), ``compat`` (independent clients: MAVSDK,
MAVProxy), and ``unit`` for everything else (pure functions and classes in process), so
that ``python -m pytest -m unit`` runs the fast layer alone."""

from __future__ import annotations

import compileall
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("offboard", "sitl_plant", "mission")

OUTER_LAYERS = ("integration", "compat")
# The files that take the most wall time, longest first (an idle run's per-file sums,
# 2026-12-24: real-time flights, campaigns, fuzzed and bench flights). Collected first, and with
# ``--no-loadscope-reorder`` (pyproject.toml; xdist otherwise orders files by their number
# of tests, which put the one-test real-time file last) the workers start them first:
# the tail is then short files, not one of these alone while the other cores idle.
LONGEST_FILES = (
    "test_ardupilot_as_measured.py", "test_link_faults.py", "test_campaign_run.py",
    "test_benches.py", "test_link_realtime.py", "test_identify_and_lag.py",
    "test_baseline_on_estimate.py", "test_ardupilot_sequence.py", "test_bench_flights.py",
    "test_sitl_gcs.py", "test_fuzz.py", "test_sitl_pilot_and_failures.py",
    "test_sitl_mavsdk_mission.py", "test_model_mismatch.py", "test_sim_paper_runs.py",
    "test_sitl_mavproxy.py", "test_navigator.py", "test_link_fuzz.py",
    "test_sitl_mavsdk_pilot.py", "test_link_delay_inprocess.py",
    "test_vehicle_sensor_noise.py", "test_baseline_comparison.py",
    "test_identify_ardupilot.py", "test_nmpc.py", "test_estimator.py", "test_signing.py",
)  # fmt: skip


def pytest_configure(config: pytest.Config) -> None:
    """The packages' bytecode, compiled once before the workers start. The suite starts
    hundreds of Python processes (SITLs, CLIs, benches); with ``PYTHONDONTWRITEBYTECODE``
    set (as on some CI images) each would compile the packages from source again, about
    0.25 CPU s apiece. Python still reads bytecode it finds, whatever that variable says.
    For the same reason pytest is let write its assertion-rewritten test modules: without
    that each worker rewrote all of them at every run (4 CPU s of its 6.7 s collection)."""
    sys.dont_write_bytecode = False
    if not hasattr(config, "workerinput"):  # the controller, not each xdist worker
        for package in PACKAGES:
            compileall.compile_dir(REPO / package, quiet=1)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if not any(item.get_closest_marker(layer) for layer in OUTER_LAYERS):
            item.add_marker(pytest.mark.unit)
    rank = {name: i for i, name in enumerate(LONGEST_FILES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONGEST_FILES)))  # stable
