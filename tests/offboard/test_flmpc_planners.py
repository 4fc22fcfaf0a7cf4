"""The FL-MPC's planners built ahead of the flight (``FlmpcPlanners``): a law that takes
them flies as one that builds its own, and a run builds them before it connects, so that
nothing is set up between the switch to offboard and the first step."""

from __future__ import annotations

import numpy as np
import pytest

from mission.config import load_mission
from mission.offboard_run import flying_pilot, plan_run
from mission.trajectories import Helix
from offboard import flmpc_planners
from offboard.controller import FLMPCController
from offboard.controller_params import ControllerParams
from offboard.flmpc_planners import FlmpcPlanners
from offboard.model import VehicleModel
from offboard.process import FlightStart
from offboard.state import VehicleState

MODEL = VehicleModel(2.0, (1.25, 1.25, 2.5), 0.0, 64.0, (3.4, 3.4, 0.39), drag_per_mass_1_s=0.1)
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


def _state(t_s: float) -> VehicleState:
    return VehicleState(t_s, np.array([0.0, 0.1 * t_s, -0.5]), np.zeros(3), LEVEL, np.zeros(3))


def test_that_a_law_on_planners_built_ahead_flies_as_one_that_builds_its_own() -> None:
    params = ControllerParams()
    own = FLMPCController(MODEL, params, Helix(), inner_loop=True)
    ahead = FLMPCController(MODEL, params, Helix(), inner_loop=True,
                            planners=FlmpcPlanners(MODEL, params, inner_loop=True))  # fmt: skip
    for law in (own, ahead):
        law.set_hover_thrust(0.45)  # the bounds follow the vehicle's hover thrust in both
    for k in range(30):
        a, b = own.update(_state(0.01 * k)), ahead.update(_state(0.01 * k))
        assert (a.thrust_n, a.torque_n_m.tolist(), a.V.tolist()) == (
            b.thrust_n, b.torque_n_m.tolist(), b.V.tolist(),
        )  # fmt: skip


@pytest.mark.parametrize(
    "other",
    [
        {"inner_loop": False},
        {"wall_clock": True},
        {"model": VehicleModel(2.5, (1.25, 1.25, 2.5), 0.0, 64.0, (3.4, 3.4, 0.39))},
        {"params": ControllerParams(rate_hz=50.0)},
    ],
    ids=["setpoint path", "wall clock", "model", "parameters"],
)
def test_that_planners_built_for_another_law_are_refused(other: dict) -> None:
    built = {"model": MODEL, "params": ControllerParams(), "inner_loop": True, "wall_clock": False}
    built.update(other)
    planners = FlmpcPlanners(built.pop("model"), built.pop("params"), **built)
    with pytest.raises(ValueError, match="another model, parameters or setpoint path"):
        FLMPCController(MODEL, ControllerParams(), Helix(), inner_loop=True, planners=planners)


@pytest.mark.parametrize("mode", ["attitude", "rates", "torque"])
def test_that_a_run_builds_the_solvers_before_the_switch_and_the_pilot_none(
    monkeypatch: pytest.MonkeyPatch, mode: str
) -> None:
    plan = plan_run(
        load_mission("helix-sih"), setpoint_mode=mode, lockstep=False, duration_s=5.0,
        controller="flmpc", quiet_streams=None, autopilot="px4", set_guid_options=False,
        lockstep_spin_s=0.0, position_timeout_s=None, actuator_setpoints=True,
    )  # fmt: skip
    make_pilot = flying_pilot(plan)  # before the link opens

    def no_set_up(*args: object, **kwargs: object) -> None:
        pytest.fail("an OSQP set-up after the switch")

    monkeypatch.setattr(flmpc_planners, "CondensedMpc", no_set_up)
    start = FlightStart(_state(11.0), lockstep=False, hover_thrust_start=0.49,
                        hover_thrust_start_std=0.05)  # fmt: skip
    pilot = make_pilot(start)
    assert pilot.step(_state(0.0)).setpoint is not None
    # lockstep ruled out or in at connect: the solvers' time limit differs, so built then
    monkeypatch.undo()
    planned_realtime = flying_pilot(plan)
    built: list[bool] = []
    original = flmpc_planners.FlmpcPlanners.__init__

    def counting(self: FlmpcPlanners, *args: object, **kwargs: object) -> None:
        built.append(bool(kwargs["wall_clock"]))
        original(self, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(flmpc_planners.FlmpcPlanners, "__init__", counting)
    planned_realtime(FlightStart(_state(11.0), True, 0.49, 0.05))
    assert built == [False]  # the lockstep flight's own, without a wall-clock limit
