"""The vehicle's float quaternions (``sitl_plant.quat``) and float helpers
(``sitl_plant.floats``) against their definitions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_plant.floats import float_list
from sitl_plant.quat import qfrom_euler_zyx, qfrom_yaw, qmul, qrotate


@pytest.mark.parametrize("yaw_rad", [0.0, 0.3, -2.0, math.pi, 7.0])
def test_that_a_heading_alone_is_the_euler_quaternion_with_level_roll_and_pitch(
    yaw_rad: float,
) -> None:
    np.testing.assert_allclose(qfrom_yaw(yaw_rad), qfrom_euler_zyx(0.0, 0.0, yaw_rad), atol=1e-15)


def test_that_a_heading_turns_north_towards_east_and_its_negative_undoes_it() -> None:
    q = qfrom_yaw(math.pi / 2)
    np.testing.assert_allclose(qrotate(q, (1.0, 0.0, 0.0)), (0.0, 1.0, 0.0), atol=1e-15)
    np.testing.assert_allclose(
        qmul(qfrom_yaw(-0.7), qfrom_yaw(0.7)), (1.0, 0.0, 0.0, 0.0), atol=1e-15
    )


def test_that_float_list_flattens_flat_and_nested_values_alike() -> None:
    assert float_list((1, 2.5)) == [1.0, 2.5]
    assert float_list([[1, 2], [3, 4]]) == [1.0, 2.0, 3.0, 4.0]
    assert float_list(np.arange(3)) == [0.0, 1.0, 2.0]
