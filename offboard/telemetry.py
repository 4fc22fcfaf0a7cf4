"""Telemetry (NED/FRD, decoded MAVLink fields as plain numbers) -> VehicleState (ENU/FLU).

Pure: no pymavlink objects, no clock. ``offboard.link`` decodes messages and passes their
fields here. Sources, in order of preference:

- ODOMETRY (PX4's default, the SITL's): position, velocity, attitude and rates at once;
- LOCAL_POSITION_NED + ATTITUDE_QUATERNION (or ATTITUDE, ArduPilot's default): the
  state is formed on each position sample with the newest attitude, if it is recent.

Every rejected sample is counted by :class:`Rejection`; a rejected sample never changes
the state. Times are the vehicle's (``time_usec`` / ``time_boot_ms``), in seconds.
"""

from __future__ import annotations

import enum
import math
from collections import Counter
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from offboard import frames
from offboard.frames import Floats
from offboard.rotations import quat_to_rotmat, rotmat_from_euler_zyx, rotmat_to_quat
from offboard.state import VehicleState

Vec = NDArray[np.float64]

MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_NED = 8  # (deprecated) body axes, used by some for velocity
MAV_FRAME_LOCAL_FRD = 20
MAV_FRAME_BODY_FRD = 12


def _all_finite(values: Floats) -> bool:
    return all(math.isfinite(v) for v in values)


class Rejection(enum.Enum):
    OUT_OF_ORDER = "out_of_order"  # older than the newest accepted sample
    DUPLICATE = "duplicate"  # same time as the newest accepted sample (a re-send)
    NONFINITE = "nonfinite"  # NaN or inf in a field used
    ABSURD = "absurd"  # beyond physical bounds (position, speed, rate, quaternion norm)
    NO_ATTITUDE = "no_attitude"  # a position sample without a recent attitude to pair
    UNSUPPORTED_FRAME = "unsupported_frame"  # ODOMETRY frame ids we cannot interpret


@dataclass(frozen=True)
class Limits:
    """What is physically plausible for a multirotor; beyond it a sample is ABSURD."""

    position_m: float = 1.0e5
    speed_m_s: float = 100.0
    rate_rad_s: float = 50.0
    quat_norm_tolerance: float = 0.1  # |‖q‖ - 1| allowed before renormalising
    attitude_pair_max_s: float = 0.1  # LOCAL_POSITION_NED may use an attitude this old


class StateEstimator:
    """Newest valid state from telemetry. ``on_*`` return the new VehicleState, or None
    (rejected, counted in ``rejections``; or waiting for the other half of a pair)."""

    def __init__(self, limits: Limits | None = None) -> None:
        self.limits = limits or Limits()
        self.rejections: Counter[Rejection] = Counter()
        self.accepted = 0
        self.state: VehicleState | None = None  # t_s: vehicle time, s
        self._attitude: tuple[float, Vec, Floats] | None = None  # (t, q_ned_frd, rates_frd)
        self._attitude_t = -math.inf

    # -- sources ------------------------------------------------------------------------

    def on_odometry(
        self,
        time_usec: int,
        frame_id: int,
        child_frame_id: int,
        pos_ned_m: tuple[float, float, float],
        vel_m_s: tuple[float, float, float],
        q_wxyz: tuple[float, float, float, float],
        rates_frd_rad_s: tuple[float, float, float],
    ) -> VehicleState | None:
        """ODOMETRY. Velocity is in ``child_frame_id`` (MAVLink's rule): body FRD is
        rotated into NED with the sample's attitude; LOCAL_NED is taken as it is."""
        if frame_id not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_FRD):
            self._reject(Rejection.UNSUPPORTED_FRAME)
            return None
        q = self._check_quat(q_wxyz)
        if q is None:
            return None
        vel = np.asarray(vel_m_s, dtype=float)
        if child_frame_id in (MAV_FRAME_BODY_FRD, MAV_FRAME_BODY_NED):
            vel = quat_to_rotmat(q) @ vel if np.isfinite(vel).all() else vel
        elif child_frame_id != MAV_FRAME_LOCAL_NED:
            self._reject(Rejection.UNSUPPORTED_FRAME)
            return None
        return self._accept(time_usec * 1e-6, pos_ned_m, vel, q, rates_frd_rad_s)

    def on_attitude_quaternion(
        self, time_boot_ms: int, q_wxyz: tuple[float, float, float, float],
        rates_frd_rad_s: tuple[float, float, float],
    ) -> None:  # fmt: skip
        """ATTITUDE_QUATERNION: kept until the next LOCAL_POSITION_NED."""
        q = self._check_quat(q_wxyz)
        if q is not None:
            self._store_attitude(time_boot_ms * 1e-3, q, rates_frd_rad_s)

    def on_attitude(
        self, time_boot_ms: int, roll_rad: float, pitch_rad: float, yaw_rad: float,
        rates_frd_rad_s: tuple[float, float, float],
    ) -> None:  # fmt: skip
        """ATTITUDE (ZYX Euler angles of FRD -> NED): kept until the next position."""
        angles = (roll_rad, pitch_rad, yaw_rad)
        if not all(math.isfinite(a) for a in angles):
            self._reject(Rejection.NONFINITE)
            return
        q = rotmat_to_quat(rotmat_from_euler_zyx(*angles))
        self._store_attitude(time_boot_ms * 1e-3, q, rates_frd_rad_s)

    def on_local_position_ned(
        self, time_boot_ms: int, pos_ned_m: tuple[float, float, float],
        vel_ned_m_s: tuple[float, float, float],
    ) -> VehicleState | None:  # fmt: skip
        """LOCAL_POSITION_NED, paired with the newest attitude."""
        t = time_boot_ms * 1e-3
        if self._attitude is None or abs(t - self._attitude[0]) > self.limits.attitude_pair_max_s:
            self._reject(Rejection.NO_ATTITUDE)
            return None
        _, q, rates = self._attitude
        return self._accept(t, pos_ned_m, vel_ned_m_s, q, rates)

    # -- checks -------------------------------------------------------------------------

    @property
    def rejected(self) -> int:
        return sum(self.rejections.values())

    def rejections_dict(self) -> dict[str, int]:
        return {reason.value: self.rejections[reason] for reason in Rejection}

    def _reject(self, reason: Rejection) -> None:
        self.rejections[reason] += 1

    def _check_quat(self, q_wxyz: Floats) -> Vec | None:
        # plain floats: numpy's per-call overhead on four numbers costs a fifth of a step
        if len(q_wxyz) != 4 or not _all_finite(q_wxyz):
            self._reject(Rejection.NONFINITE)
            return None
        norm = math.sqrt(sum(c * c for c in q_wxyz))
        if abs(norm - 1.0) > self.limits.quat_norm_tolerance:
            self._reject(Rejection.ABSURD)
            return None
        return np.array(q_wxyz, dtype=float) / norm

    def _store_attitude(self, t: float, q: Vec, rates: Floats) -> None:
        if not _all_finite(rates):
            self._reject(Rejection.NONFINITE)
            return
        if max(abs(c) for c in rates) > self.limits.rate_rad_s:
            self._reject(Rejection.ABSURD)
            return
        if t <= self._attitude_t:
            self._reject(Rejection.DUPLICATE if t == self._attitude_t else Rejection.OUT_OF_ORDER)
            return
        self._attitude_t = t
        self._attitude = (t, q, rates)

    def _accept(self, t: float, pos: Floats, vel: Floats, q: Vec,
                rates: Floats) -> VehicleState | None:  # fmt: skip
        if not (math.isfinite(t) and _all_finite(pos) and _all_finite(vel) and _all_finite(rates)):
            self._reject(Rejection.NONFINITE)
            return None
        lim = self.limits
        if (max(abs(c) for c in pos) > lim.position_m
                or math.sqrt(sum(c * c for c in vel)) > lim.speed_m_s
                or max(abs(c) for c in rates) > lim.rate_rad_s):  # fmt: skip
            self._reject(Rejection.ABSURD)
            return None
        if self.state is not None and t <= self.state.t_s:
            self._reject(Rejection.DUPLICATE if t == self.state.t_s else Rejection.OUT_OF_ORDER)
            return None
        self.state = VehicleState(
            t_s=t,
            pos_m=frames.ned_to_enu(pos),
            vel_m_s=frames.ned_to_enu(vel),
            q_wxyz=frames.quat_ned_frd_to_enu_flu(q),
            rates_rad_s=frames.frd_to_flu(rates),
        )
        self.accepted += 1
        return self.state
