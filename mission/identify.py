"""``flmpc identify --connect URL``: fly small attitude and body-rate steps on a vehicle in
OFFBOARD (PX4) or GUIDED (ArduPilot), fit the autopilot's inner-loop time constants, and write them as the
``inner_loop`` section a mission can use (``inner_loop_file: path/to/file.yaml``)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from mission.airframes import controller_model, load_airframe
from mission.config import InnerLoopSpec, Mission, SafetySpec, StartSpec
from mission.offboard_cli import (
    add_autopilot_arguments,
    add_position_timeout_argument,
    check_position_timeout,
)
from mission.offboard_run import run_offboard
from mission.schema import ConfigError
from mission.summary import OffboardSummary
from mission.trajectories import Waypoint
from offboard.identification import PlanFit, StepPlan, StepTestPilot, fit_plan
from offboard.process import ExitCode, FlightStart, OffboardProcess
from offboard.rotations import euler_zyx_from_rotmat, quat_to_rotmat
from offboard.setpoints import SetpointMode

# The steps are flown open loop and the vehicle drifts by design (5 m by t = 11 s on the
# SITL's sih-quadx): the tracking guard there only catches a vehicle flying off.
STEP_TEST_DRIFT_LIMIT_M = 50.0
# the flight went well, its steps did not give a fit the controller can use
FIT_REFUSED = ExitCode.FLIGHT_FAILED


def identify(
    url: str,
    airframe_name: str,
    takeoff_altitude_m: float,
    out_dir: Path | None,
    plan: StepPlan | None = None,
    *,
    autopilot: str = "auto",
    set_guid_options: bool = False,
    position_timeout_s: float | None = None,
) -> tuple[ExitCode, PlanFit | None]:
    """Fly the step plan on the vehicle at ``url`` and fit; returns the exit code and the
    fit (None when the flight failed). The run directory's summary carries the fit, not
    a tracking error: the steps are meant to leave the start. ``autopilot``,
    ``set_guid_options`` and ``position_timeout_s`` as for ``flmpc offboard``
    (``run_offboard``)."""
    plan = plan or StepPlan()
    model = controller_model(load_airframe(airframe_name))
    mission = Mission(
        name="identify", trajectory=_hold_spec(), airframe=airframe_name, duration_s=plan.duration_s,
        start=StartSpec(takeoff_altitude_m=takeoff_altitude_m), setpoint_mode=SetpointMode.ATTITUDE,
        safety=SafetySpec(max_tracking_error_m=STEP_TEST_DRIFT_LIMIT_M),
    )  # fmt: skip

    def make_pilot(flight: FlightStart) -> StepTestPilot:
        start = flight.state
        _, _, yaw = euler_zyx_from_rotmat(quat_to_rotmat(start.q_wxyz))
        x, y, z = (float(v) for v in start.pos_m)
        hold = Waypoint(target_m=(x, y, z), yaw_rad=yaw, duration_s=plan.duration_s)
        return StepTestPilot(plan, model, yaw, hold)

    fitted: list[PlanFit] = []

    def fit_in_summary(summary: OffboardSummary, process: OffboardProcess) -> OffboardSummary:
        series = process.log.series()
        if series["t_s"].size:
            fitted.append(_fit_flight(plan, series))
        # a tracking error means nothing for a flight that steps away from its start on
        # purpose, and the step plan flew, not a controller
        flight = dataclasses.replace(summary.flight, tracking=None, controller="identify")
        summary = dataclasses.replace(summary, flight=flight)
        if fitted:
            fit = fitted[0]
            summary = summary.with_extra(
                identify={"figures": fit.figures, "problems": list(fit.problems)}
            )
        return summary

    code, _, _ = run_offboard(
        mission, url, out_dir, pilot_factory=make_pilot, amend_summary=fit_in_summary,
        autopilot=autopilot, set_guid_options=set_guid_options,
        position_timeout_s=position_timeout_s,
    )  # fmt: skip
    if code != ExitCode.OK or not fitted:
        return code, None
    return code, fitted[0]


def _fit_flight(plan: StepPlan, series: dict[str, Any]) -> PlanFit:
    euler = series["euler_rad"]
    # The log is z-up/FLU; the steps were commanded in FRD: pitch and q change sign.
    euler_frd = np.column_stack([euler[:, 0], -euler[:, 1], euler[:, 2]])
    rates_frd = series["rates_rad_s"] * np.array([1.0, -1.0, -1.0])
    return fit_plan(plan, series["t_s"], euler_frd, rates_frd)


def _hold_spec() -> Any:
    from mission.trajectory_specs import WaypointSpec

    return WaypointSpec(kind="waypoint", target_m=(0.0, 0.0, 0.0))


def inner_loop_document(fit: dict[str, float], url: str) -> dict[str, Any]:
    spec = InnerLoopSpec(
        model_lag=True,
        attitude_time_constant_s=round(fit["attitude_time_constant_s"], 4),
        rate_time_constant_s=round(fit["rate_time_constant_s"], 4),
    )
    return {"inner_loop": {k: getattr(spec, k) for k in ("model_lag", "attitude_time_constant_s", "rate_time_constant_s")},
            "identified": {"connect": url, **{k: round(v, 4) for k, v in fit.items()}}}  # fmt: skip


RATE_STEP_RANGE_S = (0.1, 1.5)
# the tilt one default rate step gives (15 deg): a longer step flies at a lower rate, so
# that no step tilts the vehicle more
MAX_RATE_STEP_TILT_RAD = StepPlan.rate_rad_s * StepPlan.rate_step_s


def rate_step_plan(rate_step_s: float) -> StepPlan:
    """The default plan with rate steps of ``rate_step_s``, their rate lowered where a
    step at the default rate would tilt the vehicle more than ``MAX_RATE_STEP_TILT_RAD``."""
    default = StepPlan()
    rate = min(default.rate_rad_s, MAX_RATE_STEP_TILT_RAD / rate_step_s)
    return dataclasses.replace(default, rate_step_s=rate_step_s, rate_rad_s=rate)


def add_identify_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "identify", help="fit the autopilot's inner-loop lag from small attitude and rate steps",
        description="Take off, fly 10 deg roll and pitch steps and 60 deg/s rate steps (PX4: in OFFBOARD, "
        "ArduPilot: in GUIDED), land, and write the fitted first-order time constants as a YAML "
        "'inner_loop' section. The setpoints go out as a flight's do (the autopilot profile's type_mask, "
        "the controller's rate), each rate step in a rate-only segment from 1 s before it. A step that "
        "never reaches 90 % or fits a first-order lag poorly is named and the fit refused: exit 6, no "
        "file written. Other exit codes as for flmpc offboard.",
    )  # fmt: skip
    p.add_argument("--connect", required=True, metavar="URL")
    add_autopilot_arguments(p)
    add_position_timeout_argument(p)
    p.add_argument(
        "--airframe",
        default="sih-quadx",
        metavar="NAME_OR_FILE",
        help="for hover thrust (default sih-quadx)",
    )
    p.add_argument("--takeoff-altitude", type=float, default=5.0, metavar="M")
    p.add_argument("--rate-step", type=float, default=StepPlan.rate_step_s, metavar="S",
                   help=f"length of each rate step (default {StepPlan.rate_step_s:g} s; a slow rate "
                   f"loop needs about 3 time constants to reach 90 %%), {RATE_STEP_RANGE_S[0]:g} to "
                   f"{RATE_STEP_RANGE_S[1]:g} s; the rate is lowered so that a step tilts at most "
                   f"{math.degrees(MAX_RATE_STEP_TILT_RAD):g} deg")  # fmt: skip
    p.add_argument("--output", type=Path, default=Path("inner-loop.yaml"), metavar="FILE")
    p.add_argument("--out", type=Path, metavar="DIR", help="also keep the flight's run directory")
    p.add_argument("--json", action="store_true")
    p.set_defaults(handler=run_identify_command)


def run_identify_command(args: argparse.Namespace) -> int:
    if not (math.isfinite(args.takeoff_altitude) and 1.0 <= args.takeoff_altitude <= 100.0):
        raise ConfigError("--takeoff-altitude", args.takeoff_altitude, "1 to 100 m")
    check_position_timeout(args.position_timeout)
    low, high = RATE_STEP_RANGE_S
    if not (math.isfinite(args.rate_step) and low <= args.rate_step <= high):
        raise ConfigError("--rate-step", args.rate_step, f"{low:g} to {high:g} s")
    load_airframe(args.airframe)
    code, fit = identify(args.connect, args.airframe, args.takeoff_altitude, args.out,
                         plan=rate_step_plan(args.rate_step),
                         autopilot=args.autopilot, set_guid_options=args.set_guid_options,
                         position_timeout_s=args.position_timeout)  # fmt: skip
    if code != ExitCode.OK:
        return int(code)
    assert fit is not None  # a flight that ended OK logged its steps
    if fit.problems:
        # what a controller would predict with a bad fit is not what the vehicle flies
        for problem in fit.problems:
            print(f"flmpc identify: {problem}", file=sys.stderr)
        if any(p.startswith("rate_") and "never reached 90 %" in p for p in fit.problems):
            longer = min(RATE_STEP_RANGE_S[1], 2.0 * args.rate_step)
            print(f"flmpc identify: a rate loop slower than the step: try --rate-step {longer:g}",
                  file=sys.stderr)  # fmt: skip
        print(f"flmpc identify: fit refused, {args.output} not written", file=sys.stderr)
        return int(FIT_REFUSED)
    document = inner_loop_document(fit.figures, args.connect)
    args.output.write_text(
        "# written by flmpc identify\n" + yaml.safe_dump(document, sort_keys=False),
        encoding="utf-8",
    )
    if args.json:
        print(json.dumps(document, indent=2))
    else:
        il = document["inner_loop"]
        print(f"attitude time constant {il['attitude_time_constant_s']:.3f} s, "
              f"rate time constant {il['rate_time_constant_s']:.3f} s -> {args.output}")  # fmt: skip
    print(f"use it in a mission: inner_loop_file: {args.output}", file=sys.stderr)
    return 0


__all__ = ["add_identify_parser", "identify", "inner_loop_document"]
