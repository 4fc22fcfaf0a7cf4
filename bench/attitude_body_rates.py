"""Attitude setpoints with their body rates sent (SET_ATTITUDE_TARGET type_mask 0) or
ignored (7), flown on the bundled SITL, which reads them as PX4 does: sent, they are a
rate setpoint racing the attitude controller's (docs/sitl-vehicle.md, "OFFBOARD").
Rates mode flown once beside them, for scale. The figures of docs/controller-parameters.md.

    python bench/attitude_body_rates.py [--mission helix-sih] [--duration S] [--sensor-noise]
        [--inner-loop-file FILE]
    python bench/attitude_body_rates.py --autopilot ardupilot [--mission helix-sih] [--duration S]

Each flight is ``run_with_sitl`` in lockstep (deterministic) with the PX4 profile's
``attitude_body_rates`` set each way. Prints the 3D RMSE against the truth, after the
first 10 s too, and with sensor noise against the estimate. ``--inner-loop-file``: fly
with that ``inner_loop`` section (``flmpc identify``'s output) instead of the airframe's.

``--autopilot ardupilot`` flies the ArduPilot profile each way on the scripted ArduCopter
(``tests/helpers/ardupilot_vehicle.py``: GUIDED advances its attitude target by the body
rates between messages, as ArduCopter's ``input_quaternion``), in real time, thrust
setpoints (GUID_OPTIONS 8), its true hover thrust the airframe's; RMSE against its state.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # the scripted ArduCopter lives with the tests
    sys.path.insert(0, str(REPO))

import offboard.process  # noqa: E402
from mission.airframes import controller_model, load_airframe  # noqa: E402
from mission.config import load_mission, mission_path  # noqa: E402
from mission.offboard_run import run_offboard  # noqa: E402
from mission.sitl_run import run_with_sitl  # noqa: E402
from offboard.autopilot import ARDUPILOT, PX4  # noqa: E402
from tests.helpers.ardupilot_vehicle import ArduCopterLike  # noqa: E402
from tests.helpers.ports import free_udp_ports  # noqa: E402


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
            sensor_noise=args.sensor_noise, land_at_end=False,
        )  # fmt: skip
    line = (f"exit {int(code)}, 3D RMSE {summary['rmse_m']['3d']:.4f} m, "
            f"after 10 s {summary['rmse_after_10s_m']['3d']:.4f} m")  # fmt: skip
    if args.sensor_noise:
        line += f", against the estimate {summary['estimate_rmse_m']['3d']:.4f} m"
    return line


def fly_ardupilot(mission: str, mode: str, body_rates: bool, args: argparse.Namespace) -> str:
    profile = dataclasses.replace(ARDUPILOT, attitude_body_rates=body_rates)
    offboard.process.profile_for = lambda _autopilot: profile
    (port,) = free_udp_ports(1)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "mission.yaml"
        path.write_text(f"{mission_path(mission).read_text()}\nconnect: udpin://127.0.0.1:{port}\n")
        loaded = load_mission(path)
        hover = controller_model(load_airframe(loaded.airframe)).hover_thrust_normalized
        vehicle = ArduCopterLike(port, guid_options=8, hover_thrust=hover).start()
        try:
            code, summary, _ = run_offboard(
                loaded, loaded.connect, Path(tmp) / "run", setpoint_mode=mode,
                duration_s=args.duration, lockstep=False, say=lambda _text: None, land_at_end=False,
            )  # fmt: skip
        finally:
            vehicle.stop()
    masks = sorted({sp.type_mask for sp in vehicle.setpoints})
    return (f"exit {int(code)}, type_mask {masks}, 3D RMSE {summary['rmse_m']['3d']:.4f} m, "
            f"after 10 s {summary['rmse_after_10s_m']['3d']:.4f} m")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mission", default="helix-sih")
    parser.add_argument("--duration", type=float)
    parser.add_argument("--sensor-noise", action="store_true")
    parser.add_argument("--inner-loop-file", type=Path)
    parser.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    args = parser.parse_args()
    if args.autopilot == "ardupilot":
        for body_rates, label in ((True, "sent (type_mask 0)"), (False, "ignored (type_mask 7)")):
            line = fly_ardupilot(args.mission, "attitude", body_rates, args)
            print(f"ardupilot, attitude, body rates {label}: {line}", flush=True)
        return
    for mode, body_rates, label in (
        ("attitude", True, "attitude, body rates sent (type_mask 0)"),
        ("attitude", False, "attitude, body rates ignored (type_mask 7)"),
        ("rates", True, "rates"),
    ):
        print(f"{label}: {fly(args.mission, mode, body_rates, args)}", flush=True)


if __name__ == "__main__":
    main()
