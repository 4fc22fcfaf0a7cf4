"""Control allocation: PX4's ``control_allocator`` for multirotors (normalised torque +
thrust -> motor commands -> rotor speeds)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from sitl_plant.airframe import Airframe
from sitl_plant.floats import FLT_EPSILON, V3, Vec, clamp, dot, vec3


@dataclass(frozen=True)
class AllocatorSaturation:
    """What the allocator could not deliver, as PX4's ``control_allocator_status``.

    ``unallocated_torque``: commanded minus achieved normalised torque (3,);
    ``positive`` / ``negative``: per axis (3,) bool, torque limited from above / below
    (only set when the torque setpoint was not achieved, as PX4).
    """

    unallocated_torque: Vec
    positive: Vec
    negative: Vec

    @property
    def torque_achieved(self) -> bool:
        return bool(float(np.dot(self.unallocated_torque, self.unallocated_torque)) < 1e-6)


class Allocation(NamedTuple):
    """``ControlAllocator.allocate_floats``' result, float / bool tuples."""

    motor_commands: tuple[float, ...]
    unallocated_torque: V3
    positive: tuple[bool, bool, bool]
    negative: tuple[bool, bool, bool]

    def saturation(self) -> AllocatorSaturation:
        return AllocatorSaturation(
            np.array(self.unallocated_torque),
            np.array(self.positive, dtype=bool),
            np.array(self.negative, dtype=bool),
        )


def rotor_effectiveness(airframe: Airframe) -> Vec:
    """PX4 effectiveness matrix (6, n) of the rotors: motor command (0..1) ->
    ``[tau_x, tau_y, tau_z, F_x, F_y, F_z]`` (N m, N; body FRD).

    PX4's ``ActuatorEffectivenessRotors`` with ``CA_ROTORn_P* = position_frd_m``, axis
    ``(0, 0, -1)``, ``CT = max_rotor_thrust_n`` and ``KM = spin * d / b``:
    ``thrust = CT axis``, ``moment = CT p x axis - CT KM axis``.
    """
    ct = airframe.max_rotor_thrust_n
    km_abs = airframe.torque_coeff_n_m_s2 / airframe.thrust_coeff_n_s2
    axis = np.array([0.0, 0.0, -1.0])
    columns = []
    for rotor in airframe.rotors:
        p = np.asarray(rotor.position_frd_m, dtype=float)
        km = rotor.spin * km_abs
        moment = ct * np.cross(p, axis) - ct * km * axis
        columns.append(np.concatenate((moment, ct * axis)))
    return np.array(columns, dtype=float).T


_U_MIN, _U_MAX = 0.0, 1.0  # motor command range
_U_MAX_YAW = _U_MAX + 0.15 * (_U_MAX - _U_MIN)  # yaw may use 15 % above full throttle


def _desaturation_gain(direction: tuple[float, ...], u: list[float], lo: float, hi: float) -> float:
    k_min = 0.0
    k_max = 0.0
    for d, ui in zip(direction, u, strict=True):
        # weak actuators would need large gains: PX4 skips them
        if abs(d) < 0.2:
            continue
        if ui < lo:
            k = (lo - ui) / d
            k_min = min(k_min, k)
            k_max = max(k_max, k)
        if ui > hi:
            k = (hi - ui) / d
            k_min = min(k_min, k)
            k_max = max(k_max, k)
    return k_min + k_max


def _desaturate(
    u: list[float], direction: tuple[float, ...], hi: float, increase_only: bool = False
) -> None:
    """Move ``u`` along ``direction`` to reduce saturation of [0, ``hi``] (in place): one
    full step, then a half step, as PX4 (which balances over- and under-shoot)."""
    if min(u) >= _U_MIN and max(u) <= hi:
        return  # nothing saturated (the common case)
    gain = _desaturation_gain(direction, u, _U_MIN, hi)
    if gain == 0.0 or (increase_only and gain < 0.0):
        return
    for i, d in enumerate(direction):
        u[i] += gain * d
    gain = 0.5 * _desaturation_gain(direction, u, _U_MIN, hi)
    if gain != 0.0:
        for i, d in enumerate(direction):
            u[i] += gain * d


class ControlAllocator:
    """Normalised torque + thrust -> motor commands in [0, 1] (n,), PX4's multirotor
    control allocation: pseudo-inverse of the rotor effectiveness, normalised as
    ``ControlAllocationPseudoInverse`` (roll and pitch share one scale, yaw its own,
    thrust by the mean rotor thrust-vector norm), then sequential desaturation.

    With ``MC_AIRMODE = 0`` the desaturation may only lower thrust, then gives up roll,
    then pitch, to stay in range; yaw is mixed last and is the first to be cut (with a
    15 % headroom above full throttle), then thrust is lowered again if needed.
    """

    def __init__(self, airframe: Airframe, airmode: int = 0) -> None:
        if airmode not in (0, 1, 2):
            raise ValueError(f"airmode {airmode!r}: expected 0, 1 or 2 (MC_AIRMODE)")
        self._airmode = airmode
        self._rotor_speed_max_rad_s = airframe.rotor_speed_max_rad_s
        self.effectiveness = rotor_effectiveness(airframe)
        self.effectiveness.setflags(write=False)
        self._n = self.effectiveness.shape[1]
        mix = np.asarray(np.linalg.pinv(self.effectiveness), dtype=np.float64)  # (n, 6)
        self.scale = self._allocation_scale(mix)
        self.scale.setflags(write=False)
        mix = mix / np.where(self.scale > FLT_EPSILON, self.scale, 1.0)
        # tiny entries set to 0, as PX4, so desaturation does not divide by them
        mix[np.abs(mix) < 1e-3] = 0.0
        self.mix = mix
        self.mix.setflags(write=False)
        # float copies for the per-tick work: mixer rows and columns, torque rows of the
        # effectiveness with their scale
        self._mix_rows: tuple[tuple[float, ...], ...] = tuple(map(tuple, mix.tolist()))
        self._mix_cols: tuple[tuple[float, ...], ...] = tuple(map(tuple, mix.T.tolist()))
        self._torque_rows = tuple(map(tuple, self.effectiveness[:3].tolist()))
        self._torque_scale = tuple(self.scale[:3].tolist())
        # (column, coefficient) per rotor for the first mixing pass, zeros left out; yaw
        # (column 2) is mixed separately unless MC_AIRMODE = 2
        first_pass = (0, 1, 2, 3, 4, 5) if airmode == 2 else (0, 1, 3, 4, 5)
        self._first_pass_rows = tuple(
            tuple((j, row[j]) for j in first_pass if row[j] != 0.0) for row in self._mix_rows
        )

    @property
    def torque_per_unit_n_m(self) -> V3:
        """Body torque (N m, FRD, per axis) a normalised torque of 1 asks of the rotors
        (through the normalised mixer and the linear command-to-thrust map): what
        SET_ACTUATOR_CONTROL_TARGET's torque means on this airframe."""
        roll, pitch, yaw = (float(self.effectiveness[i] @ self.mix[:, i]) for i in range(3))
        return roll, pitch, yaw

    @staticmethod
    def _allocation_scale(mix: Vec) -> Vec:
        scale = np.ones(6)
        # roll and pitch: one scale, so that a unit command is the same on both axes
        roll_pitch = []
        for axis in (0, 1):
            nonzero = int(np.count_nonzero(np.abs(mix[:, axis]) > 1e-3))
            if nonzero > 0:
                roll_pitch.append(math.sqrt(float(np.sum(mix[:, axis] ** 2)) / (nonzero / 2.0)))
            else:
                roll_pitch.append(1.0)
        scale[0] = scale[1] = max(roll_pitch)
        scale[2] = float(np.max(mix[:, 2]))
        norms = np.linalg.norm(mix[:, 3:6], axis=1)
        nonzero = int(np.count_nonzero(norms > FLT_EPSILON))
        if nonzero > 0:
            scale[3:6] = float(np.sum(norms)) / nonzero
        return scale

    def allocate(
        self, torque_norm_frd: ArrayLike, thrust_norm_frd: ArrayLike
    ) -> tuple[Vec, AllocatorSaturation]:
        """Motor commands (n,) in [0, 1] and the saturation report.

        ``torque_norm_frd`` (3,): normalised roll/pitch/yaw torque; ``thrust_norm_frd``
        (3,): normalised body thrust, ``(0, 0, -T)`` for collective thrust ``T``.
        """
        result = self.allocate_floats(vec3(torque_norm_frd), vec3(thrust_norm_frd))
        return np.array(result.motor_commands), result.saturation()

    def allocate_floats(self, torque_norm_frd: V3, thrust_norm_frd: V3) -> Allocation:
        """``allocate`` on float tuples."""
        isfinite = math.isfinite
        c = [v if isfinite(v) else 0.0 for v in (*torque_norm_frd, *thrust_norm_frd)]
        cols = self._mix_cols
        u = []
        for row in self._first_pass_rows:
            total = 0.0
            for j, m in row:
                total += m * c[j]
            u.append(total)
        # the desaturation steps change nothing while every command is in range
        in_range = min(u) >= _U_MIN and max(u) <= _U_MAX
        if self._airmode == 0:
            if not in_range:
                _desaturate(u, cols[5], _U_MAX, increase_only=True)  # only reduce thrust
                _desaturate(u, cols[0], _U_MAX)
                _desaturate(u, cols[1], _U_MAX)
            self._mix_yaw(u, c[2])
        elif self._airmode == 1:
            if not in_range:
                _desaturate(u, cols[5], _U_MAX)
            self._mix_yaw(u, c[2])
        elif not in_range:
            _desaturate(u, cols[5], _U_MAX)
            _desaturate(u, cols[2], _U_MAX)  # roll/pitch before yaw
        commands = tuple([clamp(v, _U_MIN, _U_MAX) for v in u])

        (row_x, row_y, row_z), (scale_x, scale_y, scale_z) = self._torque_rows, self._torque_scale
        ux = c[0] - dot(row_x, commands) * scale_x
        uy = c[1] - dot(row_y, commands) * scale_y
        uz = c[2] - dot(row_z, commands) * scale_z
        if ux * ux + uy * uy + uz * uz < 1e-6:
            positive = negative = (False, False, False)
        else:
            positive = (ux > FLT_EPSILON, uy > FLT_EPSILON, uz > FLT_EPSILON)
            negative = (ux < -FLT_EPSILON, uy < -FLT_EPSILON, uz < -FLT_EPSILON)
        return Allocation(commands, (ux, uy, uz), positive, negative)

    def rotor_speeds(self, motor_commands: ArrayLike) -> Vec:
        """Rotor speed commands (n,) in rad/s for the motor commands (see
        ``rotor_speeds_from_commands``)."""
        return rotor_speeds_from_commands(motor_commands, self._rotor_speed_max_rad_s)

    def rotor_speeds_floats(self, motor_commands: tuple[float, ...]) -> list[float]:
        """``rotor_speeds`` on floats."""
        w_max = self._rotor_speed_max_rad_s
        return [w_max * math.sqrt(clamp(u, 0.0, 1.0)) for u in motor_commands]

    def _mix_yaw(self, u: list[float], yaw: float) -> None:
        for i, m in enumerate(self._mix_cols[2]):
            u[i] += m * yaw
        # cut yaw (not roll/pitch) to unsaturate, allowing some yaw at full throttle
        _desaturate(u, self._mix_cols[2], _U_MAX_YAW)
        _desaturate(u, self._mix_cols[5], _U_MAX, increase_only=True)


def rotor_speeds_from_commands(motor_commands: ArrayLike, rotor_speed_max_rad_s: float) -> Vec:
    """Rotor speeds (rad/s) for motor commands in [0, 1]: ``w_max sqrt(u)``.

    PX4 with ``THR_MDL_FAC = 0`` treats a command as linear in thrust, ``u T_max``; the
    plant's rotor makes ``b w^2``, so ``w = w_max sqrt(u)``. Commands are clipped to
    [0, 1]; a rotor minimum speed is the plant's to apply.
    """
    u = np.clip(np.asarray(motor_commands, dtype=float), 0.0, 1.0)
    return rotor_speed_max_rad_s * np.sqrt(u)
