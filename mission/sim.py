"""In-process simulation: the FL-MPC flies the vehicle physics directly, seeing the true
state (the paper's assumption), at a fixed control rate.

The plant lives in NED/FRD like a real autopilot's; the controller in the z-up world and
FLU body. They meet here, through :mod:`offboard.frames` only.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mission.airframes import controller_model, load_airframe
from mission.config import Mission, wind_model_ned
from mission.summary import flight_summary
from offboard import frames
from offboard.controller import ControlOutput, FLMPCController, ObservedLaw, horizon_offsets_s
from offboard.controller_params import ControllerParams
from offboard.model import VehicleModel
from offboard.reference import StepHorizons, Trajectory
from offboard.rotations import euler_zyx_from_rotmat, quat_to_rotmat
from offboard.setpoints import flat_attitude
from offboard.state import VehicleState
from sitl_plant.airframe import Airframe
from sitl_plant.physics import Plant, PlantState
from sitl_plant.wind import WindModel

Array = NDArray[np.float64]


@dataclass
class SimResult:
    """Time series of a run (z-up world) and its summary."""

    series: dict[str, Array]
    summary: dict[str, Any]


def vehicle_state_from_truth(t_s: float, truth: PlantState) -> VehicleState:
    """What the controller would see from a perfect estimator."""
    return vehicle_state_from_rigid_body(
        t_s, (*truth.pos_ned_m, *truth.vel_ned_m_s, *truth.q_wxyz, *truth.rates_frd_rad_s)
    )


def vehicle_state_from_rigid_body(t_s: float, y: Sequence[float]) -> VehicleState:
    """:func:`vehicle_state_from_truth` from the plant's 13 rigid-body floats
    (``Plant.rigid_body_state``: NED position, NED velocity, ``q_wxyz``, FRD rates), the
    same values without building a ``PlantState`` snapshot each control step."""
    return VehicleState(
        t_s=t_s,
        pos_m=np.array((y[1], y[0], -y[2])),  # frames.ned_to_enu
        vel_m_s=np.array((y[4], y[3], -y[5])),
        q_wxyz=frames.quat_ned_frd_to_enu_flu(y[6:10]),
        rates_rad_s=np.array((y[10], -y[11], -y[12])),  # frames.frd_to_flu
    )


def reference_attitude(output: ControlOutput, model: VehicleModel) -> tuple[float, float, float]:
    """The attitude (ZYX Euler, rad, FLU -> ENU) the reference asks for at this step: its
    acceleration with the estimated disturbance taken off (the law's ``reference_W``),
    by flatness; NaN for a fallback step. In process no setpoint goes to an autopilot:
    this is what the vehicle's attitude is compared with."""
    flat = flat_attitude(output.reference_W, output.V, model, 0.0)
    if flat is None:
        return (math.nan, math.nan, math.nan)
    return euler_zyx_from_rotmat(quat_to_rotmat(flat[0]))


# The recorded series: name, width (a width of 1 is a 1-D series); the attitude ones last
# (``attitude=False`` leaves them out)
COLUMNS = (
    ("t_s", 1), ("pos_m", 3), ("vel_m_s", 3), ("ref_pos_m", 3), ("d_hat_m_s2", 3),
    ("wind_m_s2", 3), ("thrust_n", 1), ("torque_n_m", 3), ("V", 4), ("solve_time_s", 1),
    ("used_solver", 1), ("euler_rad", 3), ("att_ref_euler_rad", 3),
)  # fmt: skip


@dataclass(frozen=True)
class _Flight:
    """One in-process flight, set up: the law, the plant it flies and the clock."""

    law: ObservedLaw
    plant: Plant
    airframe: Airframe
    model: VehicleModel
    trajectory: Trajectory
    wind: WindModel
    period_s: float
    steps: int


def run_sim(
    mission: Mission,
    *,
    observer: bool | None = None,
    rate_hz: float | None = None,
    duration_s: float | None = None,
    controller: str = "flmpc",
    attitude: bool = True,
) -> SimResult:
    """Fly ``mission`` in process. ``observer`` and ``rate_hz`` override the mission's;
    ``controller``: "flmpc" or "nmpc" (torque in, as the FL-MPC's). ``attitude=False``:
    without the attitude series (``euler_rad``, ``att_ref_euler_rad``), which no figure
    of the summary reads (a campaign's case keeps the summary alone): the reference's
    attitude by flatness is a tenth of a step's cost."""
    params = mission.controller
    if observer is not None:
        params = replace(params, observer=replace(params.observer, enabled=observer))
    if rate_hz is not None:
        params = replace(params, rate_hz=rate_hz)
    flight = _set_up(mission, params, mission.duration_s if duration_s is None else duration_s,
                     controller)  # fmt: skip
    start = time.perf_counter()
    series = _fly(flight, attitude)
    wall = time.perf_counter() - start
    observing = flight.law.observer is not None
    summary = flight_summary(
        mission, series, wall, controller=controller, control_rate_hz=params.rate_hz,
        observer=observing, faults=flight.law.faults.as_dict(),
        disturbance_true=series["wind_m_s2"] if observing else None,
    ).as_json()  # fmt: skip
    return SimResult(series=series, summary=summary)


def _set_up(
    mission: Mission, params: ControllerParams, duration_s: float, controller: str
) -> _Flight:
    airframe = load_airframe(mission.airframe)
    trajectory = mission.trajectory_for(duration_s)
    law: ObservedLaw
    model = controller_model(airframe)
    if controller == "nmpc":
        from offboard.nmpc_controller import NmpcController

        law = NmpcController(model, params, trajectory)
    else:
        # the steps' times are known here: their horizons evaluated a block at a time
        horizons = StepHorizons(trajectory, 1.0 / params.rate_hz, horizon_offsets_s(params))
        law = FLMPCController(model, params, horizons)
    wind = wind_model_ned(mission.wind)
    # The paper's start: hovering at rest at the origin, heading along world x (east).
    plant = Plant(airframe, wind=wind, physics_rate_hz=mission.physics_rate_hz, ground_down_m=None)
    plant.reset(plant.hover_state(np.zeros(3), yaw_rad=frames.yaw_enu_to_ned(0.0)))
    steps = math.floor(duration_s * params.rate_hz + 1e-9) + 1
    return _Flight(law, plant, airframe, model, trajectory, wind, 1.0 / params.rate_hz, steps)


def _fly(flight: _Flight, attitude: bool) -> dict[str, Array]:
    """Step the law and the plant, a row of ``COLUMNS`` per control step. A flight is
    10,000 steps: the plant is read as floats (no PlantState), a row is the step's
    values as floats, and the columns are built once at the end. The reference is the
    law's own (its horizon's first row: within round-off of the reference evaluated at t
    alone, a matrix product of another shape; one evaluation a step fewer)."""
    law, plant, airframe, model = flight.law, flight.plant, flight.airframe, flight.model
    wind = flight.wind.accel_ned
    rows = []
    for k in range(flight.steps):
        t = k * flight.period_s
        state = vehicle_state_from_rigid_body(t, plant.rigid_body_state())
        output = law.update(state)
        wind_x, wind_y, wind_z = wind(t)
        row = [
            t, *state.pos_m.tolist(), *state.vel_m_s.tolist(),
            *output.ref_pos_m.tolist(), *output.d_hat.tolist(),
            wind_y, wind_x, -wind_z,  # frames.ned_to_enu
            output.thrust_n, *output.torque_n_m.tolist(), *output.V.tolist(),
            output.solve_time_s, output.used_solver,
        ]  # fmt: skip
        if attitude:
            row += euler_zyx_from_rotmat(quat_to_rotmat(state.q_wxyz))
            row += reference_attitude(output, model)
        rows.append(row)
        if k == flight.steps - 1:
            break
        tx, ty, tz = output.torque_n_m.tolist()
        plant.step(airframe.allocate_floats(output.thrust_n, (tx, -ty, -tz)), flight.period_s)
    table = np.array(rows, dtype=float)
    series, start = {}, 0
    for name, width in COLUMNS if attitude else COLUMNS[:-2]:
        column = table[:, start] if width == 1 else table[:, start : start + width]
        series[name] = np.ascontiguousarray(column)
        start += width
    return series
