"""``flmpc run helix-sih --sensor-noise`` as issue 16 measures it: the SITL's estimate
against its truth over the OFFBOARD flight, per axis, beside the PX4 SIH helix capture's,
and the tracking against the truth and against the estimate, for the FL-MPC in attitude
and rates setpoints and the PX4-style baseline (``--controller px4-position``).

    python bench/estimate_vs_truth.py [--mission helix-sih] [--seed N] [--flights attitude,rates,baseline]

Each flight is ``run_with_sitl`` in lockstep (deterministic for a seed, the SITL's default
seed 0 unless ``--seed``). The estimate's figures come from the truth log's estimate
columns (``est_*``), sampled at the log's 100 Hz, over the samples in OFFBOARD.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # the capture's analysis lives with the tests
    sys.path.insert(0, str(REPO))

from mission.sitl_run import run_with_sitl  # noqa: E402
from sitl_plant.truth_log import read_truth_log  # noqa: E402
from tests.helpers.estimate_errors import EstimateErrors, capture_errors, estimate_errors  # noqa: E402

PX4_MAIN_OFFBOARD = 6
FLIGHTS = {  # name -> (setpoint mode, controller)
    "attitude": ("attitude", "flmpc"),
    "rates": ("rates", "flmpc"),
    "baseline": (None, "px4-position"),
}


def describe(e: EstimateErrors) -> str:
    def fmt(v: tuple[float, float, float]) -> str:
        return " / ".join(f"{x:.3f}" for x in v)

    return (
        f"position std {fmt(e.position_std_m)} m, velocity RMS {fmt(e.velocity_rms_m_s)} m/s, "
        f"position 1/e {fmt(e.position_tau_s)} s"
    )


def fly(mission: str, name: str, seed: int | None) -> str:
    mode, controller = FLIGHTS[name]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        code, summary = run_with_sitl(
            mission,
            out,
            setpoint_mode=mode,
            controller=controller,
            sensor_noise=True,
            seed=seed,
            land_at_end=False,
        )
        log = read_truth_log(out / "truth.csv")
    offboard = log["custom_main"] == PX4_MAIN_OFFBOARD
    period = float(np.median(np.diff(log["t_s"])))
    errors = estimate_errors(
        period,
        (log["est_pos_ned_m"] - log["pos_ned_m"])[offboard],
        (log["est_vel_ned_m_s"] - log["vel_ned_m_s"])[offboard],
    )
    return (
        f"exit {int(code)}, 3D RMSE against the truth {summary['rmse_m']['3d']:.3f} m, "
        f"against the estimate {summary['estimate_rmse_m']['3d']:.3f} m; estimate - truth: "
        f"{describe(errors)}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mission", default="helix-sih")
    parser.add_argument("--seed", type=int)
    parser.add_argument("--flights", default="attitude,rates,baseline")
    args = parser.parse_args()
    names = args.flights.split(",")
    unknown = [n for n in names if n not in FLIGHTS]
    if unknown:
        parser.error(f"--flights: unknown {unknown}, expected some of {sorted(FLIGHTS)}")
    print(f"PX4 SIH capture, estimate - truth: {describe(capture_errors())}", flush=True)
    for name in names:
        print(f"{name}: {fly(args.mission, name, args.seed)}", flush=True)


if __name__ == "__main__":
    main()
