"""From the law's thrust and torques to a MAVLink setpoint (NED world, FRD body). Pure.

The autopilot closes its own attitude and rate loops, so the thrust and torques of one
control step cannot be sent as they are (except to an actuator-level interface). The
controller's own rigid-body model is propagated ``lead_s`` ahead with the step's torque
held: that gives the attitude and body rates the law expects the vehicle to have then,
which is what an attitude or rate setpoint asks for (docs/math.md, "From the law to
MAVLink setpoints" and "Through an autopilot's inner loop").

Normalisation (one place, :func:`normalize_thrust` and :func:`normalize_torque`):

- thrust: ``U1 / (m g) * hover``, clipped to 0..1, with ``hover`` the vehicle's
  normalised hover thrust (:mod:`offboard.hover_thrust`; the airframe file's,
  ``m g / thrust_max_n``, unless told otherwise): the law's thrust is in the file's units,
  and the vehicle's rotors are what a unit of normalised thrust means (linear rotor model,
  PX4 ``THR_MDL_FAC = 0``);
- torque: ``tau_i / model.torque_per_unit_n_m[i]`` per FRD axis, clipped to -1..1: the
  torque the autopilot's mixer makes of a normalised 1 (PX4's control allocation
  normalises its pseudo-inverse per axis, so 1 is not the torque the rotors can add
  around hover: 8 against 3.5 N m on the paper airframe; ``controller_model`` computes
  it from the airframe as the bundled SITL's PX4 allocator does). Without it,
  ``torque_max_n_m``.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from offboard import frames
from offboard.model import VehicleModel
from offboard.rotations import quat_multiply, rotmat_to_quat
from offboard.state import VehicleState

if TYPE_CHECKING:
    # a type only: the law's module imports the solver (scipy, osqp, half a second of
    # CPU), which the SITL vehicle, reading missions through this module, never needs
    from offboard.controller import ControlOutput

Vec = NDArray[np.float64]
_MAX_SUBSTEP_S = 0.005  # propagation substep: the rigid body is stiff only at high rates


class SetpointMode(enum.StrEnum):
    """What the law sends, decided once for a flight: which message, and whether the
    autopilot's own attitude or rate loop sits between it and the motors (and so which
    lag the setpoint leads)."""

    ATTITUDE = "attitude"  # SET_ATTITUDE_TARGET: attitude, body rates, thrust
    RATES = "rates"  # SET_ATTITUDE_TARGET, attitude ignored: body rates, thrust
    TORQUE = "torque"  # SET_ACTUATOR_CONTROL_TARGET: normalised torque and thrust

    @property
    def message(self) -> str:
        return (
            "SET_ACTUATOR_CONTROL_TARGET" if self is SetpointMode.TORQUE else "SET_ATTITUDE_TARGET"
        )

    @property
    def inner_loop(self) -> bool:
        """An autopilot loop tracks the setpoint (attitude, rates); torque goes to the mixer."""
        return self is not SetpointMode.TORQUE

    def inner_loop_lag_s(self, attitude_lag_s: float, rate_lag_s: float) -> float:
        """The time constant of the loop between the setpoint and the vehicle (0: none)."""
        if self is SetpointMode.ATTITUDE:
            return attitude_lag_s
        return rate_lag_s if self is SetpointMode.RATES else 0.0


@dataclass(frozen=True)
class AttitudeSetpoint:
    """SET_ATTITUDE_TARGET with an attitude: ``q_ned_frd`` (4,) body FRD -> NED,
    ``body_rates_frd`` (3,) rad/s feed-forward, ``thrust_norm`` 0..1."""

    q_ned_frd: Vec
    body_rates_frd: Vec
    thrust_norm: float


@dataclass(frozen=True)
class RatesSetpoint:
    """SET_ATTITUDE_TARGET with the attitude ignored: body rates (3,) rad/s FRD, thrust 0..1."""

    body_rates_frd: Vec
    thrust_norm: float


@dataclass(frozen=True)
class TorqueSetpoint:
    """SET_ACTUATOR_CONTROL_TARGET: normalised torque (3,) FRD in -1..1, thrust 0..1."""

    torque_norm_frd: Vec
    thrust_norm: float


@dataclass(frozen=True)
class PositionSetpoint:
    """SET_POSITION_TARGET_LOCAL_NED: position (m), velocity (m/s), acceleration
    feed-forward (m/s^2), all NED; yaw (rad, from north) and yaw rate (rad/s)."""

    pos_ned_m: Vec
    vel_ned_m_s: Vec
    acc_ned_m_s2: Vec
    yaw_ned_rad: float
    yaw_rate_ned_rad_s: float


Setpoint = AttitudeSetpoint | RatesSetpoint | TorqueSetpoint | PositionSetpoint

# What a setpoint asks the autopilot for, as a run's summary names it
SETPOINT_KINDS: dict[type, str] = {
    AttitudeSetpoint: "attitude",
    RatesSetpoint: "rates",
    TorqueSetpoint: "torque",
    PositionSetpoint: "position",
}


def normalize_thrust(
    thrust_n: float, model: VehicleModel, hover_norm: float | None = None
) -> float:
    """Collective thrust (N, the file's units) -> 0..1, for a vehicle whose normalised hover
    thrust is ``hover_norm`` (default: the airframe file's)."""
    hover = model.hover_thrust_normalized if hover_norm is None else hover_norm
    if not math.isfinite(thrust_n):
        return hover
    return min(max(thrust_n / model.hover_thrust_n * hover, 0.0), 1.0)


def normalize_torque(torque_flu_n_m: Vec, model: VehicleModel) -> Vec:
    """Body torque (3,) N m FLU -> normalised torque (3,) FRD in -1..1 (module docstring)."""
    per_unit = model.torque_per_unit_n_m or model.torque_max_n_m
    limits = np.asarray(per_unit, dtype=float)
    torque_frd = frames.flu_to_frd(torque_flu_n_m)
    # FLU -> FRD only flips signs, so the per-axis limits apply unchanged.
    return np.clip(torque_frd / limits, -1.0, 1.0)


def _rate_derivative(w: Vec, torque: Vec, inertia: Vec) -> Vec:
    return (torque - np.cross(w, inertia * w)) / inertia


def _quat_derivative(q: Vec, w: Vec) -> Vec:
    return 0.5 * quat_multiply(q, np.array([0.0, w[0], w[1], w[2]]))


def propagate_attitude(
    q_wxyz: Vec, rates_rad_s: Vec, torque_n_m: Vec, model: VehicleModel, duration_s: float
) -> tuple[Vec, Vec]:
    """Attitude (4,) and body rates (3,) after ``duration_s`` of ``J w' = tau - w x J w``,
    ``q' = q [0, w] / 2`` with ``torque_n_m`` held (RK4). Frame-agnostic: body and world
    are whatever ``q_wxyz`` relates (FLU / ENU in the controller)."""
    inertia = np.asarray(model.inertia_kg_m2, dtype=float)
    q = np.asarray(q_wxyz, dtype=float) / np.linalg.norm(q_wxyz)
    w = np.asarray(rates_rad_s, dtype=float).copy()
    tau = np.asarray(torque_n_m, dtype=float)
    if duration_s <= 0.0:
        return q, w
    steps = max(1, math.ceil(duration_s / _MAX_SUBSTEP_S))
    h = duration_s / steps
    for _ in range(steps):
        k1w, k1q = _rate_derivative(w, tau, inertia), _quat_derivative(q, w)
        w2, q2 = w + 0.5 * h * k1w, q + 0.5 * h * k1q
        k2w, k2q = _rate_derivative(w2, tau, inertia), _quat_derivative(q2, w2)
        w3, q3 = w + 0.5 * h * k2w, q + 0.5 * h * k2q
        k3w, k3q = _rate_derivative(w3, tau, inertia), _quat_derivative(q3, w3)
        w4, q4 = w + h * k3w, q + h * k3q
        k4w, k4q = _rate_derivative(w4, tau, inertia), _quat_derivative(q4, w4)
        w = w + h / 6.0 * (k1w + 2 * k2w + 2 * k3w + k4w)
        q = q + h / 6.0 * (k1q + 2 * k2q + 2 * k3q + k4q)
        q /= np.linalg.norm(q)
    return q, w


def lead_time_s(
    mode: SetpointMode, period_s: float, attitude_lag_s: float, rate_lag_s: float, model_lag: bool
) -> float:
    """How far ahead the setpoint is taken: one control period, plus the inner loop's
    time constant when the lag is modelled (a first-order loop reaches a target sent
    ``tau`` early about when the law wants it). Torque mode has no inner loop."""
    if not mode.inner_loop:
        return 0.0
    return period_s + (mode.inner_loop_lag_s(attitude_lag_s, rate_lag_s) if model_lag else 0.0)


def make_setpoint(
    mode: SetpointMode,
    output: ControlOutput,
    state: VehicleState,
    model: VehicleModel,
    lead_s: float,
    hover_norm: float | None = None,
) -> Setpoint:
    """The setpoint (NED/FRD) for one control step: ``output`` computed from ``state``
    (ENU/FLU), the model propagated ``lead_s`` ahead (see :func:`lead_time_s`), thrust
    normalised for a vehicle that hovers at ``hover_norm`` (default: the file's)."""
    thrust = normalize_thrust(output.thrust_n, model, hover_norm)
    if mode is SetpointMode.TORQUE:
        return TorqueSetpoint(
            torque_norm_frd=normalize_torque(output.torque_n_m, model), thrust_norm=thrust
        )
    # a law with a plan of its own (the NMPC) says where it puts the attitude
    flat = output.attitude_ahead or flat_attitude_ahead(output, model, lead_s)
    if flat is None:
        # A fallback step has no linear state: propagate the rigid body instead.
        q, w = propagate_attitude(state.q_wxyz, state.rates_rad_s, output.torque_n_m, model, lead_s)
    else:
        q, w = flat
    # Only the attitude lags: the autopilot applies thrust at once, so it is the law's for
    # the coming period. Taken ahead with the attitude, it led the vehicle's thrust by the
    # inner loop's lag, which a link delay of 20 ms each way made unstable from a hover
    # (docs/controller-parameters.md).
    rates_frd = frames.flu_to_frd(w)
    if mode is SetpointMode.RATES:
        return RatesSetpoint(body_rates_frd=rates_frd, thrust_norm=thrust)
    return AttitudeSetpoint(
        q_ned_frd=frames.quat_enu_flu_to_ned_frd(q), body_rates_frd=rates_frd, thrust_norm=thrust
    )


def flat_attitude_ahead(
    output: ControlOutput, model: VehicleModel, lead_s: float
) -> tuple[Vec, Vec] | None:
    """Attitude (4,) body FLU -> ENU and body rates (3,) FLU that the linear model
    predicts ``lead_s`` ahead, by differential flatness: thrust axis along ``a + g e3``
    with ``a(t+h) = a + j h + snap h^2 / 2``, its turn rate from the jerk
    ``j + snap h``, the ZYX heading ``psi + psi_dot h + psi_ddot h^2 / 2``. None if ``W``
    is not finite (a fallback step). It does not integrate the measured rate: an attitude
    target from the measured rate would make a first-order inner loop turn the law's
    angular acceleration into a rate."""
    return flat_attitude(output.W, output.V, model, lead_s)


def flat_attitude(W: Vec, V: Vec, model: VehicleModel, lead_s: float) -> tuple[Vec, Vec] | None:
    """:func:`flat_attitude_ahead` of a linear state ``W`` (14,) and input ``V`` (4,)
    (the in-process flight's reference attitude takes the reference's ``W``)."""
    # Plain floats: this runs every step, and 3-vector numpy calls cost microseconds each.
    w = W.tolist()
    v = V.tolist()
    if not all(math.isfinite(x) for x in (*w, *v)):
        return None
    h = lead_s
    hh = 0.5 * h * h
    ax = w[2] + w[3] * h + v[0] * hh
    ay = w[6] + w[7] * h + v[1] * hh
    az = w[10] + w[11] * h + v[2] * hh + model.gravity_m_s2  # thrust direction: a + g e3
    jx, jy, jz = w[3] + v[0] * h, w[7] + v[1] * h, w[11] + v[2] * h
    thrust_per_mass = math.sqrt(ax * ax + ay * ay + az * az)
    if thrust_per_mass < 1e-6 or az <= 0.0:
        return None
    b3 = (ax / thrust_per_mass, ay / thrust_per_mass, az / thrust_per_mass)
    yaw = w[12] + w[13] * h + v[3] * hh
    yaw_rate = w[13] + v[3] * h
    # b1 orthogonal to the heading's left axis: then the ZYX yaw of [b1 b2 b3] is ``yaw``.
    b1 = _unit(_cross((-math.sin(yaw), math.cos(yaw), 0.0), b3))
    b2 = _cross(b3, b1)
    along = _dot(b3, (jx, jy, jz))
    b3_dot = tuple((j - along * b) / thrust_per_mass for j, b in zip((jx, jy, jz), b3, strict=True))
    q_rate = _dot(b3_dot, b1)
    p_rate = -_dot(b3_dot, b2)
    # psi_dot = (sin(phi) q + cos(phi) r) / cos(theta) for ZYX angles of [b1 b2 b3]
    cos_theta = math.hypot(b1[0], b1[1])
    sin_phi, cos_phi = b2[2] / cos_theta, b3[2] / cos_theta
    r_rate = (yaw_rate * cos_theta - sin_phi * q_rate) / cos_phi
    rot = np.array([b1, b2, b3]).T
    return rotmat_to_quat(rot), np.array([p_rate, q_rate, r_rate])


Float3 = tuple[float, float, float]


def _cross(a: Sequence[float], b: Sequence[float]) -> Float3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a: Sequence[float], b: Sequence[float]) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _unit(a: Float3) -> Float3:
    n = math.sqrt(_dot(a, a))
    return (a[0] / n, a[1] / n, a[2] / n)


def hover_setpoint(
    mode: SetpointMode, q_ned_frd: Vec, model: VehicleModel, hover_norm: float | None = None
) -> Setpoint:
    """A level hover at heading of ``q_ned_frd`` (FRD -> NED) with hover thrust
    (``hover_norm``, default the file's): what is streamed before OFFBOARD is requested."""
    q = np.asarray(q_ned_frd, dtype=float)
    # Yaw of the FRD -> NED attitude, the level attitude with that heading.
    yaw = math.atan2(2.0 * (q[0] * q[3] + q[1] * q[2]), 1.0 - 2.0 * (q[2] ** 2 + q[3] ** 2))
    level = np.array([math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)])
    thrust = model.hover_thrust_normalized if hover_norm is None else hover_norm
    if mode is SetpointMode.TORQUE:
        return TorqueSetpoint(torque_norm_frd=np.zeros(3), thrust_norm=thrust)
    if mode is SetpointMode.RATES:
        return RatesSetpoint(body_rates_frd=np.zeros(3), thrust_norm=thrust)
    return AttitudeSetpoint(q_ned_frd=level, body_rates_frd=np.zeros(3), thrust_norm=thrust)
