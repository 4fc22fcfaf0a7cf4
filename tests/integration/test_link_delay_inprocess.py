"""The FL-MPC flying the SITL vehicle's PX4 cascade in process, through a link with
delay, jitter and loss each way (1 ms resolution, seeded): attitude setpoints stay
robust when the chains take the plan's jerk, not the one implied by delayed body rates.

The same figures over real UDP through the relay are tests/integration/test_link_faults.py;
this one is deterministic and needs no sockets.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque

import numpy as np
import pytest

from mission.airframes import controller_model, load_airframe
from mission.config import load_mission
from mission.sim import vehicle_state_from_truth
from mission.trajectories import Relative
from mission.trajectory_specs import build_trajectory
from offboard.autopilot import PX4
from offboard.controller import FLMPCController
from offboard.controller_params import ControllerParams
from offboard.pilots import FlmpcPilot
from offboard.rotations import euler_zyx_from_rotmat, quat_to_rotmat
from offboard.setpoints import AttitudeSetpoint, SetpointMode, lead_time_s
from sitl_plant.modes import MainMode, ModeFlag
from sitl_plant.vehicle import Vehicle

DURATION_S = 15.0
TICK_S = 0.001


def send_as_px4_profile(vehicle: Vehicle, sp: object) -> None:
    """SET_ATTITUDE_TARGET as flmpc's link sends it to PX4: the body rates only if the
    profile sends them (``AutopilotProfile.attitude_body_rates``)."""
    assert isinstance(sp, AttitudeSetpoint)
    rates = sp.body_rates_frd if PX4.attitude_body_rates else (math.nan,) * 3
    vehicle.set_attitude_target(sp.q_ned_frd, rates, sp.thrust_norm)


def _hovering_in_offboard(airframe_name: str) -> Vehicle:
    vehicle = Vehicle(load_airframe(airframe_name))
    hover = vehicle.airframe.hover_thrust_normalized
    level, free = (1.0, 0.0, 0.0, 0.0), (math.nan,) * 3
    vehicle.run_until(2.1)
    assert vehicle.command_arm(True).accepted
    for _ in range(20):
        vehicle.set_attitude_target(level, free, 1.2 * hover)
        vehicle.step(0.01)
    assert vehicle.command_set_mode(
        int(ModeFlag.CUSTOM_MODE_ENABLED), MainMode.OFFBOARD, 0
    ).accepted
    while vehicle.t_s < 8.0:  # climb to ~4 m, then hover thrust: still climbing at ~2 m/s
        vehicle.set_attitude_target(
            level, free, 1.05 * hover if vehicle.height_above_ground_m < 4.0 else hover
        )
        vehicle.step(0.01)
    return vehicle


def _hovering_still(airframe_name: str) -> Vehicle:
    """As above, then the climb taken out: a hover at rest, as after PX4's takeoff."""
    vehicle = _hovering_in_offboard(airframe_name)
    hover = vehicle.airframe.hover_thrust_normalized
    while vehicle.t_s < 14.0:
        climb = vehicle_state_from_truth(0.0, vehicle.plant_state).vel_m_s[2]
        vehicle.set_attitude_target(
            (1.0, 0.0, 0.0, 0.0), (math.nan,) * 3, hover * (1.0 - 0.3 * climb)
        )
        vehicle.step(0.01)
    return vehicle


def _helix_from_here(
    vehicle: Vehicle, params: ControllerParams, duration_s: float
) -> tuple[Relative, FlmpcPilot]:
    """The helix mission's reference from the vehicle's pose, and the FL-MPC flying it in
    attitude mode with the mission's inner-loop lead."""
    mission = load_mission("helix")
    model = controller_model(load_airframe(mission.airframe))
    il = mission.inner_loop
    lead = lead_time_s(
        SetpointMode.ATTITUDE,
        1.0 / params.rate_hz,
        il.attitude_time_constant_s,
        il.rate_time_constant_s,
        il.model_lag,
    )
    start = vehicle_state_from_truth(0.0, vehicle.plant_state)
    yaw = euler_zyx_from_rotmat(quat_to_rotmat(start.q_wxyz))[2]
    trajectory = Relative(build_trajectory(mission.trajectory, duration_s), tuple(start.pos_m), yaw)
    law = FLMPCController(model, params, trajectory, inner_loop=True)
    return trajectory, FlmpcPilot(law, model, SetpointMode.ATTITUDE, lead)


def fly(
    jerk_feedback: str, delay_ms: float = 0.0, jitter_ms: float = 0.0, loss: float = 0.0
) -> float:
    """Whole-run 3D RMSE (m, true state) of the helix in attitude mode."""
    mission = load_mission("helix")
    params = dataclasses.replace(mission.controller, jerk_feedback=jerk_feedback)
    vehicle = _hovering_in_offboard(mission.airframe)
    period = 1.0 / params.rate_hz
    trajectory, pilot = _helix_from_here(vehicle, params, DURATION_S)
    rng = np.random.default_rng(7)
    downlink: deque = deque()
    uplink: deque = deque()
    t0, latest, errors = vehicle.t_s, None, []
    per_period = round(period / TICK_S)

    def arrival(t: float) -> float:
        return t + 1e-3 * max(0.0, delay_ms + rng.uniform(-jitter_ms, jitter_ms))

    for k in range(round(DURATION_S / period)):
        for j in range(per_period):
            t = vehicle.t_s - t0
            if j == 0:
                sample = vehicle_state_from_truth(t, vehicle.plant_state)
                if rng.random() >= loss:
                    downlink.append((arrival(t), sample))
                ref = trajectory.evaluate(np.array([t])).pos_derivs_m[0, 0]
                errors.append(float(np.linalg.norm(sample.pos_m - ref)))
            while downlink and downlink[0][0] <= t + 1e-9:
                latest = downlink.popleft()[1]
            if j == 0 and latest is not None:
                step = pilot.step(latest, t - latest.t_s)  # its age, as the process predicts
                if rng.random() >= loss:
                    uplink.append((arrival(t), step.setpoint))
            while uplink and uplink[0][0] <= t + 1e-9:
                send_as_px4_profile(vehicle, uplink.popleft()[1])
            vehicle.step(TICK_S)
        del k
    return float(np.sqrt(np.mean(np.square(errors))))


@pytest.fixture(scope="module")
def clean_rmse_m() -> float:
    return fly("auto")


@pytest.fixture(scope="module")
def lossy_rmse_m() -> float:
    """The default through 20 +- 10 ms and 10 % loss each way."""
    return fly("auto", delay_ms=20.0, jitter_ms=10.0, loss=0.1)


def test_that_attitude_setpoints_through_a_lossy_delayed_link_at_most_double_the_error(
    clean_rmse_m: float, lossy_rmse_m: float
) -> None:
    lossy = lossy_rmse_m
    print(
        f"attitude mode, helix {DURATION_S:g} s: clean {clean_rmse_m:.4f} m, 20 +- 10 ms and 10 % loss each way {lossy:.4f} m"
    )
    assert clean_rmse_m <= 0.06
    assert lossy <= 2.0 * clean_rmse_m


def test_that_twice_that_delay_each_way_still_flies_the_helix(clean_rmse_m: float) -> None:
    """40 +- 10 ms each way (a loaded companion computer's telemetry path): the observer
    models each sample with the thrust sent before it was measured. With the law's own
    thrust and the predicted attitude instead, this flight diverged (48.9 m RMSE)."""
    slow = fly("auto", delay_ms=40.0, jitter_ms=10.0, loss=0.1)
    print(f"attitude mode, helix {DURATION_S:g} s: 40 +- 10 ms and 10 % loss each way {slow:.4f} m")
    assert slow <= 1.5 * clean_rmse_m


def test_that_the_default_jerk_beats_the_measured_one_through_the_same_link(
    clean_rmse_m: float, lossy_rmse_m: float
) -> None:
    """Why ``auto`` takes the plan's jerk with an inner loop: the measured one, through
    the same link, multiplies the error (1.1 m in the investigation, 25x). Asserted: the
    default is the better one (an improved ``measured`` fails this only once it is better
    than the default, when the default should change)."""
    measured = fly("measured", delay_ms=20.0, jitter_ms=10.0, loss=0.1)
    print(f"jerk 'measured' through a 20 +- 10 ms, 10 % loss link: {measured:.4f} m "
          f"({measured / clean_rmse_m:.1f}x the default's clean figure)")  # fmt: skip
    assert measured > lossy_rmse_m


def fly_stream_locked(delay_ms: float, duration_s: float = 10.0) -> float:
    """The helix from a hover at rest, timed as the real-time loop and the SITL time it:
    the vehicle streams its state at 100 Hz on its 4 ms tick (8 and 12 ms apart), the law
    steps on each sample as it arrives (or 15 ms after the last step without one), and
    each way takes ``delay_ms``. Returns the largest error (m) over the last third."""
    mission = load_mission("helix")
    vehicle = _hovering_still(mission.airframe)
    period = 1.0 / mission.controller.rate_hz
    trajectory, pilot = _helix_from_here(vehicle, mission.controller, duration_s)
    downlink: deque = deque()
    uplink: deque = deque()
    latest, last_sent, last_step, errors = None, -1.0, -1.0, []
    for k in range(round(duration_s / TICK_S)):
        t = k * TICK_S
        if k % 4 == 0 and t - last_sent >= period - 1e-9:
            last_sent = t
            sample = vehicle_state_from_truth(t, vehicle.plant_state)
            downlink.append((t + delay_ms * 1e-3, sample))
            errors.append(
                float(
                    np.linalg.norm(
                        sample.pos_m - trajectory.evaluate(np.array([t])).pos_derivs_m[0, 0]
                    )
                )
            )
        fresh = False
        while downlink and downlink[0][0] <= t + 1e-9:
            latest, fresh = downlink.popleft()[1], True
        due = (
            fresh and t - last_step >= 0.5 * period - 1e-9
        ) or t - last_step >= 1.5 * period - 1e-9
        if latest is not None and due:
            last_step = t
            uplink.append((t + delay_ms * 1e-3, pilot.step(latest, t - latest.t_s).setpoint))
        while uplink and uplink[0][0] <= t + 1e-9:
            send_as_px4_profile(vehicle, uplink.popleft()[1])
        vehicle.step(TICK_S)
    return max(errors[len(errors) * 2 // 3 :])


def test_that_from_a_hover_the_stream_locked_loop_stands_20_ms_each_way() -> None:
    """The real-time loop's own timing from a hover at rest: with the thrust taken a lag
    ahead with the attitude (as before) the vertical loop kept oscillating here (0.10 m), and at 30 ms it diverged; with steps a fixed
    period apart in the law's integrators it stood 25 ms each way."""
    tail = fly_stream_locked(20.0)
    print(
        f"attitude mode, helix from a hover, stream-locked steps, 20 ms each way: largest error over the last third {tail:.4f} m"
    )
    assert tail < 0.02
