"""The physics' RK4 steps: compiled (numba, the fast extra) and as Python, the same."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sitl_plant import rigid_body
from sitl_plant.wind import GustWind, SumOfSinesWind, SumWind, accel_ned_many

ROOT = Path(__file__).resolve().parents[2]

# A 2 s flight of the paper airframe with a motor lag, in gusts, from a tilted, spinning
# start, its rotor commands changing every 10 ms; prints the 13 rigid-body floats.
FLIGHT = """
import dataclasses, json, math
import numpy as np
from mission.airframes import load_airframe
from sitl_plant.physics import Plant, PlantState
from sitl_plant.wind import GustWind
airframe = dataclasses.replace(load_airframe("paper"), motor_time_constant_s=0.02)
plant = Plant(airframe, wind=GustWind((0.3, 0.2, 0.1), 0.5, 11), ground_down_m=None)
plant.reset(PlantState(pos_ned_m=np.zeros(3), vel_ned_m_s=np.array([1.0, -0.5, 0.2]),
                       q_wxyz=np.array([0.98, 0.1, -0.15, 0.05]),
                       rates_frd_rad_s=np.array([0.5, -0.3, 0.2]),
                       rotor_speeds_rad_s=airframe.hover_rotor_speeds_rad_s()))
hover = airframe.hover_rotor_speeds_rad_s()
for k in range(200):
    plant.step(hover * (1.0 + 0.05 * np.sin(0.1 * k + np.arange(4))), 0.01)
print(json.dumps(list(plant.rigid_body_state())))
"""


def fly(disable_jit: bool) -> list[float]:
    env = dict(os.environ, PYTHONPATH=str(ROOT), NUMBA_DISABLE_JIT="1" if disable_jit else "0")
    out = subprocess.run(
        [sys.executable, "-c", FLIGHT], env=env, capture_output=True, text=True, check=True
    )
    state: list[float] = json.loads(out.stdout.strip().splitlines()[-1])
    return state


@pytest.mark.skipif(not rigid_body.COMPILED, reason="numba (the fast extra) is not installed")
def test_that_the_compiled_steps_fly_the_python_steps_to_the_bit() -> None:
    compiled, python = fly(disable_jit=False), fly(disable_jit=True)
    assert compiled == python


def test_that_many_wind_samples_equal_one_at_a_time_to_the_bit() -> None:
    gusts = GustWind((0.3, 0.2, 0.1), 0.5, 11, order=2)
    sines = SumOfSinesWind([[(0.15, 0.03, 0.0)], [(0.1, 2.0, 1.0)], []])
    times = np.concatenate(([-1.0, 0.0], np.random.default_rng(3).uniform(0.0, 30.0, 500)))
    for model in (gusts, sines, SumWind([gusts, sines])):
        many = accel_ned_many(model, times)
        assert many.shape == (times.shape[0], 3)
        assert many.tolist() == [list(model.accel_ned(t)) for t in times.tolist()]
