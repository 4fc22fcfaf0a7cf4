"""summary.json, typed once: what every flight reports (:class:`FlightSummary`, written by
``flmpc sim``) and what a flight over MAVLink adds (:class:`OffboardSummary`, written by
``flmpc offboard`` and ``flmpc run``). The file is the JSON of these objects
(``as_json``); readers (``flmpc report``, campaign tables) read the file, so its keys are
the interface and stay as documented in ``docs/missions.md``."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from mission.config import Mission
from mission.metrics import Array, AxisRmse, TrackingFigures, tracking_figures


@dataclass(frozen=True)
class SolveTimes:
    """The controller's solve time per step (ms) and the share of steps the solver's
    answer flew (the rest fell back)."""

    median_ms: float
    p99_ms: float
    solver_share: float

    @classmethod
    def of(cls, solve_time_s: Array, used_solver: Array) -> SolveTimes:
        return cls(
            median_ms=1e3 * float(np.median(solve_time_s)),
            p99_ms=1e3 * float(np.percentile(solve_time_s, 99)),
            solver_share=float(np.mean(used_solver)),
        )

    def as_json(self) -> dict[str, float]:
        return {"median": self.median_ms, "p99": self.p99_ms, "solver_share": self.solver_share}


@dataclass(frozen=True)
class FlightSummary:
    """What every flight's summary says: its tracking figures (None: no step flew), the
    mission, the controller and how fast the flight ran against its simulated time."""

    mission: Mapping[str, Any]  # Mission.summary_keys()
    controller: str
    observer: bool
    control_rate_hz: float
    sim_s: float
    wall_s: float
    tracking: TrackingFigures | None = None
    solve: SolveTimes | None = None
    faults: Mapping[str, int] = field(default_factory=dict)

    @property
    def real_time_factor(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else math.inf

    def as_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {} if self.tracking is None else self.tracking.as_json()
        out.update(self.mission)
        out.update(
            controller=self.controller,
            observer=self.observer,
            control_rate_hz=self.control_rate_hz,
            sim_s=self.sim_s,
            wall_s=self.wall_s,
            real_time_factor=self.real_time_factor,
        )
        if self.solve is not None:
            out["mpc_solve_ms"] = self.solve.as_json()
        out["faults"] = dict(self.faults)
        return out


def flight_summary(
    mission: Mission,
    series: Mapping[str, Array],
    wall_s: float,
    *,
    controller: str,
    control_rate_hz: float,
    observer: bool,
    faults: Mapping[str, int],
    disturbance_true: Array | None = None,
) -> FlightSummary:
    """The summary of a flight's series (``t_s``, ``pos_m``, ``ref_pos_m``, ``solve_time_s``,
    ``used_solver``; ``d_hat_m_s2`` with ``disturbance_true``); an empty series has no
    tracking figures."""
    t = series["t_s"]
    tracking = solve = None
    if t.size:
        d_hat = series["d_hat_m_s2"] if disturbance_true is not None else None
        tracking = tracking_figures(
            t, series["pos_m"], series["ref_pos_m"], d_hat, disturbance_true
        )
        solve = SolveTimes.of(series["solve_time_s"], series["used_solver"])
    return FlightSummary(
        mission=mission.summary_keys(),
        controller=controller,
        observer=observer,
        control_rate_hz=control_rate_hz,
        sim_s=float(t[-1]) if t.size else 0.0,
        wall_s=wall_s,
        tracking=tracking,
        solve=solve,
        faults=faults,
    )


@dataclass(frozen=True)
class OffboardSummary:
    """A flight over MAVLink: the flight's summary, how it ended, the autopilot and the
    link as the process saw them. ``telemetry_source`` says what the tracking figures were
    measured on: the vehicle's estimate (what the controller flew on), or its truth
    (``flmpc run``, from the SITL's truth log; the estimate's figures then in
    ``estimate_rmse``). ``extra``: what a command adds of its own (``flmpc identify``'s fit,
    the SITL child's counters)."""

    flight: FlightSummary
    exit_code: int
    autopilot: str
    timing: Mapping[str, Any]
    telemetry_streams: Any
    angle_boost_compensated: bool | None  # ArduPilot: thrust sent x cos(tilt)
    companion_failsafe: Any  # whether the autopilot lands if the process dies (None: unchecked)
    link: Mapping[str, Any]
    hover_thrust: Mapping[str, Any]
    telemetry_source: str = "estimate"
    estimate_rmse: AxisRmse | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    def against_truth(self, truth: TrackingFigures) -> OffboardSummary:
        """The same flight with its tracking figures measured on the vehicle's truth."""
        own = self.flight.tracking
        return replace(
            self,
            flight=replace(self.flight, tracking=truth),
            telemetry_source="truth",
            estimate_rmse=None if own is None else own.rmse,
        )

    def with_extra(self, **extra: Any) -> OffboardSummary:
        return replace(self, extra={**self.extra, **extra})

    def as_json(self) -> dict[str, Any]:
        out = self.flight.as_json()
        out.update(
            exit_code=self.exit_code,
            timing=dict(self.timing),
            telemetry_source=self.telemetry_source,
            autopilot=self.autopilot,
            telemetry_streams=self.telemetry_streams,
            angle_boost_compensated=self.angle_boost_compensated,
            companion_failsafe=self.companion_failsafe,
            link=dict(self.link),
            hover_thrust=dict(self.hover_thrust),
        )
        if self.estimate_rmse is not None:
            out["estimate_rmse_m"] = self.estimate_rmse.as_json()
        out.update(self.extra)
        return out
