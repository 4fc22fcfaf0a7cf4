"""The law's own states between steps that do not come a period apart (a real-time loop
locked to a 100 Hz stream from a 250 Hz autopilot tick steps 8 and 12 ms apart), and
what the observer takes the vehicle to have flown when a sample is older than the step."""

import math

import numpy as np
import pytest

from mission.trajectories import Helix
from offboard.controller import MAX_CATCH_UP_PERIODS, FLMPCController
from offboard.controller_params import ControllerParams
from offboard.model import VehicleModel
from offboard.pilots import FlmpcPilot, PositionTargetPilot
from offboard.rotations import rotmat_from_euler_zyx, rotmat_to_quat
from offboard.setpoints import SetpointMode
from offboard.state import VehicleState

MODEL = VehicleModel(2.0, (1.25, 1.25, 2.5), 0.0, 64.0, (3.4, 3.4, 0.39), drag_per_mass_1_s=0.1)
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
PERIOD = 0.01
# no wall-clock budget on the solver: a loaded machine must not change a step's plan
PARAMS = ControllerParams()


def _state(t_s: float, z_m: float = 0.0, q=LEVEL) -> VehicleState:
    return VehicleState(
        t_s, np.array([0.0, 0.0, z_m]), np.zeros(3), np.asarray(q, float), np.zeros(3)
    )


def _thrust_at_step_start(out) -> float:
    """``xi1`` the step linearised at: level, ``W``'s vertical acceleration is xi1/m - g."""
    return (out.W[10] + MODEL.gravity_m_s2) * MODEL.mass_kg


@pytest.mark.parametrize("gap_s", [0.008, 0.010, 0.012, 0.0, 0.5])
def test_that_a_step_takes_the_thrust_integrators_to_its_own_time(gap_s: float) -> None:
    """The first step ramps the thrust (the vehicle is 1 m below the reference); the next
    step starts from the thrust polynomial evaluated ``gap_s`` after it, capped at
    MAX_CATCH_UP_PERIODS (beyond, the vehicle holds the last setpoint, not the ramp)."""
    law = FLMPCController(MODEL, PARAMS, Helix())
    first = law.update(_state(0.0, z_m=-1.0))
    u1 = first.xi2_n_s / PERIOD  # from xi2 = 0: the step's thrust acceleration
    assert abs(u1) > 1.0  # a ramp worth checking
    xi1_0 = first.xi1_n - 0.5 * u1 * PERIOD * PERIOD  # back to the step's start (xi2 was 0)
    second = law.update(_state(gap_s, z_m=-1.0))
    s = min(gap_s, MAX_CATCH_UP_PERIODS * PERIOD)
    assert _thrust_at_step_start(second) == pytest.approx(xi1_0 + 0.5 * u1 * s * s, abs=1e-9)


def test_that_steps_a_period_apart_start_where_the_last_one_left_the_thrust() -> None:
    law = FLMPCController(MODEL, PARAMS, Helix())
    out = law.update(_state(0.13, z_m=-1.0))
    # 0.14 - 0.13 is not 0.01 in floating point: lockstep stays exactly on the plan
    assert _thrust_at_step_start(law.update(_state(0.14, z_m=-1.0))) == pytest.approx(
        out.xi1_n, abs=1e-12
    )


def test_that_a_delayed_sample_is_modelled_with_the_thrust_sent_before_it_and_its_own_attitude() -> (
    None
):
    """A vehicle hanging still at a 0.3 rad roll, seen 30 ms late: the observer's model
    acceleration is the thrust of the last step before each sample along the *sample's*
    tilt (the predicted state is level, and the law's thrust state has moved on), so the
    estimate explains the stillness: d_hat = -(T R e3 / m - g e3)."""
    law = FLMPCController(MODEL, PARAMS, Helix())
    assert law.observer is not None
    tilted = rotmat_to_quat(rotmat_from_euler_zyx(0.3, 0.0, 0.0))
    sent = [
        law.update(_state(k * PERIOD, z_m=-1.0), _state(k * PERIOD - 0.03, q=tilted)).thrust_n
        for k in range(4)
    ]
    assert sent[1] != sent[0]  # a ramp: which step's thrust is taken matters
    law.observer.reset()
    law.update(_state(0.04), _state(0.005, q=tilted))
    d_hat = law.update(_state(0.05), _state(0.015, q=tilted)).d_hat
    # the samples at 5 and 15 ms: the thrusts of the steps at 0 and 10 ms, averaged
    mean_thrust = 0.5 * (sent[0] + sent[1])
    expected = -np.array([0.0, -math.sin(0.3), math.cos(0.3)]) * mean_thrust / MODEL.mass_kg
    expected[2] += MODEL.gravity_m_s2
    blend = 1.0 - math.exp(-ControllerParams().observer.bandwidth_rad_s * PERIOD)
    np.testing.assert_allclose(d_hat, blend * expected, atol=1e-9)


@pytest.mark.parametrize("pilot_kind", ["flmpc", "baseline"])
def test_that_a_delayed_sample_is_compared_with_the_reference_at_its_own_time(
    pilot_kind: str,
) -> None:
    """The logged and guarded tracking error of a sample 50 ms old: against the reference
    where the sample was taken, not where the reference is now (the helix moves at
    0.31 m/s: 16 mm of error that is not there)."""
    helix = Helix()
    law = FLMPCController(MODEL, PARAMS, helix)
    pilot = (
        FlmpcPilot(law, MODEL, SetpointMode.ATTITUDE, 0.2)
        if pilot_kind == "flmpc"
        else PositionTargetPilot(helix)
    )
    pilot.step(_state(1.0))  # the FL-MPC predicts from its last acceleration from here on
    step = pilot.step(_state(1.01), age_s=0.05)
    np.testing.assert_allclose(
        step.ref_pos_m, helix.evaluate(np.array([1.01])).pos_derivs_m[0, 0], atol=1e-12
    )
    assert (
        np.linalg.norm(step.ref_pos_m - helix.evaluate(np.array([1.06])).pos_derivs_m[0, 0]) > 0.01
    )
