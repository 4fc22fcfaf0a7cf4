"""The vehicle physics' inner loop: RK4 steps of the 13 rigid-body states (the equations
in :mod:`sitl_plant.physics`), compiled with numba where it is installed (the ``fast``
extra, ``pip install -e '.[fast]'``), run as plain Python where it is not.

Why compiled: a 100 s in-process flight is 100,000 RK4 steps, about 11 us each as
Python floats (1.1 s of a 4.5 s flight); numba runs the same source in well under 1 us a
step, and numpy cannot help a loop whose every step needs the last. The source below is
the one both run: floats and tuples, the airframe's constants an argument (so one
compiled function serves every airframe, cached on disk across processes).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from typing import Any

from sitl_plant.airframe import G_M_S2, Airframe


def _numba() -> Any:
    try:
        import numba
    except ImportError:  # the fast extra is not installed: the same steps in Python
        return None
    return numba


numba = _numba()

# Compiled when numba is there and not switched off (NUMBA_DISABLE_JIT=1 runs the source)
COMPILED = numba is not None and os.environ.get("NUMBA_DISABLE_JIT", "0") in ("", "0")

Constants = tuple[float, float, float, float, float, float, float, float, float, float]


def rigid_body_constants(airframe: Airframe) -> Constants:
    """``(1/m, k_v/m, 1/Ix, 1/Iy, 1/Iz, (Iy-Iz)/Ix, (Iz-Ix)/Iy, (Ix-Iy)/Iz, k_w, g)``:
    what the derivative needs of ``airframe``."""
    inv_m = 1.0 / airframe.mass_kg
    ix, iy, iz = airframe.inertia_kg_m2
    inv_ix, inv_iy, inv_iz = 1.0 / ix, 1.0 / iy, 1.0 / iz
    # -(w x J w) / I per axis
    cx, cy, cz = (iy - iz) * inv_ix, (iz - ix) * inv_iy, (ix - iy) * inv_iz
    kw = airframe.rotational_damping_n_m_s_rad
    return (inv_m, airframe.drag_n_s_m * inv_m, inv_ix, inv_iy, inv_iz, cx, cy, cz, kw, G_M_S2)


def _derivative(vx, vy, vz, qw, qx, qy, qz, p, q, r, wr, wd, c):  # type: ignore[no-untyped-def]
    """The derivatives of the velocity (3), ``q_wxyz`` (4) and body rates (3): wrench
    ``wr`` ``(T, tau_x, tau_y, tau_z, h_z)``, wind ``wd`` (NED, m/s^2), constants ``c``
    of :func:`rigid_body_constants`."""
    inv_m, kdm, inv_ix, inv_iy, inv_iz, cx, cy, cz, kw, g = c
    thrust, tx, ty, tz, hz = wr[0], wr[1], wr[2], wr[3], wr[4]
    # thrust along -z_FRD: the homogeneous R e3 keeps RK4 stages (|q| != 1) consistent
    a = -thrust * inv_m / (qw * qw + qx * qx + qy * qy + qz * qz)
    return (
        a * 2.0 * (qx * qz + qw * qy) - kdm * vx + wd[0],
        a * 2.0 * (qy * qz - qw * qx) - kdm * vy + wd[1],
        a * (qw * qw - qx * qx - qy * qy + qz * qz) + g - kdm * vz + wd[2],
        0.5 * (-qx * p - qy * q - qz * r),
        0.5 * (qw * p + qy * r - qz * q),
        0.5 * (qw * q + qz * p - qx * r),
        0.5 * (qw * r + qx * q - qy * p),
        # -(w x h) with h = (0, 0, hz): (-q hz, p hz, 0)
        (tx - q * hz - kw * p) * inv_ix + cx * q * r,
        (ty + p * hz - kw * q) * inv_iy + cy * r * p,
        (tz - kw * r) * inv_iz + cz * p * q,
    )


def _rk4_steps(y, wrenches, winds, first, last, bottom, h, c):  # type: ignore[no-untyped-def]
    """RK4 steps ``first`` to ``last`` (exclusive) of step ``h`` from state ``y`` (13
    floats: pos NED (3), vel NED (3), q_wxyz (4), rates FRD (3)), q renormalised after
    each. Step k's wrenches and winds at its start, middle and end are rows 2k, 2k + 1
    and 2k + 2 of ``wrenches`` (5 each) and ``winds`` (3 each). Returns after a step that
    ends at or below ``bottom`` (z NED; inf: never). Returns the state (a tuple) and the
    steps done."""
    h2 = 0.5 * h
    h6 = h / 6.0
    for k in range(first, last):
        wr0, wr1, wr2 = wrenches[2 * k], wrenches[2 * k + 1], wrenches[2 * k + 2]
        wd0, wd1, wd2 = winds[2 * k], winds[2 * k + 1], winds[2 * k + 2]
        px, py, pz, vx, vy, vz, qw, qx, qy, qz, p, q, r = y
        a1, b1, c1, d1, e1, f1, g1, i1, j1, k1 = _derivative(
            vx, vy, vz, qw, qx, qy, qz, p, q, r, wr0, wd0, c
        )
        vx2, vy2, vz2 = vx + h2 * a1, vy + h2 * b1, vz + h2 * c1
        a2, b2, c2, d2, e2, f2, g2, i2, j2, k2 = _derivative(
            vx2, vy2, vz2,
            qw + h2 * d1, qx + h2 * e1, qy + h2 * f1, qz + h2 * g1,
            p + h2 * i1, q + h2 * j1, r + h2 * k1,
            wr1, wd1, c,
        )  # fmt: skip
        vx3, vy3, vz3 = vx + h2 * a2, vy + h2 * b2, vz + h2 * c2
        a3, b3, c3, d3, e3, f3, g3, i3, j3, k3 = _derivative(
            vx3, vy3, vz3,
            qw + h2 * d2, qx + h2 * e2, qy + h2 * f2, qz + h2 * g2,
            p + h2 * i2, q + h2 * j2, r + h2 * k2,
            wr1, wd1, c,
        )  # fmt: skip
        vx4, vy4, vz4 = vx + h * a3, vy + h * b3, vz + h * c3
        a4, b4, c4, d4, e4, f4, g4, i4, j4, k4 = _derivative(
            vx4, vy4, vz4,
            qw + h * d3, qx + h * e3, qy + h * f3, qz + h * g3,
            p + h * i3, q + h * j3, r + h * k3,
            wr2, wd2, c,
        )  # fmt: skip
        nw = qw + h6 * (d1 + 2.0 * (d2 + d3) + d4)
        nx = qx + h6 * (e1 + 2.0 * (e2 + e3) + e4)
        ny = qy + h6 * (f1 + 2.0 * (f2 + f3) + f4)
        nz = qz + h6 * (g1 + 2.0 * (g2 + g3) + g4)
        # rely on post-step renormalisation rather than a constraint term
        s = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
        y = (
            px + h6 * (vx + 2.0 * (vx2 + vx3) + vx4),
            py + h6 * (vy + 2.0 * (vy2 + vy3) + vy4),
            pz + h6 * (vz + 2.0 * (vz2 + vz3) + vz4),
            vx + h6 * (a1 + 2.0 * (a2 + a3) + a4),
            vy + h6 * (b1 + 2.0 * (b2 + b3) + b4),
            vz + h6 * (c1 + 2.0 * (c2 + c3) + c4),
            nw * s, nx * s, ny * s, nz * s,
            p + h6 * (i1 + 2.0 * (i2 + i3) + i4),
            q + h6 * (j1 + 2.0 * (j2 + j3) + j4),
            r + h6 * (k1 + 2.0 * (k2 + k3) + k4),
        )  # fmt: skip
        if y[2] >= bottom:
            return y, k + 1
    return y, last


rk4_steps: Callable[..., Any] = _rk4_steps
if COMPILED:
    assert numba is not None
    # _rk4_steps calls the module's _derivative: compiled, it must be the compiled one
    _derivative = numba.njit(cache=True)(_derivative)
    rk4_steps = numba.njit(cache=True)(_rk4_steps)
