"""EKF2's parameters as PX4 SIH runs them (``EstimatorSpec``) and the estimate the
vehicle publishes (``EstimatedState``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from sitl_plant.quat import Quat

V3 = tuple[float, float, float]

CONSTANTS_ONE_G = 9.80665  # PX4's gravity, as EKF2 uses it


@dataclass(frozen=True)
class EstimatorSpec:
    """EKF2's parameters as PX4 SIH runs them (reference capture's PARAM_VALUEs)."""

    delay_max_s: float = 0.2  # EKF2_DELAY_MAX (200 ms)
    predict_period_s: float = 0.01  # EKF2_PREDICT_US (10 000 us)
    accel_noise: float = 0.35  # EKF2_ACC_NOISE, m/s^2
    gyro_noise: float = 0.015  # EKF2_GYR_NOISE, rad/s
    accel_bias_noise: float = 0.003  # EKF2_ACC_B_NOISE, m/s^3
    gyro_bias_noise: float = 0.001  # EKF2_GYR_B_NOISE, rad/s^2
    gps_pos_noise: float = 0.5  # EKF2_GPS_P_NOISE, m
    gps_vel_noise: float = 0.3  # EKF2_GPS_V_NOISE, m/s
    gps_pos_gate: float = 5.0  # EKF2_GPS_P_GATE, SD
    gps_vel_gate: float = 5.0  # EKF2_GPS_V_GATE, SD
    baro_noise: float = 3.5  # EKF2_BARO_NOISE, m
    baro_gate: float = 5.0  # EKF2_BARO_GATE, SD
    baro_bias_nsd: float = 0.13  # EKF2 height bias estimator, m/s/sqrt(Hz)
    mag_noise: float = 0.05  # EKF2_MAG_NOISE, gauss
    mag_gate: float = 3.0  # EKF2_MAG_GATE, SD
    tau_vel_s: float = 0.25  # EKF2_TAU_VEL
    tau_pos_s: float = 0.25  # EKF2_TAU_POS
    angle_err_init_rad: float = 0.1  # EKF2_ANGERR_INIT
    gyro_bias_init_rad_s: float = 0.1  # EKF2_GBIAS_INIT
    accel_bias_init_m_s2: float = 0.2  # EKF2_ABIAS_INIT
    align_s: float = 0.2  # accelerometer / magnetometer averaging before the first state
    gravity_m_s2: float = CONSTANTS_ONE_G

    def __post_init__(self) -> None:
        for name in ("delay_max_s", "predict_period_s", "tau_vel_s", "tau_pos_s", "align_s"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")


class EstimatedState(NamedTuple):
    """The published estimate (output predictor, at the newest IMU sample): NED / FRD
    floats; ``rates_frd_rad_s`` is the bias-corrected gyro. Level at the origin until the
    estimator has aligned (``Estimator.aligned``)."""

    pos_ned_m: V3
    vel_ned_m_s: V3
    q_wxyz: Quat
    rates_frd_rad_s: V3
