"""How small the whole-run RMSE of a mission that starts with a moving reference (the
paper's No.3/No.4: the helix at 1.31 m/s, the vehicle hovering at rest) can be, for any
controller that stays inside the FL-MPC's own bounds: the floor that the catch-up alone
puts under the figure, against the PX4-style baseline flown on the same mission.

    python bench/start_transient_floor.py [--mission no4] [--catch-up S] [--no-baseline]

(about 5 s, plus 10 s for the baseline's flight)

Per axis, the flat output is a chain of four integrators driven by snap (the feedback
linearization's V), starting at rest. One QP per axis (OSQP) finds the snap sequence that
minimises the integral of the squared position error while it keeps inside the box
bounds that the FL-MPC plans with: acceleration (tilt and thrust) and snap (a share of
the roll/pitch torque). It must meet the reference's state within ``--catch-up`` s,
after which the error is taken as zero. With perfect following and no wind, that is
optimistic, so the result is a floor. It is printed at the FL-MPC's bounds and at the
rotors' whole range (all the roll/pitch torque for horizontal snap, thrust from the
rotors' minimum to their maximum: nothing left for attitude control), each with the
baseline's RMSE over the floor, the largest ratio that a controller within those bounds
could reach.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import osqp
import scipy.sparse as sp

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from mission.airframes import controller_model, load_airframe  # noqa: E402
from mission.config import Mission, load_mission  # noqa: E402
from offboard.controller import FLMPCController  # noqa: E402
from offboard.mpc import MpcBounds, discretize, integrator_chain  # noqa: E402

STEP_S = 0.02  # the plan's grid (the FL-MPC predicts on 0.05 s)


def axis_floor(ref: np.ndarray, accel_box: tuple[float, float], snap_max: float) -> float:
    """Least integral of e^2 (m^2 s) for one axis: ``ref`` (n + 1, 4) is the reference's
    position, velocity, acceleration and jerk on the grid; the chain starts at rest and
    ends on the reference's state. Sparse form (states and inputs are both variables,
    the dynamics are equalities): well conditioned, unlike the condensed one."""
    n = ref.shape[0] - 1
    A, B, _ = discretize(*integrator_chain(4), STEP_S)
    # variables: x_0 .. x_n (4 each), then u_0 .. u_{n-1}
    nx, nu = 4 * (n + 1), n
    weight = np.zeros(nx + nu)
    weight[4:nx:4] = 2.0 * STEP_S  # position of x_1 .. x_n
    target = np.zeros(nx + nu)
    target[4:nx:4] = ref[1:, 0]
    # x 1e4: the same minimiser, but the objective's scale then suits OSQP's stopping test
    hessian = sp.diags(1e4 * (weight + 1e-12), format="csc")  # the ridge keeps the KKT regular
    gradient = -1e4 * weight * target
    dynamics = sp.hstack([
        sp.kron(sp.eye(n + 1), -sp.eye(4)) + sp.kron(sp.eye(n + 1, k=-1), A),
        sp.vstack([sp.csc_matrix((4, n)), sp.kron(sp.eye(n), B)]),
    ])  # fmt: skip
    start = np.zeros(nx)  # x_0 = 0 (rest), x_{k+1} = A x_k + B u_k
    pick_acceleration = sp.hstack([sp.kron(sp.eye(n + 1), np.array([[0.0, 0.0, 1.0, 0.0]])), sp.csc_matrix((n + 1, nu))])
    pick_input = sp.hstack([sp.csc_matrix((nu, nx)), sp.eye(nu)])
    pick_end = sp.hstack([sp.csc_matrix((4, 4 * n)), sp.eye(4), sp.csc_matrix((4, nu))])
    constraints = sp.vstack([dynamics, pick_acceleration, pick_input, pick_end]).tocsc()
    lower = np.concatenate([-start, np.full(n + 1, accel_box[0]), np.full(nu, -snap_max), ref[-1]])
    upper = np.concatenate([-start, np.full(n + 1, accel_box[1]), np.full(nu, snap_max), ref[-1]])
    solver = osqp.OSQP()
    solver.setup(hessian, gradient, constraints, lower, upper, verbose=False,
                 eps_abs=1e-6, eps_rel=1e-6, max_iter=400_000, polish=True)  # fmt: skip
    result = solver.solve()
    if result.info.status_val not in (1, 2):  # solved, solved inaccurate
        raise RuntimeError(f"QP not solved: {result.info.status}")
    error = result.x[4:nx:4] - ref[1:, 0]
    return float(STEP_S * error @ error)


def floor_rmse(mission: Mission, bounds: MpcBounds, catch_up_s: float) -> tuple[float, list[float]]:
    """Whole-run 3D RMSE floor over the mission's duration, and the per-axis RMSEs."""
    t = np.arange(0.0, catch_up_s + STEP_S / 2, STEP_S)
    ref = mission.trajectory_for().evaluate(t).pos_derivs_m  # (n, 5, 3): p, v, a, j, s
    h = bounds.horizontal_acceleration_max_m_s2
    boxes = [((-h, h), bounds.snap_horizontal_max_m_s4)] * 2 + [
        ((bounds.vertical_acceleration_min_m_s2, bounds.vertical_acceleration_max_m_s2),
         bounds.snap_vertical_max_m_s4)
    ]  # fmt: skip
    squared = [axis_floor(ref[:, :4, axis], *boxes[axis]) for axis in range(3)]
    duration = mission.duration_s
    return float(np.sqrt(sum(squared) / duration)), [float(np.sqrt(e / duration)) for e in squared]


def baseline_rmse(mission_name: str) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.run(
            [sys.executable, "-m", "mission.cli", "run", mission_name, "--controller", "px4-position",
             "--json", "--out", str(Path(tmp) / "run")],
            capture_output=True, text=True, check=True, cwd=REPO,
        )  # fmt: skip
    return float(json.loads(proc.stdout)["rmse_m"]["3d"])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--mission", default="no4")
    parser.add_argument("--catch-up", type=float, default=6.0, metavar="S")
    parser.add_argument("--no-baseline", action="store_true", help="do not fly the baseline")
    args = parser.parse_args()
    mission = load_mission(args.mission)
    model = controller_model(load_airframe(mission.airframe))
    baseline = None if args.no_baseline else baseline_rmse(args.mission)
    planned = FLMPCController(model, mission.controller, mission.trajectory_for()).bounds
    mpc = mission.controller.mpc
    whole_torque = replace(mission.controller, mpc=replace(mpc, torque_fraction_for_snap=1.0))
    rotors = replace(
        planned,  # the tilt box stays (the helix needs far less); thrust and torque: all of it
        snap_horizontal_max_m_s4=FLMPCController(model, whole_torque, mission.trajectory_for()).bounds.snap_horizontal_max_m_s4,
        vertical_acceleration_min_m_s2=model.thrust_min_n / model.mass_kg - model.gravity_m_s2,
        vertical_acceleration_max_m_s2=model.thrust_max_n / model.mass_kg - model.gravity_m_s2,
    )
    variants = {
        "the FL-MPC's bounds": planned,
        "the rotors' whole range": rotors,
        # the paper airframe has no motor lag: thrust may jump, only the plan smooths it
        "the rotors' whole range, vertical snap x100": replace(
            rotors, snap_vertical_max_m_s4=100.0 * rotors.snap_vertical_max_m_s4
        ),
    }
    for label, bounds in variants.items():
        total, axes = floor_rmse(mission, bounds, args.catch_up)
        line = (f"{args.mission}, {label} (horizontal snap <= {bounds.snap_horizontal_max_m_s4:.1f} m/s^4, "
                f"vertical <= {bounds.snap_vertical_max_m_s4:g}, |a_xy| <= {bounds.horizontal_acceleration_max_m_s2:.2f}, a_z in "
                f"[{bounds.vertical_acceleration_min_m_s2:.2f}, {bounds.vertical_acceleration_max_m_s2:.2f}] "
                f"m/s^2): whole-run 3D RMSE floor {total:.4f} m (x {axes[0]:.4f}, y {axes[1]:.4f}, "
                f"z {axes[2]:.4f})")  # fmt: skip
        if baseline is not None:
            line += f"; baseline {baseline:.4f} m, at most {baseline / total:.2f}x"
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
