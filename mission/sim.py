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
from offboard.controller import ControlOutput, FLMPCController, ObservedLaw
from offboard.model import VehicleModel
from offboard.rotations import euler_zyx_from_rotmat, quat_to_rotmat
from offboard.setpoints import flat_attitude_ahead
from offboard.state import VehicleState
from sitl_plant.physics import Plant, PlantState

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
    flat = flat_attitude_ahead(replace(output, W=output.reference_W), model, 0.0)
    if flat is None:
        return (math.nan, math.nan, math.nan)
    return euler_zyx_from_rotmat(quat_to_rotmat(flat[0]))


def run_sim(
    mission: Mission,
    *,
    observer: bool | None = None,
    rate_hz: float | None = None,
    duration_s: float | None = None,
    controller: str = "flmpc",
) -> SimResult:
    """Fly ``mission`` in process. ``observer`` and ``rate_hz`` override the mission's;
    ``controller``: "flmpc" or "nmpc" (torque in, as the FL-MPC's)."""
    params = mission.controller
    if observer is not None:
        params = replace(params, observer=replace(params.observer, enabled=observer))
    if rate_hz is not None:
        params = replace(params, rate_hz=rate_hz)
    duration = mission.duration_s if duration_s is None else duration_s
    airframe = load_airframe(mission.airframe)
    trajectory = mission.trajectory_for(duration)
    law: ObservedLaw
    model = controller_model(airframe)
    if controller == "nmpc":
        from offboard.nmpc_controller import NmpcController

        law = NmpcController(model, params, trajectory)
    else:
        law = FLMPCController(model, params, trajectory)
    wind = wind_model_ned(mission.wind)
    # The paper's start: hovering at rest at the origin, heading along world x (east).
    plant = Plant(airframe, wind=wind, physics_rate_hz=mission.physics_rate_hz, ground_down_m=None)
    plant.reset(plant.hover_state(np.zeros(3), yaw_rad=frames.yaw_enu_to_ned(0.0)))

    period = 1.0 / params.rate_hz
    steps = math.floor(duration * params.rate_hz + 1e-9) + 1
    columns = {
        name: np.zeros((steps, width))
        for name, width in (
            ("t_s", 1), ("pos_m", 3), ("vel_m_s", 3), ("ref_pos_m", 3), ("d_hat_m_s2", 3),
            ("wind_m_s2", 3), ("thrust_n", 1), ("torque_n_m", 3), ("V", 4), ("solve_time_s", 1),
            ("used_solver", 1), ("euler_rad", 3), ("att_ref_euler_rad", 3),
        )
    }  # fmt: skip
    start = time.perf_counter()
    # One flight is 10,000 steps: the columns bound to locals, the plant read as floats
    # (no PlantState). The reference is evaluated at t alone: the law's own horizon
    # evaluation can differ in the last bit (a matrix product of another shape).
    t_col, pos_col, vel_col, ref_col = (
        columns[n] for n in ("t_s", "pos_m", "vel_m_s", "ref_pos_m")
    )
    d_hat_col, wind_col, thrust_col, torque_col = (
        columns[n] for n in ("d_hat_m_s2", "wind_m_s2", "thrust_n", "torque_n_m")
    )
    v_col, solve_col, solver_col, euler_col, att_ref_col = (
        columns[n] for n in ("V", "solve_time_s", "used_solver", "euler_rad", "att_ref_euler_rad")
    )
    for k in range(steps):
        t = k * period
        state = vehicle_state_from_rigid_body(t, plant.rigid_body_state())
        output = law.update(state)
        t_col[k] = t
        pos_col[k] = state.pos_m
        vel_col[k] = state.vel_m_s
        ref_col[k] = trajectory.evaluate(np.array([t])).pos_derivs_m[0, 0]
        d_hat_col[k] = output.d_hat
        wind_x, wind_y, wind_z = wind.accel_ned(t)
        wind_col[k] = (wind_y, wind_x, -wind_z)  # frames.ned_to_enu
        thrust_col[k] = output.thrust_n
        torque_col[k] = output.torque_n_m
        v_col[k] = output.V
        solve_col[k] = output.solve_time_s
        solver_col[k] = output.used_solver
        euler_col[k] = euler_zyx_from_rotmat(quat_to_rotmat(state.q_wxyz))
        att_ref_col[k] = reference_attitude(output, model)
        if k == steps - 1:
            break
        torque = output.torque_n_m
        rotor_speeds = airframe.allocate_floats(
            output.thrust_n, (float(torque[0]), -float(torque[1]), -float(torque[2]))
        )  # frames.flu_to_frd
        plant.step(rotor_speeds, period)
    wall = time.perf_counter() - start

    series = {
        name: (value[:, 0] if value.shape[1] == 1 else value) for name, value in columns.items()
    }
    observing = law.observer is not None
    summary = flight_summary(
        mission, series, wall, controller=controller, control_rate_hz=params.rate_hz,
        observer=observing, faults=law.faults.as_dict(),
        disturbance_true=series["wind_m_s2"] if observing else None,
    ).as_json()  # fmt: skip
    return SimResult(series=series, summary=summary)
