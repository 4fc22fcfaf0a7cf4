"""Taking over again after a link loss (``FLMPCController.resume``): the wind estimate
survives the gap; what referred to the law's own last commands does not."""

import numpy as np
import pytest

from mission.trajectories import Helix
from offboard.controller import FLMPCController
from offboard.controller_params import ControllerParams
from offboard.model import VehicleModel
from offboard.setpoints import SetpointMode
from offboard.state import VehicleState

MODEL = VehicleModel(2.0, (1.25, 1.25, 2.5), 0.0, 64.0, (3.4, 3.4, 0.39), drag_per_mass_1_s=0.1)
WIND = np.array([0.3, -0.2, 0.1])  # m/s^2, z-up world
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


def _state(t_s: float, vel: tuple[float, float, float]) -> VehicleState:
    return VehicleState(t_s, np.zeros(3), np.array(vel, float), LEVEL, np.zeros(3))


def _flown_until_the_gap() -> FLMPCController:
    """A controller whose observer holds WIND and last saw the vehicle at rest at 1 s."""
    controller = FLMPCController(MODEL, ControllerParams(), Helix())
    assert controller.observer is not None
    controller.observer.reset(WIND)
    controller.update(_state(1.0, (0.0, 0.0, 0.0)))
    return controller


# 3 s later the failsafe has been flying: the vehicle moves at 1 m/s along x
AFTER_THE_GAP = _state(4.0, (1.0, 0.0, 0.0))


def test_that_resuming_keeps_the_wind_estimate_across_the_gap() -> None:
    controller = _flown_until_the_gap()
    controller.resume(AFTER_THE_GAP)
    out = controller.update(AFTER_THE_GAP)
    np.testing.assert_allclose(out.d_hat, WIND, atol=1e-12)


def test_that_without_resuming_the_gap_would_be_read_as_disturbance() -> None:
    # the velocity change over the gap, less the law's own acceleration, is no wind
    out = _flown_until_the_gap().update(AFTER_THE_GAP)
    assert np.linalg.norm(out.d_hat - WIND) > 0.1


def test_that_resuming_restarts_thrust_at_what_holds_the_vehicle_against_the_estimate() -> None:
    controller = _flown_until_the_gap()
    controller.xi1, controller.xi2 = 40.0, 25.0  # what the law last commanded, long ago
    controller.resume(AFTER_THE_GAP)
    need = (
        np.array([0.0, 0.0, MODEL.gravity_m_s2])
        - WIND
        + MODEL.drag_per_mass_1_s * AFTER_THE_GAP.vel_m_s
    )
    assert controller.xi1 == pytest.approx(MODEL.mass_kg * np.linalg.norm(need), rel=1e-12)
    assert controller.xi2 == 0.0


def test_that_a_stale_sample_stepped_on_again_and_again_leaves_the_estimate_alone() -> None:
    # telemetry stops: the loop steps on the last sample, older each time, predicted ahead
    # over its age; the observer must not read its own prediction as disturbance
    from offboard.pilots import FlmpcPilot

    controller = FLMPCController(MODEL, ControllerParams(), Helix())
    assert controller.observer is not None
    controller.observer.reset(WIND)
    pilot = FlmpcPilot(controller, MODEL, SetpointMode.ATTITUDE, lead_s=0.0)
    last = _state(1.0, (0.5, 0.0, 0.0))
    pilot.step(last, age_s=0.002)
    estimates = [pilot.step(last, age_s=0.002 + 0.01 * k).output.d_hat for k in range(1, 50)]  # type: ignore[union-attr]
    np.testing.assert_allclose(estimates, [WIND] * len(estimates), atol=1e-12)
