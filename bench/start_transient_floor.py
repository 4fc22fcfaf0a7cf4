"""How small the whole-run RMSE of a mission that starts with a moving reference (the
paper's No.3/No.4: the helix at 1.35 m/s, the vehicle hovering at rest) can be: the floor
that the catch-up alone puts under the figure, against the PX4-style baseline flown on
the same mission.

    python bench/start_transient_floor.py [--mission no4] [--catch-up S] [--no-baseline]

(about 1.5 s of CPU, plus 10 s for the baseline's flight; needs the bench extra: Clarabel)

Per axis, the flat output is a chain of four integrators driven by snap (the feedback
linearization's V), starting at rest. One QP per axis (Clarabel, accepted only when solved)
finds the snap sequence that minimises the integral of the squared position error over
the first ``--catch-up`` s, within box bounds on acceleration and snap; the end is free
and the error after the window is not counted. Perfect following, still air, no drag:
every simplification lowers the figure.

- At the FL-MPC's own bounds (tilt and thrust range, a quarter of the roll/pitch torque
  at hover for snap: its plan model) this is a floor for any flight whose plan stays in
  them, so the baseline's RMSE over it is the largest ratio the FL-MPC could reach.
- With the rotors' whole range (all the roll/pitch torque at full thrust, the whole
  thrust range), and again with thrust free to jump (the paper airframe has no motor
  lag): estimates, not bounds, because thrust and tilt share the rotors and the axes are
  planned as if they did not.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import scipy.sparse as sp

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from compare_baseline import fly  # noqa: E402  (this directory: the baseline's flight)

from mission.airframes import controller_model, load_airframe  # noqa: E402
from mission.config import Mission, load_mission  # noqa: E402
from offboard.controller import FLMPCController  # noqa: E402
from offboard.mpc import MpcBounds, discretize, integrator_chain  # noqa: E402

try:
    import clarabel
except ImportError:  # the bench extra: one line, not a traceback
    sys.exit("start_transient_floor.py needs Clarabel: pip install -e '.[bench]'")

STEP_S = 0.02  # the plan's grid (the FL-MPC predicts on 0.05 s)
TOLERANCE = 1e-9  # Clarabel's, on the duality gap and the residuals


def axis_floor(ref_pos: np.ndarray, order: int, state_box: tuple[float, float] | None,
               input_max: tuple[float, float]) -> float:  # fmt: skip
    """Least integral of e^2 (m^2 s) over the grid for one axis: a chain of ``order``
    integrators from rest, its input within ``input_max`` and (order 4) its acceleration
    state within ``state_box``, the position ``ref_pos`` (n + 1,) to follow. The end is
    free: the error after the window is not counted, so this is a lower bound on any
    flight's. Sparse form (states and inputs are variables, the dynamics equalities):
    well conditioned, unlike the condensed one. An interior-point solve (Clarabel): OSQP's
    first-order steps took up to 470,000 iterations to reach this accuracy on some of
    these problems and stopped short ("solved inaccurate") on others."""
    n = ref_pos.shape[0] - 1
    A, B, _ = discretize(*integrator_chain(order), STEP_S)
    nx, nu = order * (n + 1), n  # x_0 .. x_n, then u_0 .. u_{n-1}
    weight = np.zeros(nx + nu)
    weight[order:nx:order] = 2.0 * STEP_S  # the positions of x_1 .. x_n
    target = np.zeros(nx + nu)
    target[order:nx:order] = ref_pos[1:]
    # x_0 = 0 (rest), x_{k+1} = A x_k + B u_k
    dynamics = sp.hstack([
        sp.kron(sp.eye(n + 1), -sp.eye(order)) + sp.kron(sp.eye(n + 1, k=-1), A),
        sp.vstack([sp.csc_matrix((order, n)), sp.kron(sp.eye(n), B)]),
    ])  # fmt: skip
    boxed = [sp.hstack([sp.csc_matrix((nu, nx)), sp.eye(nu)])]  # the inputs
    low, high = [np.full(nu, input_max[0])], [np.full(nu, input_max[1])]
    if state_box is not None:
        pick = np.zeros((1, order))
        pick[0, 2] = 1.0  # the acceleration state
        boxed.append(sp.hstack([sp.kron(sp.eye(n + 1), pick), sp.csc_matrix((n + 1, nu))]))
        low.append(np.full(n + 1, state_box[0]))
        high.append(np.full(n + 1, state_box[1]))
    rows = sp.vstack(boxed)
    # Clarabel's form: A z + s = b, s in the cones (zero: equalities; nonnegative: A z <= b)
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = TOLERANCE
    solver = clarabel.DefaultSolver(
        sp.diags(weight, format="csc"), -weight * target,
        sp.vstack([dynamics, rows, -rows]).tocsc(),
        np.concatenate([np.zeros(nx), *high, *(-v for v in low)]),
        [clarabel.ZeroConeT(nx), clarabel.NonnegativeConeT(2 * rows.shape[0])], settings,
    )  # fmt: skip
    result = solver.solve()
    if result.status != clarabel.SolverStatus.Solved:  # an inaccurate answer is no bound
        raise RuntimeError(f"QP not solved: {result.status}")
    error = np.asarray(result.x)[order:nx:order] - ref_pos[1:]
    return float(STEP_S * error @ error)


def floor_rmse(
    mission: Mission, bounds: MpcBounds, catch_up_s: float, thrust_jumps: bool
) -> tuple[float, list[float]]:
    """Whole-run 3D RMSE floor over the mission's duration, and the per-axis RMSEs.
    ``thrust_jumps``: the vertical axis takes its acceleration directly (a double
    integrator within the acceleration box), as a vehicle without motor lag could."""
    t = np.arange(0.0, catch_up_s + STEP_S / 2, STEP_S)
    pos = mission.trajectory_for().evaluate(t).pos_derivs_m[:, 0, :]
    h, snap_h = bounds.horizontal_acceleration_max_m_s2, bounds.snap_horizontal_max_m_s4
    vertical = (bounds.vertical_acceleration_min_m_s2, bounds.vertical_acceleration_max_m_s2)
    squared = [axis_floor(pos[:, axis], 4, (-h, h), (-snap_h, snap_h)) for axis in (0, 1)]
    if thrust_jumps:
        squared.append(axis_floor(pos[:, 2], 2, None, vertical))
    else:
        snap_v = bounds.snap_vertical_max_m_s4
        squared.append(axis_floor(pos[:, 2], 4, vertical, (-snap_v, snap_v)))
    duration = mission.duration_s
    return float(np.sqrt(sum(squared) / duration)), [float(np.sqrt(e / duration)) for e in squared]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--mission", default="no4")
    parser.add_argument("--catch-up", type=float, default=6.0, metavar="S")
    parser.add_argument("--no-baseline", action="store_true", help="do not fly the baseline")
    args = parser.parse_args()
    mission = load_mission(args.mission)
    model = controller_model(load_airframe(mission.airframe))
    baseline = None if args.no_baseline else float(fly(args.mission, None, None)["rmse_m"]["3d"])
    planned = FLMPCController(model, mission.controller, mission.trajectory_for()).bounds
    # Estimates, not bounds: all the roll/pitch torque at full thrust for horizontal snap and
    # the whole thrust range vertically, as if neither took from the other (they do).
    angular = min(
        t / i for t, i in zip(model.torque_max_n_m[:2], model.inertia_kg_m2[:2], strict=True)
    )
    rotors = replace(
        planned,  # the tilt box stays (the helix needs far less)
        snap_horizontal_max_m_s4=angular * model.thrust_max_n / model.mass_kg,
        vertical_acceleration_min_m_s2=model.thrust_min_n / model.mass_kg - model.gravity_m_s2,
        vertical_acceleration_max_m_s2=model.thrust_max_n / model.mass_kg - model.gravity_m_s2,
    )
    variants = [
        ("the FL-MPC's bounds (a floor for its plans)", planned, False),
        ("estimate, the rotors' whole range", rotors, False),
        ("estimate, the rotors' whole range, thrust free to jump (no motor lag)", rotors, True),
    ]
    for label, bounds, jumps in variants:
        total, axes = floor_rmse(mission, bounds, args.catch_up, jumps)
        vertical = "free" if jumps else f"<= {bounds.snap_vertical_max_m_s4:g}"
        line = (f"{args.mission}, {label}: horizontal snap <= {bounds.snap_horizontal_max_m_s4:.1f} m/s^4, "
                f"vertical snap {vertical}, a_z in [{bounds.vertical_acceleration_min_m_s2:.2f}, "
                f"{bounds.vertical_acceleration_max_m_s2:.2f}] m/s^2: whole-run 3D RMSE floor {total:.4f} m "
                f"(x {axes[0]:.4f}, y {axes[1]:.4f}, z {axes[2]:.4f})")  # fmt: skip
        if baseline is not None:
            line += f"; baseline {baseline:.4f} m, at most {baseline / total:.2f}x"
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
