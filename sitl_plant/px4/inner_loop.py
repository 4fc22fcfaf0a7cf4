"""The inner loop as the SITL runs it: gyro filtering as PX4's
``sensors/vehicle_angular_velocity``, then attitude -> rate -> allocation -> rotor speeds
for ``Plant.step``."""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

from sitl_plant.airframe import Airframe
from sitl_plant.floats import V3, Vec, clamp, quat4, vec3
from sitl_plant.px4.allocation import Allocation, ControlAllocator
from sitl_plant.px4.attitude import AttitudeController
from sitl_plant.px4.control_params import Px4Params
from sitl_plant.px4.filters import LowPass2p
from sitl_plant.px4.rate import RateController
from sitl_plant.quat import Quat


class VehicleState(Protocol):
    """What the inner loop reads (``sitl_plant.physics.PlantState`` has it)."""

    @property
    def q_wxyz(self) -> ArrayLike: ...  # FRD -> NED

    @property
    def rates_frd_rad_s(self) -> ArrayLike: ...


class _GyroFilter:
    """``vehicle_angular_velocity``: the rate the controller sees (``IMU_GYRO_CUTOFF``
    Butterworth) and its derivative (backward difference of the unfiltered rate through
    an ``IMU_DGYRO_CUTOFF`` Butterworth)."""

    def __init__(self, params: Px4Params) -> None:
        self._rate_lpf = LowPass2p(params.imu_gyro_cutoff)
        self._accel_lpf = LowPass2p(params.imu_dgyro_cutoff)
        self._prev: V3 | None = None

    def update(self, rates_frd_rad_s: V3, dt_s: float) -> tuple[V3, V3]:
        dt = clamp(float(dt_s), 0.0002, 0.02)  # PX4's guard
        x, y, z = rates_frd_rad_s
        prev = self._prev
        if prev is None:
            accel_raw: V3 = (0.0, 0.0, 0.0)
        else:
            accel_raw = ((x - prev[0]) / dt, (y - prev[1]) / dt, (z - prev[2]) / dt)
        self._prev = rates_frd_rad_s
        return self._rate_lpf.apply(rates_frd_rad_s, dt), self._accel_lpf.apply(accel_raw, dt)


class InnerLoop:
    """Attitude -> rate -> allocation -> rotor speeds, one call per inner-loop tick.

    Call a ``step_*`` method every ``period_s`` (``rate_hz`` >= 250 Hz; PX4 runs its rate
    loop at the gyro rate, 250-1000 Hz) with the plant state, then advance the plant by
    the same period with the returned rotor speeds (rad/s, ``Plant.step``). The period
    must be a whole number of physics steps: ``Plant.step`` rounds durations (400 Hz on a
    1000 Hz plant would advance 2 ms per 2.5 ms tick). Thrust is normalised collective
    thrust in [0, 1] (``u * max_rotor_thrust`` per rotor). The ``*as_floats`` forms take
    the state as float tuples and return a list, for a caller that runs every tick.

    On sih-quadx at 250-1000 Hz this reproduces PX4 SITL's measured steps within 10 %
    (10 deg roll/pitch: 90 % at 0.42 s, PX4 0.434 s; 60 deg/s rate: 90 % at 0.132 s,
    PX4 0.143-0.173 s), PX4's figures including about 12 ms of MAVLink latency.
    """

    def __init__(
        self, airframe: Airframe, params: Px4Params | None = None, rate_hz: float = 250.0
    ) -> None:
        if not rate_hz >= 250.0:
            raise ValueError(f"rate_hz {rate_hz!r}: the inner loop runs at 250 Hz or faster")
        self.params = params if params is not None else Px4Params.defaults()
        self.rate_hz = float(rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self.attitude = AttitudeController(self.params)
        self.rate = RateController(self.params)
        self.allocator = ControlAllocator(airframe, airmode=self.params.mc_airmode)
        self._gyro = _GyroFilter(self.params)
        self._last_rates_sp: V3 = (0.0, 0.0, 0.0)
        self._last_allocation: Allocation | None = None

    @property
    def last_rates_sp_floats(self) -> V3:
        return self._last_rates_sp

    @property
    def last_motor_commands_floats(self) -> tuple[float, ...]:
        if self._last_allocation is None:
            return (0.0,) * self.allocator.effectiveness.shape[1]
        return self._last_allocation.motor_commands

    def reset(self) -> None:
        """Back to the initial state (PX4 on disarm)."""
        self.rate.reset()
        self._gyro = _GyroFilter(self.params)

    def step_attitude(
        self,
        q_sp_wxyz: ArrayLike,
        thrust_norm: float,
        yaw_rate_ff_rad_s: float,
        state: VehicleState,
        dt_s: float,
        landed: bool = False,
    ) -> Vec:
        """Attitude setpoint (FRD -> NED) + collective thrust -> rotor speeds (n,) rad/s."""
        return np.array(
            self.step_attitude_floats(
                quat4(q_sp_wxyz), thrust_norm, yaw_rate_ff_rad_s,
                quat4(state.q_wxyz), vec3(state.rates_frd_rad_s), dt_s, landed,
            )
        )  # fmt: skip

    def step_attitude_floats(
        self,
        q_sp_wxyz: Quat,
        thrust_norm: float,
        yaw_rate_ff_rad_s: float,
        q_wxyz: Quat,
        rates_frd_rad_s: V3,
        dt_s: float,
        landed: bool = False,
    ) -> list[float]:
        """``step_attitude`` with the attitude and the body rates as float tuples."""
        rates_sp = self.attitude.rates_sp(q_sp_wxyz, q_wxyz, yaw_rate_ff_rad_s)
        return self.step_rates_floats(rates_sp, thrust_norm, rates_frd_rad_s, dt_s, landed)

    def step_rates(
        self,
        rates_sp_frd_rad_s: ArrayLike,
        thrust_norm: float,
        state: VehicleState,
        dt_s: float,
        landed: bool = False,
    ) -> Vec:
        """Body-rate setpoint (3,) rad/s FRD + collective thrust -> rotor speeds (n,)."""
        return np.array(
            self.step_rates_floats(
                vec3(rates_sp_frd_rad_s), thrust_norm, vec3(state.rates_frd_rad_s), dt_s,
                landed,
            )
        )  # fmt: skip

    def step_rates_floats(
        self,
        rates_sp_frd_rad_s: V3,
        thrust_norm: float,
        rates_frd_rad_s: V3,
        dt_s: float,
        landed: bool = False,
    ) -> list[float]:
        """``step_rates`` with the setpoint and the body rates as float tuples."""
        rates, accel = self._gyro.update(rates_frd_rad_s, dt_s)
        self._last_rates_sp = rates_sp_frd_rad_s
        torque = self.rate.torque(rates_sp_frd_rad_s, rates, accel, dt_s, landed)
        return self._allocate(torque, thrust_norm)

    def step_torque(
        self, torque_norm: ArrayLike, thrust_norm: float, state: VehicleState, dt_s: float
    ) -> Vec:
        """Normalised torque (3,) FRD + collective thrust -> rotor speeds (n,) rad/s."""
        return np.array(
            self.step_torque_floats(
                vec3(torque_norm), thrust_norm, vec3(state.rates_frd_rad_s), dt_s
            )
        )

    def step_torque_floats(
        self, torque_norm: V3, thrust_norm: float, rates_frd_rad_s: V3, dt_s: float
    ) -> list[float]:
        """``step_torque`` with the torque and the body rates as float tuples."""
        self._gyro.update(rates_frd_rad_s, dt_s)  # keep the filters warm
        return self._allocate(torque_norm, thrust_norm)

    def _allocate(self, torque: V3, thrust_norm: float) -> list[float]:
        result = self.allocator.allocate_floats(torque, (0.0, 0.0, -float(thrust_norm)))
        self.rate.set_saturation_flags(result.positive, result.negative)
        self._last_allocation = result
        return self.allocator.rotor_speeds_floats(result.motor_commands)
