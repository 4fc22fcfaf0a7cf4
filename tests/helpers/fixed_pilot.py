"""A pilot that holds one attitude and normalised thrust, its reference at the start:
a law gone wrong (thrust low: it sinks; tilted: it drifts away) that the tracking guard
ends. For the ArduPilot tests and ``bench/bench_ardupilot_scripted.py``."""

from __future__ import annotations

import numpy as np

from mission.trajectories import Waypoint
from offboard import frames
from offboard.pilots import PilotStep
from offboard.reference import HeldStart
from offboard.rotations import rotmat_from_euler_zyx, rotmat_to_quat
from offboard.setpoints import AttitudeSetpoint
from offboard.state import VehicleState


class FixedAttitudePilot:
    """Holds one attitude and normalised thrust, the reference at the start: a law gone
    wrong (thrust low: it sinks; tilted: it drifts away) that the tracking guard ends."""

    def __init__(
        self, start: VehicleState, roll_rad: float, thrust_norm: float, hover: float
    ) -> None:
        x, y, z = (float(c) for c in start.pos_m)
        self.trajectory = HeldStart(Waypoint(target_m=(x, y, z), duration_s=60.0))
        self.start = start.pos_m.copy()
        self.hover = hover
        q_enu_flu = rotmat_to_quat(rotmat_from_euler_zyx(roll_rad, 0.0, 0.0))
        self.setpoint = AttitudeSetpoint(frames.quat_enu_flu_to_ned_frd(q_enu_flu), np.zeros(3),
                                         thrust_norm)  # fmt: skip

    def step(self, state: VehicleState, age_s: float = 0.0) -> PilotStep:
        return PilotStep(self.setpoint, None, self.start, self.hover)

    def resume(self, state: VehicleState) -> None:
        pass

    def set_observing(self, on: bool) -> None:
        pass
