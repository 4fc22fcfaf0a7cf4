"""Attitude setpoints with their body rates sent (SET_ATTITUDE_TARGET type_mask 0) or
ignored (7), flown on the bundled SITL, which reads them as PX4 does: sent, they are a
rate setpoint racing the attitude controller's (docs/sitl-vehicle.md, "OFFBOARD").
Rates mode flown once beside them, for scale. The figures of docs/controller-parameters.md.

    python bench/attitude_body_rates.py [--mission helix-sih] [--duration S] [--sensor-noise]
        [--inner-loop-file FILE]

Each flight is ``run_with_sitl`` in lockstep (deterministic) with the PX4 profile's
``attitude_body_rates`` set each way. Prints the 3D RMSE against the truth, after the
first 10 s too, and with sensor noise against the estimate. ``--inner-loop-file``: fly
with that ``inner_loop`` section (``flmpc identify``'s output) instead of the airframe's.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path

import offboard.process
from mission.config import mission_path
from mission.sitl_run import run_with_sitl
from offboard.autopilot import PX4


def fly(mission: str, mode: str, body_rates: bool, args: argparse.Namespace) -> str:
    profile = dataclasses.replace(PX4, attitude_body_rates=body_rates)
    offboard.process.profile_for = lambda _autopilot: profile  # the bundled SITL reports PX4
    with tempfile.TemporaryDirectory() as tmp:
        if args.inner_loop_file is not None:
            text = mission_path(mission).read_text()
            mission = str(Path(tmp) / "mission.yaml")
            Path(mission).write_text(f"{text}\ninner_loop_file: {args.inner_loop_file.resolve()}\n")
        code, summary = run_with_sitl(
            mission, Path(tmp) / "run", setpoint_mode=mode, duration_s=args.duration,
            sensor_noise=args.sensor_noise,
        )  # fmt: skip
    line = (f"exit {int(code)}, 3D RMSE {summary['rmse_m']['3d']:.4f} m, "
            f"after 10 s {summary['rmse_after_10s_m']['3d']:.4f} m")  # fmt: skip
    if args.sensor_noise:
        line += f", against the estimate {summary['estimate_rmse_m']['3d']:.4f} m"
    return line


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mission", default="helix-sih")
    parser.add_argument("--duration", type=float)
    parser.add_argument("--sensor-noise", action="store_true")
    parser.add_argument("--inner-loop-file", type=Path)
    args = parser.parse_args()
    for mode, body_rates, label in (
        ("attitude", True, "attitude, body rates sent (type_mask 0)"),
        ("attitude", False, "attitude, body rates ignored (type_mask 7)"),
        ("rates", True, "rates"),
    ):
        print(f"{label}: {fly(args.mission, mode, body_rates, args)}", flush=True)


if __name__ == "__main__":
    main()
