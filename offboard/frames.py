"""The one place where frames change: z-up world (ENU) and FLU body inside flmpc,
NED world and FRD body on MAVLink.

``p_ned = [p_y, p_x, -p_z]``; body ``v_frd = [v_x, -v_y, -v_z]``. Both maps are their
own inverse. An attitude ``q`` (body -> world) converts as
``q_ned_frd = q_ENU_TO_NED * q_enu_flu * q_FLU_TO_FRD``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from offboard.rotations import quat_multiply

Vec = NDArray[np.float64]

# Rotation by pi about (x + y)/sqrt(2): maps ENU axes onto NED axes.
_Q_ENU_TO_NED = np.array([0.0, math.sqrt(0.5), math.sqrt(0.5), 0.0])
# Rotation by pi about body x: maps FLU axes onto FRD axes.
_Q_FLU_TO_FRD = np.array([0.0, 1.0, 0.0, 0.0])


def enu_to_ned(v_enu: Vec) -> Vec:
    """World vector (position, velocity, acceleration, wind) from ENU (z up) to NED."""
    v = np.asarray(v_enu, dtype=float)
    return np.array([v[1], v[0], -v[2]])


def ned_to_enu(v_ned: Vec) -> Vec:
    """World vector from NED to ENU (z up)."""
    v = np.asarray(v_ned, dtype=float)
    return np.array([v[1], v[0], -v[2]])


def flu_to_frd(v_flu: Vec) -> Vec:
    """Body vector (rates, torques, forces) from FLU to FRD."""
    v = np.asarray(v_flu, dtype=float)
    return np.array([v[0], -v[1], -v[2]])


def frd_to_flu(v_frd: Vec) -> Vec:
    """Body vector from FRD to FLU."""
    v = np.asarray(v_frd, dtype=float)
    return np.array([v[0], -v[1], -v[2]])


def _canonical(q: Vec) -> Vec:
    q = q / np.linalg.norm(q)
    return q if q[0] >= 0.0 else -q


def quat_enu_flu_to_ned_frd(q_enu_flu: Vec) -> Vec:
    """Attitude (body FLU -> ENU) to attitude (body FRD -> NED), ``[w, x, y, z]``."""
    return _canonical(quat_multiply(quat_multiply(_Q_ENU_TO_NED, q_enu_flu), _Q_FLU_TO_FRD))


def quat_ned_frd_to_enu_flu(q_ned_frd: Vec) -> Vec:
    """Attitude (body FRD -> NED) to attitude (body FLU -> ENU), ``[w, x, y, z]``."""
    # Both fixed rotations are half-turns, so each is its own inverse up to sign.
    return _canonical(quat_multiply(quat_multiply(_Q_ENU_TO_NED, q_ned_frd), _Q_FLU_TO_FRD))


def yaw_enu_to_ned(yaw_enu_rad: float) -> float:
    """Heading: ENU yaw is counter-clockwise from east, NED yaw clockwise from north."""
    return _wrap(math.pi / 2.0 - yaw_enu_rad)


def yaw_ned_to_enu(yaw_ned_rad: float) -> float:
    """Inverse of :func:`yaw_enu_to_ned`."""
    return _wrap(math.pi / 2.0 - yaw_ned_rad)


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi
