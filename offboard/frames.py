"""The one place where frames change: z-up world (ENU) and FLU body inside flmpc,
NED world and FRD body on MAVLink.

``p_ned = [p_y, p_x, -p_z]``; body ``v_frd = [v_x, -v_y, -v_z]``. Both maps are their
own inverse. An attitude ``q`` (body -> world) converts as
``q_ned_frd = q_ENU_TO_NED * q_enu_flu * q_FLU_TO_FRD`` with q_ENU_TO_NED the half-turn
about (x + y)/sqrt(2) and q_FLU_TO_FRD the half-turn about body x.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

Vec = NDArray[np.float64]
Floats = Sequence[float] | Vec  # what telemetry hands over (tuples) or the law keeps (arrays)


def enu_to_ned(v_enu: Floats) -> Vec:
    """World vector (position, velocity, acceleration, wind) from ENU (z up) to NED."""
    x, y, z = v_enu
    return np.array([y, x, -z], dtype=float)


def ned_to_enu(v_ned: Floats) -> Vec:
    """World vector from NED to ENU (z up)."""
    x, y, z = v_ned
    return np.array([y, x, -z], dtype=float)


def flu_to_frd(v_flu: Floats) -> Vec:
    """Body vector (rates, torques, forces) from FLU to FRD."""
    x, y, z = v_flu
    return np.array([x, -y, -z], dtype=float)


def frd_to_flu(v_frd: Floats) -> Vec:
    """Body vector from FRD to FLU."""
    x, y, z = v_frd
    return np.array([x, -y, -z], dtype=float)


def _swap_attitude_frames(q: Floats) -> Vec:
    """``q_ENU_TO_NED * q * q_FLU_TO_FRD``, normalised with w >= 0: the same map both
    ways (both fixed rotations are half-turns). Expanded into its signed 4x4 matrix,
    which is a step's worth faster than two quaternion products on arrays."""
    w, x, y, z = q.tolist() if isinstance(q, np.ndarray) else q
    a, b, c, d = -(w + z), -(x + y), y - x, z - w
    scale = 1.0 / math.sqrt(a * a + b * b + c * c + d * d)
    if a < 0.0:
        scale = -scale
    return np.array([a * scale, b * scale, c * scale, d * scale])


def quat_enu_flu_to_ned_frd(q_enu_flu: Floats) -> Vec:
    """Attitude (body FLU -> ENU) to attitude (body FRD -> NED), ``[w, x, y, z]``."""
    return _swap_attitude_frames(q_enu_flu)


def quat_ned_frd_to_enu_flu(q_ned_frd: Floats) -> Vec:
    """Attitude (body FRD -> NED) to attitude (body FLU -> ENU), ``[w, x, y, z]``."""
    return _swap_attitude_frames(q_ned_frd)


def yaw_enu_to_ned(yaw_enu_rad: float) -> float:
    """Heading: ENU yaw is counter-clockwise from east, NED yaw clockwise from north."""
    return _wrap(math.pi / 2.0 - yaw_enu_rad)


def yaw_ned_to_enu(yaw_ned_rad: float) -> float:
    """Inverse of :func:`yaw_enu_to_ned`."""
    return _wrap(math.pi / 2.0 - yaw_ned_rad)


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi
