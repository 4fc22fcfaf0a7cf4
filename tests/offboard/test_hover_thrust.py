"""The hover thrust estimate (offboard.hover_thrust): it converges on the vehicle's hover
thrust from a wrong start, through a drag the file has wrong; it holds when told to; bad
samples leave it alone; and the law's thrust range and setpoints follow it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mission.airframes import controller_model, load_airframe
from mission.config import load_mission
from offboard.controller import FLMPCController
from offboard.hover_thrust import HoverThrustEstimator, HoverThrustParams, starting_hover
from offboard.mpc import acceleration_bounds
from offboard.setpoints import SetpointMode, normalize_thrust

G = 9.81


def _fly_vertically(
    estimator: HoverThrustEstimator, hover: float, drag: float, seconds: float
) -> list[float]:
    """A vehicle that hovers at ``hover`` with drag ``drag`` per mass, on a thrust that climbs
    and sinks (0.3 Hz), sampled at 100 Hz; the estimate after each sample."""
    dt, v, estimates = 0.01, 0.0, []
    for k in range(round(seconds / dt)):
        thrust = hover * (1.0 + 0.1 * math.sin(2.0 * math.pi * 0.3 * k * dt))
        v += dt * (G * thrust / hover - G - drag * v)
        estimates.append(estimator.update((k + 1) * dt, v, thrust))
    return estimates


def test_that_the_estimate_converges_from_the_files_value_through_a_wrong_drag() -> None:
    # the 3 kg ArduPilot-like quad flown on sih-quadx's file: hover 0.365 against 0.49,
    # drag per mass 0.24 against 1.0
    estimator = HoverThrustEstimator(0.4905, HoverThrustParams(), G, drag_per_mass_1_s=1.0)
    estimates = _fly_vertically(estimator, hover=0.365, drag=0.24, seconds=10.0)
    assert estimates[-1] == pytest.approx(0.365, rel=0.01)
    assert estimator.settled and estimator.relative_std < 0.02


def test_that_a_held_source_never_moves() -> None:
    for source in ("vehicle", "file"):
        estimator = HoverThrustEstimator(0.4905, HoverThrustParams(source=source), G, 1.0)
        assert _fly_vertically(estimator, hover=0.3, drag=1.0, seconds=3.0)[-1] == pytest.approx(
            0.4905, rel=1e-12
        )


def test_that_non_finite_and_repeated_samples_leave_the_estimate_alone() -> None:
    estimator = HoverThrustEstimator(0.5, HoverThrustParams(), G, 0.0)
    estimator.update(0.0, 0.0, 0.5)
    for t, v, thrust in (
        (0.01, math.nan, 0.5),
        (0.01, 0.0, math.inf),
        (math.nan, 0.0, 0.5),
        (0.0, 0.0, 0.5),
    ):
        assert estimator.update(t, v, thrust) == 0.5


def test_that_a_jolt_is_rejected_as_an_outlier() -> None:
    estimator = HoverThrustEstimator(0.5, HoverThrustParams(), G, 0.0)
    estimator.update(0.0, 0.0, 0.5)
    estimator.update(0.01, 0.0, 0.5)
    estimator.update(0.02, 5.0, 0.5)  # 500 m/s^2 in one sample
    assert estimator.rejected == 1 and estimator.hover == pytest.approx(0.5, rel=1e-3)


@pytest.mark.parametrize(
    ("params", "vehicle", "expected"),
    [
        (HoverThrustParams(), 0.365, 0.365),
        (HoverThrustParams(), 0.46, 0.46),  # within 10 % of the file's: trusted
        (HoverThrustParams(), None, 0.49),  # not read
        (HoverThrustParams(), 0.0, 0.49),  # not a hover thrust a vehicle flies with
        (HoverThrustParams(estimate_from="file"), 0.365, 0.49),
        (HoverThrustParams(source="vehicle"), 0.365, 0.365),
        (HoverThrustParams(source="file"), 0.365, 0.49),
    ],
)
def test_where_the_flight_starts_from(
    params: HoverThrustParams, vehicle: float | None, expected: float
) -> None:
    hover, std = starting_hover(params, 0.49, vehicle)
    assert hover == expected
    # the vehicle's own figure is trusted more than the file's (no hold at the start) where
    # the two agree; where they do not, either may be stale
    agree = vehicle is not None and abs(vehicle - 0.49) <= 0.049
    assert std == (params.vehicle_std if expected == vehicle and agree else params.initial_std)


def test_that_setpoints_normalise_by_the_vehicles_hover_thrust() -> None:
    model = controller_model(load_airframe("sih-quadx"))
    hover_n = model.hover_thrust_n
    assert normalize_thrust(hover_n, model) == pytest.approx(model.hover_thrust_normalized)
    assert normalize_thrust(hover_n, model, 0.365) == pytest.approx(0.365)
    assert normalize_thrust(1.1 * hover_n, model, 0.365) == pytest.approx(1.1 * 0.365)
    assert normalize_thrust(math.nan, model, 0.365) == 0.365


def test_that_the_laws_thrust_range_follows_the_hover_thrust() -> None:
    mission = load_mission("helix-sih")
    model = controller_model(load_airframe("sih-quadx"))
    law = FLMPCController(model, mission.controller, mission.trajectory_for(), inner_loop=True)
    law.set_hover_thrust(0.7358)  # sih-quadx with 1.5 times the mass
    assert law.thrust_max_n == pytest.approx(model.hover_thrust_n / 0.7358)
    chains = law.mpc.chains
    # the plan may still climb: three quarters of the headroom above hover
    headroom = law.params.mpc.thrust_headroom * law.thrust_max_n / model.mass_kg
    assert chains[2].box_hi == pytest.approx(0.75 * (headroom - G), rel=1e-9)
    assert chains[0].box_hi == chains[1].box_hi == -chains[0].box_lo
    # ... and the tilt box gives way: the corner of the box within the thrust range
    assert 2.0 * chains[0].box_hi ** 2 + (G + chains[2].box_hi) ** 2 == pytest.approx(headroom**2)
    law.set_hover_thrust(model.hover_thrust_normalized)  # back to the file: its own bounds
    h, _, hi = acceleration_bounds(
        math.radians(45.0), 0.0, headroom * 0.7358 / model.hover_thrust_normalized, G, 0.8
    )
    assert (chains[0].box_hi, chains[2].box_hi) == pytest.approx((h, hi))


def test_that_a_light_vehicle_keeps_the_whole_tilt_box() -> None:
    h, lo, hi = acceleration_bounds(math.radians(45.0), 0.0, 0.85 * G / 0.245, G, 0.8)
    assert h == pytest.approx(0.8 * G / math.sqrt(2.0)) and lo == pytest.approx(-0.2 * G)
    assert 2.0 * h * h + (G + hi) ** 2 == pytest.approx((0.85 * G / 0.245) ** 2)
    with pytest.raises(ValueError):
        acceleration_bounds(math.radians(45.0), 0.0, 0.99 * G, G, 0.8)  # cannot hover


def test_that_the_pilot_learns_from_the_thrust_it_sent() -> None:
    from offboard.pilots import FlmpcPilot
    from offboard.state import VehicleState

    mission = load_mission("helix-sih")
    model = controller_model(load_airframe("sih-quadx"))
    law = FLMPCController(model, mission.controller, mission.trajectory_for(), inner_loop=True)
    estimator = HoverThrustEstimator(0.4905, HoverThrustParams(), G, model.drag_per_mass_1_s)
    pilot = FlmpcPilot(law, model, SetpointMode.ATTITUDE, 0.01, estimator)
    # a vehicle that hovers at 0.4 (lighter than the file): it climbs on what is sent
    v, z, hover = 0.0, 0.0, 0.4
    level = np.array([1.0, 0.0, 0.0, 0.0])
    for k in range(300):
        state = VehicleState(
            0.01 * k, np.array([0.0, 0.0, z]), np.array([0.0, 0.0, v]), level, np.zeros(3)
        )
        thrust = pilot.step(state).setpoint.thrust_norm  # type: ignore[union-attr]
        for _ in range(10):  # 1 kHz plant
            v += 0.001 * (G * thrust / hover - G - model.drag_per_mass_1_s * v)
            z += 0.001 * v
    assert pilot.hover_thrust == pytest.approx(hover, rel=0.03)
    assert abs(z) < 0.3  # and the law held its height meanwhile


def test_that_the_snap_weight_through_an_inner_loop_is_its_own() -> None:
    """sih-quadx: 1e-5 on the rotors, 3e-4 through an attitude loop, 3e-3 through a rate
    loop, for every chain while the hover thrust is not known; once it has settled the z
    chain (its thrust passes no inner loop) takes weight_snap_vertical."""
    mission = load_mission("helix-sih")
    model = controller_model(load_airframe("sih-quadx"))
    mp = mission.controller.mpc
    assert (mp.weight_snap, mp.weight_snap_inner_loop, mp.weight_snap_rates) == (1e-5, 3e-4, 3e-3)
    vertical = mp.weight_snap_vertical
    assert vertical is not None and vertical < mp.weight_snap_inner_loop
    for inner_loop, rate_loop, weight, settled_z in (
        (False, False, 1e-5, 1e-5),
        (True, False, 3e-4, vertical),
        (True, True, 3e-3, vertical),
    ):
        law = FLMPCController(model, mission.controller, mission.trajectory_for(),
                              inner_loop=inner_loop, rate_loop=rate_loop)  # fmt: skip
        weights = [float(chain.Fbar[0, 0]) for chain in law.mpc.chains[:3]]
        assert weights == [weight] * 3  # not told the hover thrust has settled
        law.set_hover_settled(True)
        weights = [float(chain.Fbar[0, 0]) for chain in law.mpc.chains[:3]]
        assert weights == [weight, weight, settled_z]
        law.set_hover_settled(False)
        assert [float(chain.Fbar[0, 0]) for chain in law.mpc.chains[:3]] == [weight] * 3


def test_that_the_pilot_tells_the_law_when_the_hover_thrust_has_settled() -> None:
    from offboard.pilots import FlmpcPilot

    mission = load_mission("helix-sih")
    model = controller_model(load_airframe("sih-quadx"))
    vertical = mission.controller.mpc.weight_snap_vertical
    for start_std, z_weight in ((0.05, vertical), (0.15, 3e-4)):  # the vehicle's agrees, or not
        law = FLMPCController(model, mission.controller, mission.trajectory_for(), inner_loop=True)
        estimator = HoverThrustEstimator(0.4905, HoverThrustParams(), G, model.drag_per_mass_1_s,
                                         start_std)  # fmt: skip
        FlmpcPilot(law, model, SetpointMode.ATTITUDE, 0.01, estimator)
        assert float(law.mpc.chains[2].Fbar[0, 0]) == z_weight
