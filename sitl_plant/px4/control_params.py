"""The PX4 parameters the control cascade reads (``Px4Params``), with PX4's defaults."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Any


@dataclass(frozen=True)
class Px4Params:
    """PX4 parameters used by the cascade; field = PX4 name in lower case, PX4 units.

    Defaults are PX4's (v1.15+; checked against a v1.18 development SITL parameter dump),
    e.g. ``mc_roll_p`` is ``MC_ROLL_P``. Build from a PX4-style dict with
    ``Px4Params.from_dict`` (keys in either case; parameters the cascade does not use,
    such as ``CA_ROTOR*`` or ``SIH_*``, are ignored).
    """

    # mc_att_control
    mc_roll_p: float = 4.0  # MC_ROLL_P (1/s)
    mc_pitch_p: float = 4.0  # MC_PITCH_P (1/s)
    mc_yaw_p: float = 2.8  # MC_YAW_P (1/s)
    mc_yaw_weight: float = 0.4  # MC_YAW_WEIGHT (-), yaw vs tilt priority
    mc_rollrate_max: float = 220.0  # MC_ROLLRATE_MAX (deg/s)
    mc_pitchrate_max: float = 220.0  # MC_PITCHRATE_MAX (deg/s)
    mc_yawrate_max: float = 200.0  # MC_YAWRATE_MAX (deg/s)
    # mc_rate_control (torques in normalised units per rad/s)
    mc_rollrate_p: float = 0.15  # MC_ROLLRATE_P
    mc_rollrate_i: float = 0.2  # MC_ROLLRATE_I
    mc_rollrate_d: float = 0.003  # MC_ROLLRATE_D
    mc_rollrate_ff: float = 0.0  # MC_ROLLRATE_FF
    mc_rollrate_k: float = 1.0  # MC_ROLLRATE_K
    mc_pitchrate_p: float = 0.15  # MC_PITCHRATE_P
    mc_pitchrate_i: float = 0.2  # MC_PITCHRATE_I
    mc_pitchrate_d: float = 0.003  # MC_PITCHRATE_D
    mc_pitchrate_ff: float = 0.0  # MC_PITCHRATE_FF
    mc_pitchrate_k: float = 1.0  # MC_PITCHRATE_K
    mc_yawrate_p: float = 0.2  # MC_YAWRATE_P
    mc_yawrate_i: float = 0.1  # MC_YAWRATE_I
    mc_yawrate_d: float = 0.0  # MC_YAWRATE_D
    mc_yawrate_ff: float = 0.0  # MC_YAWRATE_FF
    mc_yawrate_k: float = 1.0  # MC_YAWRATE_K
    mc_rr_int_lim: float = 0.3  # MC_RR_INT_LIM (normalised torque)
    mc_pr_int_lim: float = 0.3  # MC_PR_INT_LIM
    mc_yr_int_lim: float = 0.3  # MC_YR_INT_LIM
    mc_yaw_tq_cutoff: float = 2.0  # MC_YAW_TQ_CUTOFF (Hz), 0 = off
    # sensors/vehicle_angular_velocity
    imu_gyro_cutoff: float = 40.0  # IMU_GYRO_CUTOFF (Hz), rate fed to the controller, 0 = off
    imu_dgyro_cutoff: float = 20.0  # IMU_DGYRO_CUTOFF (Hz), D-term (30 Hz before v1.15)
    # control_allocator
    mc_airmode: int = 0  # MC_AIRMODE: 0 off, 1 roll/pitch, 2 roll/pitch/yaw
    # mc_pos_control
    mpc_xy_p: float = 0.95  # MPC_XY_P (1/s)
    mpc_z_p: float = 1.0  # MPC_Z_P (1/s)
    mpc_xy_vel_p_acc: float = 1.8  # MPC_XY_VEL_P_ACC (1/s)
    mpc_xy_vel_i_acc: float = 0.4  # MPC_XY_VEL_I_ACC (1/s^2)
    mpc_xy_vel_d_acc: float = 0.2  # MPC_XY_VEL_D_ACC (-)
    mpc_z_vel_p_acc: float = 4.0  # MPC_Z_VEL_P_ACC (1/s)
    mpc_z_vel_i_acc: float = 2.0  # MPC_Z_VEL_I_ACC (1/s^2)
    mpc_z_vel_d_acc: float = 0.0  # MPC_Z_VEL_D_ACC (-)
    mpc_xy_vel_max: float = 12.0  # MPC_XY_VEL_MAX (m/s)
    mpc_z_vel_max_up: float = 3.0  # MPC_Z_VEL_MAX_UP (m/s)
    mpc_z_vel_max_dn: float = 1.5  # MPC_Z_VEL_MAX_DN (m/s)
    mpc_thr_hover: float = 0.5  # MPC_THR_HOVER (normalised)
    mpc_thr_min: float = 0.12  # MPC_THR_MIN (normalised)
    mpc_thr_max: float = 1.0  # MPC_THR_MAX (normalised)
    mpc_thr_xy_marg: float = 0.3  # MPC_THR_XY_MARG (normalised)
    mpc_tiltmax_air: float = 45.0  # MPC_TILTMAX_AIR (deg)
    mpc_veld_lp: float = 5.0  # MPC_VELD_LP (Hz), velocity-derivative low-pass

    @classmethod
    def defaults(cls) -> Px4Params:
        """PX4's default values."""
        return cls()

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> Px4Params:
        """Defaults overridden by ``values`` (PX4 names, any case, PX4 units).

        Keys that are not parameters of this cascade are ignored, so a full PX4 parameter
        dump can be passed. A value that is not a finite number raises ValueError naming
        the parameter.
        """
        known = {f.name: f for f in fields(cls)}
        updates: dict[str, Any] = {}
        for key, raw in values.items():
            name = key.lower()
            if name not in known:
                continue
            try:
                value = float(raw)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"PX4 parameter {key}: {raw!r} is not a number") from exc
            if not math.isfinite(value):
                raise ValueError(f"PX4 parameter {key}: {raw!r} is not finite")
            if name == "mc_airmode":
                if value not in (0.0, 1.0, 2.0):
                    raise ValueError(f"PX4 parameter {key}: {raw!r}, expected 0, 1 or 2")
                updates[name] = int(value)
            else:
                updates[name] = value
        return replace(cls(), **updates)
