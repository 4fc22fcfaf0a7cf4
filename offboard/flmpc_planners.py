"""The FL-MPC's planners: one condensed MPC (``offboard.mpc``) for each set of chain weights
the law switches between, with the bounds and the reference data map they share.

They depend on the model, the parameters and the setpoint path alone, not on where the
flight starts, so a flight builds them before it connects (``mission.offboard_run``):
OSQP's set-up takes 0.02 s on an idle machine and 0.16-0.41 s was measured on a loaded
one (docs/results.md), time in which no setpoint would go out once the vehicle is in
OFFBOARD (PX4 fails safe after ``COM_OF_LOSS_T``, 1 s by default).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from offboard.controller_params import ControllerParams
from offboard.model import VehicleModel
from offboard.mpc import NO_TIME_LIMIT_S, CondensedMpc, MpcBounds, MpcWeights, acceleration_bounds

Vec = NDArray[np.float64]

# A flat reference's (n, 18) table (offboard.reference.FlatReference, derivative-major:
# position, velocity, acceleration, jerk, snap (x, y, z each), then yaw and its two
# derivatives) and W's and V's entries in it
W_FROM_FLAT = (0, 3, 6, 9, 1, 4, 7, 10, 2, 5, 8, 11, 15, 16)
V_FROM_FLAT = (12, 13, 14, 17)


def reference_data_map(horizon_steps: int, drag_per_mass_1_s: float) -> tuple[Vec, Vec]:
    """The MPC's data vector ``[W0 (14), d_hat (3), W_ref (p * 14, steps 1..p), V_ref
    (p * 4, steps 0..p-1)]`` and the reference's first row in ``W``'s coordinates, as
    matrices acting on ``raw = [W0, d_hat, flat ((p + 1) * 18, row-major), shift (3)]``
    (``offboard.controller.FLMPCController._reference_data``). A reference entry is its flat entry
    (``W_FROM_FLAT``, ``V_FROM_FLAT``); the accelerations make up for the disturbance
    (offset-free) and for linear drag at the reference velocity; the positions move by
    the shift that keeps the reference within reach."""
    p = horizon_steps
    flat0, shift0 = 17, 17 + 18 * (p + 1)
    n_raw = shift0 + 3

    def w_rows(i: int) -> Vec:
        rows = np.zeros((14, n_raw))
        for w, f in enumerate(W_FROM_FLAT):
            rows[w, flat0 + 18 * i + f] = 1.0
            if f < 3:  # position
                rows[w, shift0 + f] = 1.0
            elif 6 <= f < 9:  # acceleration
                rows[w, 14 + f - 6] = -1.0
                rows[w, flat0 + 18 * i + f - 3] = drag_per_mass_1_s
        return rows

    data = np.zeros((17 + 18 * p, n_raw))
    data[:17, :17] = np.eye(17)
    for i in range(p):
        data[17 + 14 * i : 31 + 14 * i] = w_rows(i + 1)
        for v, f in enumerate(V_FROM_FLAT):
            data[17 + 14 * p + 4 * i + v, flat0 + 18 * i + f] = 1.0
    return data, w_rows(0)


class FlmpcPlanners:
    """The planners of an FL-MPC for ``model`` and ``params`` on a setpoint path:
    ``inner_loop`` (an autopilot's attitude or rate loop between, ``rate_loop`` the
    latter) and ``wall_clock`` (real time: the solver stops at
    ``mpc.solver_time_limit_s``, otherwise at its iteration limit alone). ``by_state``
    maps (hover thrust settled, estimate noisy) to the planner the law flies then; keys
    whose weights agree share one."""

    def __init__(
        self,
        model: VehicleModel,
        params: ControllerParams,
        *,
        inner_loop: bool = False,
        rate_loop: bool = False,
        wall_clock: bool = False,
    ) -> None:
        self.model, self.params = model, params
        self.inner_loop, self.rate_loop, self.wall_clock = inner_loop, rate_loop, wall_clock
        mp = params.mpc
        h, lo, hi = self.acceleration_bounds(model.thrust_max_n)
        self.bounds = MpcBounds(
            snap_horizontal_max_m_s4=self._horizontal_snap_bound(),
            snap_vertical_max_m_s4=mp.snap_vertical_max_m_s4,
            yaw_acceleration_max_rad_s2=mp.yaw_acceleration_max_rad_s2,
            horizontal_acceleration_max_m_s2=h,
            vertical_acceleration_min_m_s2=lo,
            vertical_acceleration_max_m_s2=hi,
        )
        time_limit = mp.solver_time_limit_s if wall_clock else NO_TIME_LIMIT_S
        data_map, self.first_reference_map = reference_data_map(
            mp.horizon_steps, model.drag_per_mass_1_s
        )
        self.by_state: dict[tuple[bool, bool], CondensedMpc] = {}
        by_weights: dict[MpcWeights, CondensedMpc] = {}
        for key, chain_weights in self._weights().items():
            if chain_weights not in by_weights:
                by_weights[chain_weights] = CondensedMpc(
                    mp.sample_time_s, mp.horizon_steps, chain_weights, self.bounds,
                    solver_time_limit_s=time_limit, fast_path=mp.fast_path,
                    velocity_damping_1_s=model.drag_per_mass_1_s,
                )  # fmt: skip
                by_weights[chain_weights].set_data_map(data_map)
            self.by_state[key] = by_weights[chain_weights]

    def acceleration_bounds(self, thrust_max_n: float) -> tuple[float, float, float]:
        """(horizontal max, vertical min, vertical max) m/s^2 with ``thrust_max_n`` of
        collective thrust; ValueError if it cannot hold the vehicle up."""
        mp, model = self.params.mpc, self.model
        return acceleration_bounds(
            math.radians(mp.tilt_max_deg),
            model.thrust_min_n / model.mass_kg,
            mp.thrust_headroom * thrust_max_n / model.mass_kg,
            model.gravity_m_s2,
            mp.thrust_min_hover_fraction,
        )

    def set_thrust_max(self, thrust_max_n: float) -> None:
        """Every planner's acceleration bounds for ``thrust_max_n`` (ValueError, and
        nothing changed, if it cannot hold the vehicle up)."""
        h, _, hi = self.acceleration_bounds(thrust_max_n)
        for planner in set(self.by_state.values()):
            planner.set_acceleration_bounds(h, hi)

    def _weights(self) -> dict[tuple[bool, bool], MpcWeights]:
        """The chains' weights by (hover thrust settled, estimate noisy). Through an inner
        loop the z chain takes ``weight_snap_vertical`` once the hover thrust is known
        (set_hover_settled), and every other chain ``weight_snap_noisy_estimate`` while the
        estimate is measured noisy (set_estimate_noisy); neither without an inner loop."""
        mp = self.params.mpc
        base = MpcWeights(
            mp.weight_position,
            mp.weight_velocity,
            mp.weight_acceleration,
            mp.weight_jerk,
            mp.weight_yaw,
            mp.weight_yaw_rate,
            self._snap_weight(),
            mp.weight_yaw_acceleration,
        )
        vertical = mp.weight_snap_vertical if self.inner_loop else None
        noisy = mp.weight_snap_noisy_estimate if self.inner_loop else None
        return {
            (settled, on_noise): replace(
                base,
                snap=noisy if on_noise and noisy is not None else base.snap,
                snap_vertical=vertical if settled else None,
            )
            for settled in (False, True)
            for on_noise in (False, True)
        }

    def _snap_weight(self) -> float:
        """The chains' snap weight: ``weight_snap`` on the rotors (torque setpoints), the
        inner loop's through the autopilot's attitude or rate loop; the z chain's too until
        the hover thrust is known (set_hover_settled)."""
        mp = self.params.mpc
        if not self.inner_loop:
            return mp.weight_snap
        through = mp.weight_snap if mp.weight_snap_inner_loop is None else mp.weight_snap_inner_loop
        return (
            through if mp.weight_snap_rates is None or not self.rate_loop else mp.weight_snap_rates
        )

    def _horizontal_snap_bound(self) -> float:
        """Horizontal snap is thrust-per-mass times angular acceleration: bound it by the
        share of roll/pitch torque the plan may use, at hover thrust."""
        ix, iy, _ = self.model.inertia_kg_m2
        tx, ty, _ = self.model.torque_max_n_m
        angular = min(tx / ix, ty / iy) * self.params.mpc.torque_fraction_for_snap
        return angular * self.model.gravity_m_s2
