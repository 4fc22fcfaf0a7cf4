"""What the autopilot knows of the vehicle: the true state, or its sensors and estimate.

By default the SITL's "estimator" is perfect: the loops and the telemetry read the
plant's true state. With sensor noise (``SIM_SENS_NOISE`` 1) each control tick samples
PX4 SIH's sensors (``sitl_plant.sensors``), passes them through the injected failures
(``sitl_plant.failures``) and updates the EKF2-like estimate (``sitl_plant.ekf2``), which
the loops then fly on, as PX4's fly on EKF2's.
"""

from __future__ import annotations

import math

import numpy as np

from sitl_plant.ekf2.estimator import Estimator
from sitl_plant.ekf2.spec import EstimatedState, EstimatorSpec
from sitl_plant.failures import Failures
from sitl_plant.flight_tasks import TaskState
from sitl_plant.floats import V3, Vec
from sitl_plant.geodetic import GeodeticOrigin
from sitl_plant.physics import Plant
from sitl_plant.quat import quat_to_euler_zyx
from sitl_plant.sensors import Sensors, SensorSpec

# The rigid-body state as the autopilot knows it, float tuples (NED / FRD): the true
# state, or with sensor noise the estimate. One type for both: the loops take either.
NavigationState = EstimatedState


class Navigation:
    """The state source of the autopilot, per control tick (``update``).

    ``sensor_noise`` off: ``sensors`` and ``estimator`` are None and every read is the
    plant's truth. On: ``update`` samples the sensors at ``t_s`` and steps the estimator
    (period ``control_period_s``, s), whose state ``state`` then returns until the next
    tick. ``origin`` is the NED origin the GPS reports WGS-84 around; ``seed`` the
    sensors' noise.
    """

    def __init__(
        self,
        plant: Plant,
        failures: Failures,
        *,
        sensor_noise: bool,
        origin: GeodeticOrigin,
        seed: int,
        control_period_s: float,
    ) -> None:
        self.plant = plant
        self.failures = failures
        self.sensors: Sensors | None = None
        self.estimator: Estimator | None = None
        self._estimate: NavigationState | None = None  # the estimate of the last tick
        if sensor_noise:
            self.sensors = Sensors(SensorSpec(), seed, origin)
            self.estimator = Estimator(
                EstimatorSpec(), control_period_s, home_alt_m=origin.alt_m,
                mag_field_ned_gauss=self.sensors.spec.mag_field_ned_gauss,
                earth_rate_ned_rad_s=self.sensors.earth_rate_ned_rad_s,
            )  # fmt: skip
            self._estimate = self.estimator.state

    @property
    def estimate(self) -> NavigationState | None:
        """The estimate of the last control tick (None without sensor noise)."""
        return self._estimate

    @property
    def state(self) -> NavigationState:
        """The state the autopilot knows now: the truth, or the last tick's estimate."""
        if self._estimate is not None:
            return self._estimate
        return self.truth()

    def truth(self) -> NavigationState:
        y = self.plant.rigid_body_state()
        return NavigationState(y[0:3], y[3:6], y[6:10], y[10:13])  # type: ignore[arg-type]

    def update(self, t_s: float) -> NavigationState:
        """This control tick's state: the truth, or the sensors sampled at ``t_s`` and
        the estimate updated with them."""
        truth = self.truth()
        sensors, estimator = self.sensors, self.estimator
        if sensors is None or estimator is None:
            return truth
        imu = sensors.imu(
            t_s, self.plant.specific_force_frd_floats(), truth.rates_frd_rad_s, truth.q_wxyz
        )
        slow = sensors.sample_slow(t_s, truth.pos_ned_m, truth.vel_ned_m_s, truth.q_wxyz)
        gps, baro, mag = self.failures.slow(*slow)
        sample = self.failures.imu(imu)
        if sample is not None:  # no IMU: the estimate stops where it was
            estimator.update(sample, gps, baro, mag)
        nav = self._estimate = estimator.state
        return nav

    def accelerometer(self) -> V3:
        """Specific force (m/s^2, body FRD): the truth, or the last IMU sample."""
        if self.sensors is not None and self.sensors.latest_imu is not None:
            return self.sensors.latest_imu.accel_frd_m_s2
        return self.plant.specific_force_frd_floats()

    def specific_force_frd(self) -> Vec:
        """``accelerometer`` as an array (3,)."""
        if self.sensors is not None and self.sensors.latest_imu is not None:
            return np.array(self.sensors.latest_imu.accel_frd_m_s2)
        return self.plant.specific_force_frd()

    def height_above_ground(self, down_m: float) -> float:
        """Height (m) of a point ``down_m`` over the plant's ground (inf without one)."""
        ground = self.plant.ground_down_m
        return math.inf if ground is None else max(ground - down_m, 0.0)

    def distance_to_ground(self, nav_down_m: float) -> float:
        """Height over the ground as the autopilot knows it: from ``nav_down_m`` on the
        true state; with sensor noise the distance sensor's (SIH's is noise-free: the
        true height)."""
        if self._estimate is not None:
            return self.height_above_ground(self.plant.rigid_body_state()[2])
        return self.height_above_ground(nav_down_m)

    def task_state(self, t_s: float, s: NavigationState) -> TaskState:
        """What a flight task sees of ``s`` at ``t_s``."""
        _, _, yaw = quat_to_euler_zyx(s.q_wxyz)
        return TaskState(
            t_s=t_s,
            pos_ned_m=s.pos_ned_m,
            vel_ned_m_s=s.vel_ned_m_s,
            yaw_rad=yaw,
            height_above_ground_m=self.distance_to_ground(s.pos_ned_m[2]),
        )
