"""The ArduPilot sequence on the scripted ArduCopter (tests/helpers/ardupilot_vehicle.py)
doing what the measured SITL does, in real time: a cold start (no position for
``--ekf-gps`` s, 42 on the SITL), MOT_THST_HOVER at its 0.390 default with a true hover
of 0.364, the angle boost on. Prints the exit code, the time from the start to the
GUIDED flight, the takeoff overshoot and the hover thrust figures against the truth;
``--guard-trip low|high`` forces a tracking-guard trip near the ground or at height and
prints how the flight ended. Takes the EKF's wait plus about 10 s plus ``--duration``.

    python bench/bench_ardupilot_scripted.py                     # cold start, 42 s
    python bench/bench_ardupilot_scripted.py --ekf-gps 0 --guard-trip low
    python bench/bench_ardupilot_scripted.py --ekf-gps 0 --guard-trip high
    python bench/bench_ardupilot_scripted.py --ekf-gps 0 --airframe sih-quadx   # a 1 kg file on it
    python bench/bench_ardupilot_scripted.py --ekf-gps 0 --mot-thst-hover 0.364 # learned before
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # the scripted vehicle lives with the tests
    sys.path.insert(0, str(REPO))

from mission.airframes import controller_model, load_airframe  # noqa: E402
from mission.config import load_mission  # noqa: E402
from mission.offboard_run import run_offboard  # noqa: E402
from tests.helpers.ardupilot_vehicle import ArduCopterLike  # noqa: E402
from tests.helpers.fixed_pilot import FixedAttitudePilot  # noqa: E402
from tests.helpers.ports import free_udp_ports  # noqa: E402

TAKEOFF_M = 1.5
TRUE_HOVER = 0.364  # the measured SITL's learned MOT_THST_HOVER


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ekf-gps", type=float, default=42.0, metavar="S")
    parser.add_argument("--duration", type=float, default=20.0, metavar="S")
    parser.add_argument("--guard-trip", choices=("low", "high"))
    parser.add_argument(
        "--airframe",
        default="ardupilot-quad",
        help="the controller's (the vehicle's true hover stays 0.364)",
    )
    parser.add_argument(
        "--mot-thst-hover",
        type=float,
        default=0.390,
        metavar="H",
        help="MOT_THST_HOVER at the start (0.390: the SITL's default, not learned)",
    )
    args = parser.parse_args()
    (port,) = free_udp_ports(1)
    out = Path(tempfile.mkdtemp(prefix="bench-ardupilot-"))
    guard_m = {"low": 1.3, "high": 0.5}.get(args.guard_trip or "", 5.0)
    (out / "mission.yaml").write_text(f"""name: bench-ardupilot-hover
airframe: {args.airframe}
duration_s: {args.duration}
connect: udpin://127.0.0.1:{port}
start: {{takeoff_altitude_m: {TAKEOFF_M}}}
safety: {{max_tracking_error_m: {guard_m}}}
trajectory: {{kind: waypoint, target_m: [0.0, 0.0, 0.0]}}
""")
    mission = load_mission(out / "mission.yaml")
    file_hover = controller_model(load_airframe(args.airframe)).hover_thrust_normalized
    pilot = None
    if args.guard_trip == "low":  # sinks from the takeoff height: the guard at 0.2 m
        pilot = lambda s: FixedAttitudePilot(s, 0.0, 0.7 * TRUE_HOVER, file_hover)  # noqa: E731
    elif args.guard_trip == "high":  # tilted 15 deg at hover thrust: drifts away at height
        pilot = lambda s: FixedAttitudePilot(s, math.radians(15.0), TRUE_HOVER, file_hover)  # noqa: E731
    vehicle = ArduCopterLike(port, guid_options=8, hover_thrust=TRUE_HOVER, mot_thst_hover=args.mot_thst_hover,
                             ekf_gps_s=args.ekf_gps).start()  # fmt: skip
    wall0 = time.monotonic()
    said: list[str] = []

    def say(text: str) -> None:
        said.append(text)
        print(f"  [{time.monotonic() - wall0:6.1f} s] {text}")

    try:
        code, summary, _ = run_offboard(mission, mission.connect, out / "run", say=say,
                                        lockstep=False, pilot_factory=pilot)  # fmt: skip
        wall = time.monotonic() - wall0
    finally:
        vehicle.stop()
    t0 = summary["timing"]["offboard_t0_s"]
    kinds = [e for _, e in vehicle.events]
    print(f"exit {int(code)}; wall {wall:.1f} s; vehicle events {kinds}")
    print(f"start to GUIDED flight (vehicle time = its wall clock since start): {t0:.1f} s"
          if t0 is not None else "no GUIDED flight")  # fmt: skip
    # the takeoff's overshoot, and any transient of the flight's start (a hover thrust off)
    print(f"takeoff overshoot (highest above {TAKEOFF_M} m, whole run): "
          f"{vehicle.max_height_m - TAKEOFF_M:+.3f} m")  # fmt: skip
    print(f"end: armed {vehicle.armed}, height {vehicle.height_m():.2f} m, mode {vehicle.mode}")
    hover = summary["hover_thrust"]
    print("hover thrust:", json.dumps({k: hover[k] for k in (
        "file", "vehicle_reads", "vehicle_trusted", "start", "estimated", "estimated_at_10s")}),
        f"truth {TRUE_HOVER}")  # fmt: skip
    if hover["estimated"] is not None:
        print(f"estimated against the truth: {100.0 * (hover['estimated'] - TRUE_HOVER) / TRUE_HOVER:+.2f} %; "
              f"the file's {100.0 * (file_hover - TRUE_HOVER) / TRUE_HOVER:+.2f} %; MOT_THST_HOVER read "
              f"{100.0 * (hover['vehicle_reads'][0] - TRUE_HOVER) / TRUE_HOVER:+.2f} %")  # fmt: skip
    print(f"run directory: {out / 'run'}")


if __name__ == "__main__":
    main()
