"""The estimator's error model: small linear error-state Kalman filters
(``ErrorFilter``), and the four of them the ``Estimator`` runs, linearised about hover
(``error_filters``; ``sitl_plant.ekf2``, "What it leaves out")."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sitl_plant.ekf2.spec import EstimatorSpec

Mat = NDArray[np.float64]

_MAX_CACHED_TICKS = 256


class ErrorFilter:
    """A linear error-state Kalman filter ``dx/dt = A x + w`` with white process noise of
    variance rates ``q`` (per second), propagated over whole ticks on demand."""

    def __init__(self, a: Mat, q_rates: Mat, p0: Mat, dt_s: float) -> None:
        n = a.shape[0]
        self.n = n
        ad = a * dt_s
        phi = np.eye(n)
        term = np.eye(n)
        for k in range(1, 8):  # A is nilpotent here: the series ends
            term = term @ ad / k
            phi = phi + term
        self._phi1 = phi
        self._q1 = np.diag(q_rates * dt_s)
        # ticks -> (Phi, Phi^T, Qd)
        self._cache: dict[int, tuple[Mat, Mat, Mat]] = {0: (np.eye(n), np.eye(n), np.zeros((n, n)))}
        self.p = p0.astype(float).copy()
        self._tick = 0
        self._predictions = 0

    def _transition(self, ticks: int) -> tuple[Mat, Mat, Mat]:
        cached = self._cache.get(ticks)
        if cached is not None:
            return cached
        last = max(k for k in self._cache if k < ticks)
        phi, _, qd = self._cache[last]
        phi1, phi1_t, q1 = self._phi1, self._phi1.T, self._q1
        for k in range(last + 1, ticks + 1):
            phi = phi1 @ phi
            qd = phi1 @ qd @ phi1_t + q1
            if k % 8 == 0 or k == ticks:
                self._cache[k] = (phi, phi.T.copy(), qd)
        return self._cache[ticks]

    def predict_to(self, tick: int) -> None:
        n = tick - self._tick
        if n <= 0:
            return
        p = self.p
        while n > 0:  # long gaps in cached chunks
            step = min(n, _MAX_CACHED_TICKS)
            phi, phi_t, qd = self._transition(step)
            p = phi @ p @ phi_t + qd
            n -= step
        self._predictions += 1
        if self._predictions % 16 == 0:
            p = 0.5 * (p + p.T)
        self.p = p
        self._tick = tick

    def update(self, h: Mat, innovation: float, r: float, gate: float) -> list[float] | None:
        """Fuse one scalar observation ``h x`` (innovation = measured - predicted); the
        state correction, or None when the innovation fails the gate (``gate`` SD)."""
        ph = self.p @ h
        return self._fuse(ph, float(h @ ph), innovation, r, gate)

    def update_state(self, i: int, innovation: float, r: float, gate: float) -> list[float] | None:
        """``update`` for an observation of state ``i`` alone."""
        ph = self.p[:, i]
        return self._fuse(ph, float(ph[i]), innovation, r, gate)

    def _fuse(
        self, ph: Mat, hph: float, innovation: float, r: float, gate: float
    ) -> list[float] | None:
        s = hph + r
        if not s > 0.0 or innovation * innovation > gate * gate * s:
            return None
        k = ph / s
        self.p = self.p - np.outer(k, ph)
        result: list[float] = (k * innovation).tolist()
        return result


def error_filters(
    spec: EstimatorSpec, dt_s: float, heading_var: float
) -> tuple[ErrorFilter, ErrorFilter, ErrorFilter, ErrorFilter]:
    """The north, east, down and heading filters on ticks of ``dt_s``, with EKF2's
    process noise and initial uncertainties; ``heading_var``: the heading's (rad^2)."""
    g = spec.gravity_m_s2
    dt_ekf = spec.predict_period_s if spec.predict_period_s > 0.0 else dt_s
    # variance rates: EKF2 adds (noise * dt_ekf)^2 per prediction of dt_ekf
    qv = spec.accel_noise**2 * dt_ekf
    qa = spec.gyro_noise**2 * dt_ekf
    qbg = spec.gyro_bias_noise**2 * dt_ekf
    qba = spec.accel_bias_noise**2 * dt_ekf

    def horizontal(sign: float) -> ErrorFilter:
        # [p, v, tilt, gyro bias (world, about the tilt axis), accel bias (world)]
        a = np.zeros((5, 5))
        a[0, 1] = 1.0
        a[1, 2] = sign * g
        a[1, 4] = -1.0
        a[2, 3] = -1.0
        q = np.array([0.0, qv, qa, qbg, qba])
        p0 = np.diag(
            [
                spec.gps_pos_noise**2,  # until the alignment resets it to the first fix
                spec.gps_vel_noise**2,
                spec.angle_err_init_rad**2,
                spec.gyro_bias_init_rad_s**2,
                spec.accel_bias_init_m_s2**2,
            ]
        )
        return ErrorFilter(a, q, p0, dt_s)

    # north velocity error grows with -g * tilt about east; east with +g * tilt about north
    kf_n = horizontal(-1.0)
    kf_e = horizontal(+1.0)
    a = np.zeros((4, 4))  # [p_d, v_d, accel bias (down), baro offset]
    a[0, 1] = 1.0
    a[1, 2] = -1.0
    kf_d = ErrorFilter(
        a,
        np.array([0.0, qv, qba, spec.baro_bias_nsd**2]),
        np.diag(
            [
                (1.5 * spec.gps_pos_noise) ** 2,  # until the alignment (first fix)
                spec.gps_vel_noise**2,
                spec.accel_bias_init_m_s2**2,
                spec.baro_noise**2,
            ]
        ),
        dt_s,
    )
    a = np.zeros((2, 2))  # [yaw, gyro bias (down)]
    a[0, 1] = -1.0
    kf_yaw = ErrorFilter(
        a,
        np.array([qa, qbg]),
        np.diag([heading_var, spec.gyro_bias_init_rad_s**2]),
        dt_s,
    )
    return kf_n, kf_e, kf_d, kf_yaw
