"""Telemetry received -> setpoint sent latency of the offboard process (decode the
datagram, estimate, controller, setpoint, encode, send), over lockstep flights of the
helix on the bundled SITL, per setpoint mode (``flmpc run``'s link: unused streams off).

    python bench/bench_latency.py [--duration S] [--repeats N] [--modes attitude,torque]

Prints, per mode, the median and p99 over all steps of all runs, the runs' medians (their
spread shows the machine's noise), and the share of the latency that is the controller's
own step (``FLMPCController.update``, measured in process on the same states right after,
the baseline): the rest is the MAVLink and process overhead. Targets (issue): median
<= 0.5 ms, p99 <= 2 ms.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from mission.airframes import controller_model, load_airframe  # noqa: E402
from mission.config import load_mission  # noqa: E402
from mission.runs import read_run  # noqa: E402
from mission.sitl_run import run_with_sitl  # noqa: E402
from mission.trajectory_specs import build_trajectory  # noqa: E402
from offboard.controller import FLMPCController  # noqa: E402
from offboard.rotations import rotmat_from_euler_zyx, rotmat_to_quat  # noqa: E402
from offboard.state import VehicleState  # noqa: E402


def controller_step_ms(series: dict[str, np.ndarray], inner_loop: bool) -> np.ndarray:
    """The controller alone, timed in process on the flight's own states taken back into
    the trajectory's frame (the flight was relative to its start pose)."""
    mission = load_mission("helix")
    model = controller_model(load_airframe(mission.airframe))
    law = FLMPCController(model, mission.controller, build_trajectory(mission.trajectory, 100.0),
                          inner_loop=inner_loop)  # fmt: skip
    pos0, yaw0 = series["pos_m"][0], float(series["euler_rad"][0, 2])
    back = rotmat_from_euler_zyx(0.0, 0.0, -yaw0)
    out = []
    for k, t in enumerate(series["t_s"]):
        roll, pitch, yaw = series["euler_rad"][k]
        q = rotmat_to_quat(rotmat_from_euler_zyx(roll, pitch, yaw - yaw0))
        state = VehicleState(float(t), back @ (series["pos_m"][k] - pos0), back @ series["vel_m_s"][k], q,
                             series["rates_rad_s"][k])  # fmt: skip
        start = time.perf_counter()
        law.update(state)
        out.append(time.perf_counter() - start)
    return 1e3 * np.asarray(out)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--modes", default="attitude,torque")
    args = parser.parse_args()
    worst = 0
    for mode in args.modes.split(","):
        pooled, run_medians, law = [], [], []
        for _ in range(args.repeats):
            with tempfile.TemporaryDirectory() as tmp:
                out = Path(tmp)
                code, _ = run_with_sitl(
                    "helix", out, setpoint_mode=mode, duration_s=args.duration, land_at_end=False
                )
                worst = max(worst, int(code))
                series, _ = read_run(out)
            lat = 1e3 * np.asarray(series["latency_s"])
            pooled.append(lat)
            run_medians.append(float(np.median(lat)))
            law.append(controller_step_ms(series, inner_loop=mode != "torque"))
        lat, step = np.concatenate(pooled), np.concatenate(law)
        print(f"{mode:<9} {lat.size} steps in {args.repeats} runs: telemetry->setpoint median "
              f"{np.median(lat):.3f} ms, p99 {np.percentile(lat, 99):.3f} ms, max {lat.max():.3f} ms "
              f"(run medians {', '.join(f'{m:.3f}' for m in run_medians)}); controller step alone "
              f"median {np.median(step):.3f} ms = {np.median(step) / np.median(lat):.0%} of the "
              f"latency")  # fmt: skip
    return worst


if __name__ == "__main__":
    sys.exit(main())
