"""Position control: PX4's ``mc_pos_control`` PositionControl (position P -> velocity
PID -> acceleration -> thrust vector) and the ``ControlMath`` functions it uses,
``bodyzToAttitude`` among them (``thrust_to_attitude``)."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from sitl_plant.floats import (
    FLT_EPSILON,
    V3,
    Vec,
    clamp,
    cross,
    div,
    dot3,
    finite_or_zero,
    norm3,
    vec3,
)
from sitl_plant.px4.control_params import Px4Params
from sitl_plant.px4.filters import BlockDerivative
from sitl_plant.quat import Quat, qfrom_dcm

G_M_S2 = 9.80665  # PX4 CONSTANTS_ONE_G, used by PositionControl


_NAN3: V3 = (math.nan, math.nan, math.nan)


def thrust_to_attitude(thrust_ned: ArrayLike, yaw_sp_rad: float) -> tuple[Vec, float]:
    """Attitude (FRD -> NED quaternion, wxyz) whose body ``-z`` points along the thrust
    vector ``thrust_ned`` (3,) with heading ``yaw_sp_rad``, and the collective thrust
    ``|thrust_ned|`` (normalised): PX4's ``ControlMath::bodyzToAttitude``."""
    q, thrust = _thrust_to_attitude(vec3(thrust_ned), float(yaw_sp_rad))
    return np.array(q), thrust


def _thrust_to_attitude(thrust_ned: V3, yaw_sp_rad: float) -> tuple[Quat, float]:
    tx, ty, tz = thrust_ned
    body_z: V3 = (-tx, -ty, -tz)
    if dot3(body_z, body_z) < FLT_EPSILON:
        body_z = (0.0, 0.0, 1.0)  # no direction: level
    n = norm3(body_z)
    body_z = (body_z[0] / n, body_z[1] / n, body_z[2] / n)
    # desired yaw direction in the horizontal plane, rotated by pi/2
    y_c = (-math.sin(yaw_sp_rad), math.cos(yaw_sp_rad), 0.0)
    bx, by, bz = cross(y_c, body_z)
    if body_z[2] < 0.0:
        bx, by, bz = -bx, -by, -bz  # keep the nose forward when inverted
    if abs(body_z[2]) < 1e-6:
        bx, by, bz = 0.0, 0.0, 1.0  # thrust horizontal: yaw undefined
    n = math.sqrt(bx * bx + by * by + bz * bz)
    body_x = (div(bx, n), div(by, n), div(bz, n))
    body_y = cross(body_z, body_x)
    rows = (
        (body_x[0], body_y[0], body_z[0]),
        (body_x[1], body_y[1], body_z[1]),
        (body_x[2], body_y[2], body_z[2]),
    )
    return qfrom_dcm(rows), norm3(thrust_ned)


def _add_if_not_nan(setpoint: float, addition: float) -> float:
    """PX4 ``ControlMath::addIfNotNan``: a NaN setpoint takes the addition, a NaN addition
    leaves the setpoint."""
    if not math.isfinite(setpoint):
        return addition
    return setpoint + addition if math.isfinite(addition) else setpoint


def _constrain_xy(
    v0: tuple[float, float], v1: tuple[float, float], max_norm: float
) -> tuple[float, float]:
    """PX4 ``ControlMath::constrainXY``: ``v0 + v1`` limited to ``max_norm``, keeping as
    much of ``v0`` (the priority part) as possible."""
    (x0, y0), (x1, y1) = v0, v1
    tx, ty = x0 + x1, y0 + y1
    n0 = math.sqrt(x0 * x0 + y0 * y0)
    if math.sqrt(tx * tx + ty * ty) <= max_norm:
        return tx, ty
    dx, dy = x1 - x0, y1 - y0
    if n0 >= max_norm or math.sqrt(dx * dx + dy * dy) < 0.001:
        return div(x0, n0) * max_norm, div(y0, n0) * max_norm
    n1 = math.sqrt(x1 * x1 + y1 * y1)
    ux, uy = div(x1, n1), div(y1, n1)
    if n0 < 0.001:
        return ux * max_norm, uy * max_norm
    m = ux * x0 + uy * y0
    c = (x0 * x0 + y0 * y0) - max_norm * max_norm
    s = -m + math.sqrt(m * m - c)
    return x0 + ux * s, y0 + uy * s


def _limit_tilt(body_unit: V3, world_unit: V3, max_angle_rad: float) -> V3:
    """PX4 ``ControlMath::limitTilt``: rotate ``body_unit`` towards ``world_unit`` until
    the angle between them is at most ``max_angle_rad``."""
    dot = dot3(body_unit, world_unit)
    angle = min(math.acos(clamp(dot, -1.0, 1.0)), max_angle_rad)
    (bx, by, bz), (wx, wy, wz) = body_unit, world_unit
    rejection = (bx - dot * wx, by - dot * wy, bz - dot * wz)
    if dot3(rejection, rejection) < FLT_EPSILON:
        rejection = (1.0, 0.0, 0.0)
    n = norm3(rejection)
    c, s = math.cos(angle), math.sin(angle)
    rx, ry, rz = rejection
    return c * wx + s * rx / n, c * wy + s * ry / n, c * wz + s * rz / n


class PositionControlOutput(NamedTuple):
    """Attitude setpoint for the inner loop (SET_ATTITUDE_TARGET semantics)."""

    q_sp_wxyz: Vec  # FRD -> NED
    thrust_norm: float  # collective thrust, normalised (body -z)
    yaw_sp_rad: float  # heading used (the current yaw when the setpoint was NaN)


class PositionController:
    """PX4's PositionControl: position P -> velocity PID -> acceleration -> thrust.

    Setpoint semantics exactly as PX4: per axis, a NaN position means "not controlled"
    (velocity control from the velocity setpoint), a NaN velocity with a finite position
    means pure position control, and a finite value besides a controlled state is a
    feed-forward. Velocity gains are PX4 >= 1.13's ``*_ACC`` (acceleration units). Every
    axis needs a finite position, velocity or acceleration setpoint, and x and y come in
    pairs; otherwise ``update`` raises ValueError (PX4 reports the setpoint invalid).
    """

    def __init__(self, params: Px4Params) -> None:
        self._gain_pos = vec3((params.mpc_xy_p, params.mpc_xy_p, params.mpc_z_p))
        self._gain_vel_p = vec3(
            (params.mpc_xy_vel_p_acc, params.mpc_xy_vel_p_acc, params.mpc_z_vel_p_acc)
        )
        self._gain_vel_i = vec3(
            (params.mpc_xy_vel_i_acc, params.mpc_xy_vel_i_acc, params.mpc_z_vel_i_acc)
        )
        self._gain_vel_d = vec3(
            (params.mpc_xy_vel_d_acc, params.mpc_xy_vel_d_acc, params.mpc_z_vel_d_acc)
        )
        self._lim_vel_xy = params.mpc_xy_vel_max
        self._lim_vel_up = params.mpc_z_vel_max_up
        self._lim_vel_down = params.mpc_z_vel_max_dn
        # enough thrust vector length must remain to infer an attitude
        self._lim_thr_min = max(params.mpc_thr_min, 10e-4)
        self._lim_thr_max = params.mpc_thr_max
        self._lim_thr_xy_margin = params.mpc_thr_xy_marg
        self._lim_tilt = math.radians(params.mpc_tiltmax_air)
        self._veld_lp_hz = params.mpc_veld_lp
        self._hover_thrust = params.mpc_thr_hover
        self.reset()

    def reset(self) -> None:
        """Zero the velocity integrator and the velocity-derivative filter."""
        self._vel_int: V3 = (0.0, 0.0, 0.0)
        self._vel_deriv = BlockDerivative(self._veld_lp_hz)
        self._vel_sp: V3 = _NAN3
        self._acc_sp: V3 = _NAN3
        self._thr_sp: V3 = _NAN3

    @property
    def vel_sp_ned_m_s(self) -> Vec:
        """Velocity setpoint (3,) of the last update (NED, m/s; NaN: not controlled)."""
        return np.array(self._vel_sp)

    @property
    def acc_sp_ned_m_s2(self) -> Vec:
        """Acceleration setpoint (3,) of the last update (NED, m/s^2)."""
        return np.array(self._acc_sp)

    @property
    def thrust_sp_ned(self) -> Vec:
        """Thrust vector (3,) of the last update (NED, normalised)."""
        return np.array(self._thr_sp)

    @property
    def hover_thrust(self) -> float:
        return self._hover_thrust

    @property
    def velocity_integral(self) -> Vec:
        """Velocity integrator state (3,), m/s^2."""
        return np.array(self._vel_int)

    def set_velocity_integral(self, values: ArrayLike) -> None:
        """Overwrite the velocity integrator (3,), e.g. to carry it over to new gains."""
        self._vel_int = vec3(values)

    def update_hover_thrust(self, hover_thrust_new: float) -> None:
        """Change the hover thrust without a thrust jump (PX4 ``updateHoverThrust``: the
        vertical integrator absorbs the difference)."""
        if hover_thrust_new > FLT_EPSILON:
            a_z = self._acc_sp[2] if math.isfinite(self._acc_sp[2]) else 0.0
            ix, iy, iz = self._vel_int
            iz += (a_z - G_M_S2) * self._hover_thrust / hover_thrust_new + G_M_S2 - a_z
            self._vel_int = (ix, iy, iz)
            self._hover_thrust = float(hover_thrust_new)

    def update(
        self,
        pos_sp_ned_m: ArrayLike,
        vel_sp_ned_m_s: ArrayLike,
        acc_sp_ned_m_s2: ArrayLike,
        yaw_sp_rad: float,
        pos_ned_m: ArrayLike,
        vel_ned_m_s: ArrayLike,
        dt_s: float,
        yaw_rad: float = math.nan,
    ) -> PositionControlOutput:
        """One control step (NED, SI). Setpoints (3,) each may hold NaN (see the class).

        ``yaw_sp_rad`` NaN holds the current heading ``yaw_rad`` (then required).
        ``dt_s`` is clamped to [2 ms, 40 ms] as PX4 does (PX4 runs this at 50-100 Hz).
        """
        q, thrust, yaw = self.update_floats(
            vec3(pos_sp_ned_m), vec3(vel_sp_ned_m_s), vec3(acc_sp_ned_m_s2),
            float(yaw_sp_rad), vec3(pos_ned_m), vec3(vel_ned_m_s), dt_s, float(yaw_rad),
        )  # fmt: skip
        return PositionControlOutput(np.array(q), thrust, yaw)

    def update_floats(
        self,
        pos_sp: V3,
        vel_sp: V3,
        acc_sp: V3,
        yaw_sp_rad: float,
        pos: V3,
        vel: V3,
        dt_s: float,
        yaw_rad: float = math.nan,
    ) -> tuple[Quat, float, float]:
        """``update`` on float tuples: ``(q_sp_wxyz, thrust_norm, yaw_sp_rad)``."""
        self._check_setpoint(pos_sp, vel_sp, acc_sp, pos, vel)
        if not math.isfinite(yaw_sp_rad):
            if not math.isfinite(yaw_rad):
                raise ValueError("yaw_sp_rad is NaN: pass the current yaw_rad to hold it")
            yaw_sp_rad = yaw_rad
        # mc_pos_control's guard on the loop period
        dt = min(max(float(dt_s), 0.002), 0.04)
        vel_dot = self._vel_deriv.update(vel, dt)

        vel_sp = self._position_control(pos_sp, vel_sp, pos)
        acc_sp, thr_sp = self._velocity_control(vel_sp, acc_sp, vel, vel_dot, dt)

        self._vel_sp = vel_sp
        self._acc_sp = acc_sp
        self._thr_sp = thr_sp
        q_sp, thrust_norm = _thrust_to_attitude(thr_sp, yaw_sp_rad)
        return q_sp, thrust_norm, yaw_sp_rad

    @staticmethod
    def _check_setpoint(pos_sp: V3, vel_sp: V3, acc_sp: V3, pos: V3, vel: V3) -> None:
        isfinite = math.isfinite
        fp = [isfinite(v) for v in pos_sp]
        fv = [isfinite(v) for v in vel_sp]
        fa = [isfinite(v) for v in acc_sp]
        for i, name in enumerate("xyz"):
            if not (fp[i] or fv[i] or fa[i]):
                raise ValueError(f"axis {name}: no finite position, velocity or acceleration")
            if fp[i] and not isfinite(pos[i]):
                raise ValueError(f"axis {name}: position controlled but the position is NaN")
            if fv[i] and not isfinite(vel[i]):
                raise ValueError(f"axis {name}: velocity controlled but the velocity is NaN")
        for label, finite in (("position", fp), ("velocity", fv), ("acceleration", fa)):
            if finite[0] != finite[1]:
                raise ValueError(f"{label} setpoint: x and y must both be finite or both NaN")

    def _position_control(self, pos_sp: V3, vel_sp: V3, pos: V3) -> V3:
        gain = self._gain_pos
        from_pos = [(pos_sp[i] - pos[i]) * gain[i] for i in range(3)]
        vel = [_add_if_not_nan(vel_sp[i], from_pos[i]) for i in range(3)]
        from_pos = [finite_or_zero(v) for v in from_pos]
        # horizontal limit: keep the part towards the position setpoint first
        vx, vy = _constrain_xy(
            (from_pos[0], from_pos[1]),
            (vel[0] - from_pos[0], vel[1] - from_pos[1]),
            self._lim_vel_xy,
        )
        # NaN (velocity not controlled) passes through the clamp
        return vx, vy, clamp(vel[2], -self._lim_vel_up, self._lim_vel_down)

    def _velocity_control(
        self, vel_sp: V3, acc_sp: V3, vel: V3, vel_dot: V3, dt: float
    ) -> tuple[V3, V3]:
        gp, gi, gd = self._gain_vel_p, self._gain_vel_i, self._gain_vel_d
        vel_int = self._vel_int
        vel_error = [vel_sp[0] - vel[0], vel_sp[1] - vel[1], vel_sp[2] - vel[2]]
        from_vel = [vel_error[i] * gp[i] + vel_int[i] - vel_dot[i] * gd[i] for i in range(3)]
        acc: V3 = (
            _add_if_not_nan(acc_sp[0], from_vel[0]),
            _add_if_not_nan(acc_sp[1], from_vel[1]),
            _add_if_not_nan(acc_sp[2], from_vel[2]),
        )
        thr = list(self._acceleration_control(acc))

        # vertical anti-windup: stop integrating into a saturated thrust
        if (thr[2] >= -self._lim_thr_min and vel_error[2] >= 0.0) or (
            thr[2] <= -self._lim_thr_max and vel_error[2] <= 0.0
        ):
            vel_error[2] = 0.0

        # vertical priority, keeping a horizontal margin
        thr_x, thr_y = thr[0], thr[1]
        thr_xy_norm = math.sqrt(thr_x * thr_x + thr_y * thr_y)
        thr_max_sq = self._lim_thr_max**2
        allocated_xy = min(thr_xy_norm, self._lim_thr_xy_margin)
        thr[2] = max(thr[2], -math.sqrt(thr_max_sq - allocated_xy**2))
        thr_max_xy_sq = thr_max_sq - thr[2] ** 2
        thr_max_xy = math.sqrt(thr_max_xy_sq) if thr_max_xy_sq > 0.0 else 0.0
        if thr_xy_norm > thr_max_xy:
            thr[0] = thr_x / thr_xy_norm * thr_max_xy
            thr[1] = thr_y / thr_xy_norm * thr_max_xy

        # horizontal tracking anti-windup (Rundqwist 1990), only while saturated
        to_acc = G_M_S2 / self._hover_thrust
        produced_x, produced_y = thr[0] * to_acc, thr[1] * to_acc
        arw_gain = div(2.0, gp[0])
        acc_x, acc_y = acc[0], acc[1]
        if acc_x * acc_x + acc_y * acc_y > produced_x * produced_x + produced_y * produced_y:
            limited_x, limited_y = produced_x, produced_y
        else:
            limited_x, limited_y = acc_x, acc_y
        vel_error[0] = vel_error[0] - arw_gain * (acc_x - limited_x)
        vel_error[1] = vel_error[1] - arw_gain * (acc_y - limited_y)

        ix, iy, iz = [vel_int[i] + finite_or_zero(vel_error[i]) * gi[i] * dt for i in range(3)]
        self._vel_int = (ix, iy, math.copysign(min(abs(iz), G_M_S2), iz))
        return acc, (thr[0], thr[1], thr[2])

    def _acceleration_control(self, acc_sp: V3) -> V3:
        # attitude from the horizontal demand, assuming gravity vertically
        bx, by, bz = -acc_sp[0], -acc_sp[1], G_M_S2
        n = math.sqrt(bx * bx + by * by + bz * bz)
        body_z = _limit_tilt((bx / n, by / n, bz / n), (0.0, 0.0, 1.0), self._lim_tilt)
        # hover thrust produces 1 g
        collective = acc_sp[2] * (self._hover_thrust / G_M_S2) - self._hover_thrust
        collective = div(collective, body_z[2])  # project onto the planned attitude
        collective = min(collective, -self._lim_thr_min)
        return body_z[0] * collective, body_z[1] * collective, body_z[2] * collective
