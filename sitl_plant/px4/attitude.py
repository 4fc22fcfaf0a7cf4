"""Attitude control: PX4's ``mc_att_control`` AttitudeControl (attitude setpoint ->
body-rate setpoint)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from sitl_plant.floats import V3, Vec, clamp, quat4
from sitl_plant.px4.control_params import Px4Params
from sitl_plant.quat import Quat, qbetween, qbody_z, qcanonical, qconj, qmul, qnormalize


class AttitudeController:
    """Quaternion attitude P controller with tilt priority (Brescianini et al. 2013, as
    PX4's AttitudeControl).

    The desired attitude is split into the tilt that aligns the thrust axis and a yaw
    rotation about it; the yaw part is scaled by ``MC_YAW_WEIGHT`` (and the yaw gain by
    its inverse, so the small-error yaw gain stays ``MC_YAW_P``), which lets roll/pitch
    errors be corrected first.
    """

    def __init__(self, params: Px4Params) -> None:
        self._yaw_w = min(max(params.mc_yaw_weight, 0.0), 1.0)
        yaw_gain = params.mc_yaw_p / self._yaw_w if self._yaw_w > 1e-4 else params.mc_yaw_p
        self._gain: V3 = (float(params.mc_roll_p), float(params.mc_pitch_p), float(yaw_gain))
        self._rate_limit: V3 = (
            math.radians(params.mc_rollrate_max),
            math.radians(params.mc_pitchrate_max),
            math.radians(params.mc_yawrate_max),
        )

    def update(
        self, q_sp_wxyz: ArrayLike, q_wxyz: ArrayLike, yaw_rate_ff_rad_s: float = 0.0
    ) -> Vec:
        """Body-rate setpoint (3,) in rad/s, FRD.

        ``q_sp_wxyz``, ``q_wxyz``: desired and current attitude, FRD -> NED (normalised
        here). ``yaw_rate_ff_rad_s``: feed-forward rotation rate about the world down axis
        (NaN = none), mapped into the body frame. The result is clamped to
        ``MC_*RATE_MAX``.
        """
        return np.array(self.rates_sp(quat4(q_sp_wxyz), quat4(q_wxyz), yaw_rate_ff_rad_s))

    def rates_sp(self, q_sp_wxyz: Quat, q_wxyz: Quat, yaw_rate_ff_rad_s: float = 0.0) -> V3:
        """``update`` on float tuples: the body-rate setpoint as a float tuple."""
        q = qnormalize(q_wxyz)
        qd = qnormalize(q_sp_wxyz)

        # reduced desired attitude: the shortest rotation of the thrust axis, yaw ignored
        qd_red = qbetween(qbody_z(q), qbody_z(qd))
        if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
            # thrust axes opposite: full attitude control gives no yaw input anyway
            qd_red = qd
        else:
            qd_red = qmul(qd_red, q)

        # qd = qd_red * q_dyaw: scale the remaining yaw rotation by the yaw weight
        q_mix = qcanonical(qmul(qconj(qd_red), qd))
        w_mix = clamp(q_mix[0], -1.0, 1.0)
        z_mix = clamp(q_mix[3], -1.0, 1.0)
        q_dyaw = (
            math.cos(self._yaw_w * math.acos(w_mix)),
            0.0,
            0.0,
            math.sin(self._yaw_w * math.asin(z_mix)),
        )
        qd = qmul(qd_red, q_dyaw)

        # error quaternion, sin(alpha/2)-scaled axis as the error vector
        _, ex, ey, ez = qcanonical(qmul(qconj(q), qd))
        gx, gy, gz = self._gain
        rx, ry, rz = 2.0 * ex * gx, 2.0 * ey * gy, 2.0 * ez * gz

        if math.isfinite(yaw_rate_ff_rad_s):
            # world z axis expressed in the body frame: third row of R(q)
            w, x, y, z = q
            ff = yaw_rate_ff_rad_s
            rx += 2.0 * (x * z - w * y) * ff
            ry += 2.0 * (y * z + w * x) * ff
            rz += (1.0 - 2.0 * (x * x + y * y)) * ff

        lx, ly, lz = self._rate_limit
        return clamp(rx, -lx, lx), clamp(ry, -ly, ly), clamp(rz, -lz, lz)
