"""``flmpc sitl``: run the bundled SITL vehicle as a PX4 SITL stand-in on UDP.

The vehicle (``sitl_plant.vehicle.Vehicle``) flies the chosen airframe in the chosen
wind; ``sitl_plant.mavlink.server.SitlServer`` puts it on MAVLink like PX4 SITL
(api link to 14540 + N, ground station link to 14550). MAVSDK, QGroundControl, MAVProxy
and the flmpc offboard process connect to it as they would to PX4.

Examples::

    flmpc sitl                                  # real time, instance 0, ports as PX4
    flmpc sitl --lockstep --truth-log truth.csv # lockstep with the offboard process
    python -m mission.sitl_launch --instance 2 --speed 2 --duration 60

Wind is given in the z-up world frame like in mission files (``constant:x,y,z`` in
m/s^2, or a YAML file holding a mission's ``wind:`` section or a whole mission) and
converted to the vehicle's NED through ``offboard.frames``, the one frame module.

MAVLink 2 signing: ``--signing-key-file PATH``, ``--signing-key-env NAME`` or
``$FLMPC_SIGNING_KEY`` (``mission.signing``, ``docs/signing.md``); the key never appears
on the command line nor in anything printed.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import Any

from mission.schema import ConfigError
from mission.signing import (
    add_signing_arguments,
    signing_key_from_args,
    start_timestamp,
    write_timestamp_file,
)

DEFAULT_AIRFRAME = "sih-quadx"
DEFAULT_HOME = (47.397743, 8.545594, 489.4)  # PX4 SIH's default location
MIN_CONTROL_RATE_HZ = 250.0  # the vehicle's lower bound
REALTIME_STEP_S = 0.004  # vehicle advance per real-time step (a multiple of the tick)
DEFAULT_LOCKSTEP_PERIOD_S = 0.01  # vehicle advance per lockstep tick
# Without --sensor-noise / --no-sensor-noise, "1" turns sensor noise on and "0" off (unset:
# the airframe's SIM_SENS_NOISE): how a caller that starts the SITL as a child process
# (``flmpc run``) can choose it without a command-line option of its own.
SENSOR_NOISE_ENV = "FLMPC_SITL_SENSOR_NOISE"


def add_sitl_parser(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``sitl`` subcommand (its handler is ``run_sitl``)."""
    p = subparsers.add_parser(
        "sitl",
        help="run the bundled SITL vehicle on MAVLink/UDP, as PX4 SITL",
        description="Run the SITL vehicle as a PX4 SITL stand-in: MAVLink 2 to HOST:14540+N "
        "(offboard API) and HOST:14550 (ground station), system id N+1.",
    )
    _add_sitl_arguments(p)
    p.set_defaults(handler=run_sitl)


def _add_sitl_arguments(p: argparse.ArgumentParser) -> None:
    _add_vehicle_arguments(
        p.add_argument_group(
            "the vehicle", "what is flown: the airframe, its world and its parameters"
        )
    )
    _add_port_arguments(
        p.add_argument_group(
            "links", "the offboard API and ground station links (PX4 SITL's ports)"
        )
    )
    _add_clock_arguments(p.add_argument_group("clock", "how simulated time advances"))
    _add_record_arguments(p.add_argument_group("records", "what is written beside the flight"))
    add_signing_arguments(p)


def _add_vehicle_arguments(g: argparse._ArgumentGroup) -> None:
    g.add_argument(
        "--airframe",
        default=DEFAULT_AIRFRAME,
        metavar="NAME_OR_FILE",
        help=f"bundled airframe or YAML file (default {DEFAULT_AIRFRAME})",
    )
    g.add_argument(
        "--wind",
        metavar="SPEC",
        help="'constant:x,y,z' (m/s^2, z-up world) or a mission-style YAML file",
    )
    g.add_argument(
        "--seed",
        type=int,
        metavar="N",
        help="seed of the vehicle and of gusty wind (default: the wind file's, 0)",
    )
    g.add_argument(
        "--sensor-noise",
        dest="sensor_noise",
        action="store_true",
        default=None,
        help="PX4 SIH's sensor noise and an EKF2-like estimator: the loops and the telemetry "
        "use the estimate (docs/sitl-vehicle.md; default: the airframe's SIM_SENS_NOISE, 0; "
        f"also ${SENSOR_NOISE_ENV}=1)",
    )
    g.add_argument(
        "--no-sensor-noise",
        dest="sensor_noise",
        action="store_false",
        help="the true state for the loops and the telemetry, whatever the airframe sets",
    )
    g.add_argument(
        "--home",
        metavar="LAT,LON,ALT",
        help="origin: deg, deg, m AMSL (default PX4 SIH's: 47.397743,8.545594,489.4)",
    )
    g.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="set a vehicle parameter at start (repeatable)")  # fmt: skip
    g.add_argument(
        "--accept-actuator-setpoints",
        action="store_true",
        help="take SET_ACTUATOR_CONTROL_TARGET (torque setpoints; 'flmpc run' asks for it in "
        "torque mode), which PX4 1.14 and later ignore, as this SITL does without it",
    )


def _add_port_arguments(g: argparse._ArgumentGroup) -> None:
    g.add_argument("--host", default="127.0.0.1", help="address of the peers (default 127.0.0.1)")
    g.add_argument(
        "--instance",
        type=int,
        default=0,
        metavar="N",
        help="PX4 instance: ports shifted by N, system id N+1 (default 0)",
    )
    g.add_argument(
        "--api-port",
        type=int,
        metavar="PORT",
        help="remote port of the offboard API link (default 14540+N)",
    )
    g.add_argument(
        "--gcs-port",
        type=int,
        metavar="PORT",
        help="remote port of the ground station link (default 14550)",
    )
    g.add_argument(
        "--api-local-port",
        type=int,
        metavar="PORT",
        help="local port of the API link (default 14580+N; 0: any)",
    )
    g.add_argument(
        "--gcs-local-port",
        type=int,
        metavar="PORT",
        help="local port of the ground station link (default 18570+N; 0: any)",
    )
    g.add_argument("--no-gcs", action="store_true", help="open no ground station link")


def _add_clock_arguments(g: argparse._ArgumentGroup) -> None:
    g.add_argument(
        "--lockstep",
        action="store_true",
        help="advance only when the API peer has answered each tick (docs/lockstep.md)",
    )
    g.add_argument(
        "--lockstep-period",
        type=float,
        default=DEFAULT_LOCKSTEP_PERIOD_S,
        metavar="S",
        help="simulated time per lockstep tick (default 0.01)",
    )
    g.add_argument(
        "--lockstep-timeout",
        type=float,
        default=2.0,
        metavar="S",
        help="wall time to wait for an answer before advancing anyway (default 2)",
    )
    g.add_argument(
        "--lockstep-spin",
        type=float,
        default=0.0,
        metavar="S",
        help="look for the answer without sleeping this long first (default 0: sleep at "
        "once); on a machine of its own a fraction of a millisecond saves the wake-ups",
    )
    g.add_argument(
        "--speed",
        type=float,
        default=1.0,
        metavar="X",
        help="real time: simulated seconds per wall second (default 1)",
    )
    g.add_argument(
        "--physics-rate",
        type=float,
        default=1000.0,
        metavar="HZ",
        help="RK4 rate of the physics (default 1000)",
    )
    g.add_argument(
        "--control-rate",
        type=float,
        metavar="HZ",
        help="autopilot inner-loop rate (default: 250, or the lowest rate >= 250 "
        "that divides the physics rate and the lockstep period)",
    )
    g.add_argument(
        "--duration",
        type=float,
        metavar="S",
        help="stop after this simulated time (default: run until stopped)",
    )


def _add_record_arguments(g: argparse._ArgumentGroup) -> None:
    g.add_argument("--truth-log", type=Path, metavar="PATH", help="CSV of the true state")
    g.add_argument(
        "--counters-file",
        type=Path,
        metavar="PATH",
        help="at exit, write the wire counters (drops, signing, lockstep) there as JSON",
    )


# ---------------------------------------------------------------------------------------
# Argument parsing helpers (each raises ConfigError naming the option)
# ---------------------------------------------------------------------------------------


def parse_home(text: str | None) -> tuple[float, float, float]:
    """``LAT,LON,ALT`` (deg, deg, m AMSL)."""
    if text is None:
        return DEFAULT_HOME
    parts = text.split(",")
    try:
        lat, lon, alt = (float(x) for x in parts)
    except ValueError:
        raise ConfigError("--home", text, "LAT,LON,ALT: three numbers") from None
    if not (-90.0 < lat < 90.0 and -180.0 <= lon <= 180.0 and -500.0 < alt < 9000.0):
        raise ConfigError("--home", text, "|lat| < 90 deg, |lon| <= 180 deg, -500 < alt < 9000 m")
    return lat, lon, alt


def parse_wind(text: str | None, seed: int | None = None) -> Any:
    """The vehicle's wind model (NED) from ``--wind`` (z-up world, see the module doc)."""
    import numpy as np

    from offboard import frames
    from sitl_plant.wind import ConstantWind, NoWind

    if text is None:
        return NoWind()
    if text.startswith("constant:"):
        try:
            values = [float(x) for x in text[len("constant:") :].split(",")]
        except ValueError:
            values = []
        if len(values) != 3 or not all(math.isfinite(v) for v in values):
            raise ConfigError("--wind", text, "constant:x,y,z with three numbers (m/s^2, z-up)")
        return ConstantWind(tuple(float(v) for v in frames.enu_to_ned(np.array(values))))
    from dataclasses import replace

    from mission.config import WindSpec, wind_model_ned
    from mission.schema import build, read_yaml

    path = Path(text)
    if not path.is_file():
        raise ConfigError("--wind", text, "constant:x,y,z or an existing YAML file")
    data = read_yaml(path)
    if isinstance(data, dict) and "wind" in data:
        spec = build(WindSpec, data["wind"], key="wind", source=str(path))
    else:
        spec = build(WindSpec, data, source=str(path))
    if seed is not None:
        spec = replace(spec, gust_seed=seed)
    return wind_model_ned(spec)


def parse_params(items: Sequence[str]) -> dict[str, float | int]:
    """``NAME=VALUE`` strings; integers stay integers."""
    out: dict[str, float | int] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise ConfigError("--param", item, "NAME=VALUE")
        try:
            out[name.strip()] = int(value)
        except ValueError:
            try:
                out[name.strip()] = float(value)
            except ValueError:
                raise ConfigError("--param", item, "NAME=VALUE with a number") from None
    return out


def choose_control_rate(
    physics_rate_hz: float, step_s: float, requested_hz: float | None = None
) -> float:
    """The vehicle's inner-loop rate: ``requested_hz`` if given, else the lowest rate of at
    least 250 Hz that divides ``physics_rate_hz``. The loops tick on their own grid
    (``Vehicle.step``), so the lockstep period need only be whole physics steps."""

    def whole(x: float) -> bool:
        return x >= 1.0 - 1e-9 and abs(x - round(x)) < 1e-6

    if not whole(step_s * physics_rate_hz):
        raise ConfigError(
            "--lockstep-period", step_s, f"a multiple of the physics step 1/{physics_rate_hz:g} s"
        )
    if requested_hz is not None:
        if not (requested_hz >= MIN_CONTROL_RATE_HZ and whole(physics_rate_hz / requested_hz)):
            raise ConfigError(
                "--control-rate", requested_hz, f">= 250 Hz and dividing the physics rate "
                f"{physics_rate_hz:g} Hz",
            )  # fmt: skip
        return requested_hz
    divisor = math.floor(physics_rate_hz / MIN_CONTROL_RATE_HZ + 1e-9)
    if divisor < 1:
        raise ConfigError("--physics-rate", physics_rate_hz, f">= {MIN_CONTROL_RATE_HZ:g} Hz")
    return physics_rate_hz / divisor


# ---------------------------------------------------------------------------------------
# Running
# ---------------------------------------------------------------------------------------


def build_sitl(args: argparse.Namespace) -> tuple[Any, Any]:
    """The ``(vehicle, server)`` pair ``args`` describes (sockets bound, not yet serving)."""
    from mission.airframes import load_airframe
    from sitl_plant.mavlink.server import SitlServer
    from sitl_plant.vehicle import Vehicle

    _check_ranges(args)
    airframe = load_airframe(args.airframe)
    home = parse_home(args.home)
    wind = parse_wind(args.wind, args.seed)
    params = parse_params(args.param)
    params.setdefault("MAV_SYS_ID", args.instance + 1)
    sensor_noise = _sensor_noise_choice(args)
    step_s = args.lockstep_period if args.lockstep else REALTIME_STEP_S
    control_rate = choose_control_rate(args.physics_rate, step_s, args.control_rate)
    config = _wire_config(args, control_rate)
    vehicle = Vehicle(
        airframe,
        wind=wind,
        home_lat_deg=home[0],
        home_lon_deg=home[1],
        home_alt_m=home[2],
        physics_rate_hz=args.physics_rate,
        control_rate_hz=control_rate,
        params=params,
        truth_log_path=args.truth_log,
        seed=0 if args.seed is None else args.seed,
        sensor_noise=sensor_noise,
        accept_actuator_setpoints=args.accept_actuator_setpoints,
    )
    try:
        server = SitlServer(vehicle, config)
    except BaseException:
        vehicle.close()
        raise
    return vehicle, server


def _check_ranges(args: argparse.Namespace) -> None:
    if not 0 <= args.instance <= 249:
        raise ConfigError("--instance", args.instance, "0 to 249 (system id = instance + 1)")
    if not 100.0 <= args.physics_rate <= 10000.0:
        raise ConfigError("--physics-rate", args.physics_rate, "100 to 10000 Hz")
    if not args.speed > 0:
        raise ConfigError("--speed", args.speed, "a positive factor")
    if args.duration is not None and not args.duration > 0:
        raise ConfigError("--duration", args.duration, "a positive number of seconds")
    if not args.lockstep_period > 0:
        raise ConfigError("--lockstep-period", args.lockstep_period, "a positive number of seconds")


def _sensor_noise_choice(args: argparse.Namespace) -> bool | None:
    """``--sensor-noise`` / ``--no-sensor-noise``, else the environment's; None: the
    airframe's own."""
    chosen = getattr(args, "sensor_noise", None)
    if chosen is not None:
        return bool(chosen)
    env = os.environ.get(SENSOR_NOISE_ENV, "")
    if env not in ("", "0", "1"):
        raise ConfigError(f"${SENSOR_NOISE_ENV}", env, "0 or 1")
    return {"1": True, "0": False}.get(env)


def _wire_config(args: argparse.Namespace, control_rate_hz: float) -> Any:
    from sitl_plant.mavlink.config import SitlWireConfig

    # real time: the smallest whole number of control ticks of at least REALTIME_STEP_S
    ticks = max(1, math.ceil(REALTIME_STEP_S * control_rate_hz - 1e-9))
    key = signing_key_from_args(args)
    timestamp_file = getattr(args, "signing_timestamp_file", None)
    if timestamp_file is not None and key is None:
        raise ConfigError("--signing-timestamp-file", str(timestamp_file), "a signing key as well")
    args.signing_origin = None if key is None else key.origin  # for the start line only
    return SitlWireConfig(
        host=args.host,
        instance=args.instance,
        api_port=args.api_port,
        gcs_port=args.gcs_port,
        api_local_port=args.api_local_port,
        gcs_local_port=args.gcs_local_port,
        gcs_enabled=not args.no_gcs,
        lockstep=args.lockstep,
        lockstep_period_s=args.lockstep_period,
        lockstep_timeout_s=args.lockstep_timeout,
        lockstep_spin_s=args.lockstep_spin,
        speed_factor=args.speed,
        realtime_step_s=ticks / control_rate_hz,
        signing_key=None if key is None else key.secret,
        signing_initial_timestamp=0 if key is None else start_timestamp(timestamp_file),
    )


def run_sitl(args: argparse.Namespace) -> int:
    """Serve until ``--duration`` or SIGINT / SIGTERM; the truth log is closed either way."""
    vehicle, server = build_sitl(args)
    previous: dict[signal.Signals, Any] = {}

    def stop(signum: int, frame: FrameType | None) -> None:
        server.request_stop()

    for sig in (signal.SIGINT, signal.SIGTERM):
        # not in the main thread signal() raises: the caller then stops the server itself
        with contextlib.suppress(ValueError):
            previous[sig] = signal.signal(sig, stop)
    try:
        cfg = server.config
        ports = server.local_ports
        if cfg.lockstep:
            mode = f"lockstep {cfg.lockstep_period_s:g} s"
            if args.speed != 1.0:
                mode += " (--speed does not apply in lockstep)"
        else:
            mode = f"real time x{cfg.speed_factor:g}"
        links = f"api {cfg.api_remote[0]}:{cfg.api_remote[1]} (local {ports['api']})"
        if server.gcs is not None:
            links += f", gcs {cfg.gcs_remote[0]}:{cfg.gcs_remote[1]} (local {ports['gcs']})"
        origin = getattr(args, "signing_origin", None)
        signing = "signing off" if origin is None else f"signing on (key from {origin})"
        print(
            f"flmpc sitl: {vehicle.airframe.name}, system id {server.system_id}, {links}, "
            f"{mode}, physics {vehicle.plant.physics_rate_hz:g} Hz, control "
            f"{vehicle.control_rate_hz:g} Hz, "
            f"{'sensor noise + estimator' if vehicle.sensor_noise else 'true state'}, {signing}"
            f"{', actuator setpoints taken' if vehicle.accept_actuator_setpoints else ''}",
            file=sys.stderr,
            flush=True,
        )
        server.run(args.duration)
    finally:
        server.close()
        vehicle.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        timestamp_file = getattr(args, "signing_timestamp_file", None)
        if timestamp_file is not None and server.signing_timestamp:
            write_timestamp_file(timestamp_file, server.signing_timestamp)
    counts = {str(k): v for k, v in sorted(server.counters.items())}
    print(f"flmpc sitl: stopped at t = {server.t_us / 1e6:.3f} s; {counts}", file=sys.stderr)
    if args.counters_file is not None:
        write_counters_file(args.counters_file, server.t_us / 1e6, counts)
    return 0


def write_counters_file(path: Path, t_s: float, counters: dict[str, int]) -> None:
    """``{"t_s": ..., "counters": {...}}``, replaced whole (a reader never sees half)."""
    partial = path.with_name(path.name + ".partial")
    partial.write_text(json.dumps({"t_s": t_s, "counters": counters}, indent=1) + "\n")
    partial.replace(path)


def read_counters_file(path: Path) -> dict[str, int] | None:
    """The counters a SITL wrote with ``--counters-file``; None if it wrote none (it was
    killed) or the file is not its."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    counters = data.get("counters") if isinstance(data, dict) else None
    if not isinstance(counters, dict):
        return None
    return {str(k): int(v) for k, v in counters.items() if isinstance(v, int)}


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m mission.sitl_launch [options]`` (the same options as ``flmpc sitl``)."""
    parser = argparse.ArgumentParser(prog="python -m mission.sitl_launch", description=__doc__)
    _add_sitl_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run_sitl(args)
    except (ConfigError, OSError, ValueError) as exc:
        print(f"flmpc sitl: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
