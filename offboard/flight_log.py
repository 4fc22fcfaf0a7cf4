"""The offboard phase's record: one row per control step (the state, the reference, the
law's output, the setpoint's thrust and attitude, the step's latency) streamed to a temporary file,
and the timing figures a summary reports (a latency histogram in fixed memory, the
deadline misses)."""

from __future__ import annotations

import math
import tempfile
from array import array

import numpy as np
from numpy.typing import NDArray

from offboard import frames
from offboard.pilots import PilotStep
from offboard.rotations import euler_zyx_from_rotmat, quat_to_rotmat
from offboard.setpoints import AttitudeSetpoint
from offboard.state import VehicleState

Array = NDArray[np.float64]


class LatencyHistogram:
    """Quantiles of a stream of durations in fixed memory: log-spaced bins from 1 us to
    100 s, ``PER_DECADE`` a decade (a bin is 1.2 % wide; a quantile is its bin's centre)."""

    PER_DECADE = 200
    LOW_S = 1e-6
    BINS = 8 * PER_DECADE

    def __init__(self) -> None:
        self.counts = [0] * self.BINS
        self.count = 0
        self.max_s = 0.0

    def add(self, seconds: float) -> None:
        if not seconds > 0.0:  # also NaN: the smallest bin
            index = 0
        else:
            index = min(
                self.BINS - 1, max(0, int(math.log10(seconds / self.LOW_S) * self.PER_DECADE))
            )
        self.counts[index] += 1
        self.count += 1
        self.max_s = max(self.max_s, seconds)

    def quantile(self, q: float) -> float | None:
        """The ``q`` quantile (0..1), None before the first sample."""
        if self.count == 0:
            return None
        rank = q * (self.count - 1)
        seen = 0
        for index, n in enumerate(self.counts):
            seen += n
            if seen > rank:
                return self.LOW_S * 10.0 ** ((index + 0.5) / self.PER_DECADE)
        return self.max_s


MAX_MISS_EVENTS = 100  # deadline-miss stretches kept for the summary (all are counted)


class FlightLog:
    """Per-step series of the offboard phase (z-up world) and timing figures.

    Rows stream to a temporary file (one row of float64 per step, buffered) instead of
    staying in memory, so an hour-long flight does not grow the process; in memory stay
    only the step count, the last time and a fixed-size latency histogram (for the
    summary's figures). ``series()`` reads the file back.
    """

    COLUMNS = (("t_s", 1), ("pos_m", 3), ("vel_m_s", 3), ("ref_pos_m", 3), ("d_hat_m_s2", 3),
               ("thrust_n", 1), ("torque_n_m", 3), ("V", 4), ("solve_time_s", 1), ("used_solver", 1),
               ("euler_rad", 3), ("rates_rad_s", 3), ("latency_s", 1), ("thrust_norm", 1),
               ("hover_thrust", 1), ("att_sp_euler_rad", 3))  # fmt: skip

    def __init__(self) -> None:
        # Lives as long as the log; the OS removes it when it is closed or collected.
        self._file = tempfile.TemporaryFile("w+b")  # noqa: SIM115
        self.steps = 0
        self.last_t_s: float | None = None
        self.latency = LatencyHistogram()
        self.deadline_misses = 0
        # (vehicle time, periods) of each stretch of misses, the first MAX_MISS_EVENTS
        self.deadline_miss_events: list[tuple[float, int]] = []
        self.setpoint_gaps = 0

    def add_deadline_miss(self, t_s: float, periods: int) -> None:
        self.deadline_misses += periods
        if len(self.deadline_miss_events) < MAX_MISS_EVENTS:
            self.deadline_miss_events.append((t_s, periods))

    def add(self, state: VehicleState, step: PilotStep, latency_s: float) -> None:
        """One step; its ``output`` is None for a pilot without the FL-MPC law (NaN columns)."""
        out, ref = step.output, step.ref_pos_m
        thrust_norm = getattr(step.setpoint, "thrust_norm", math.nan)
        nan3, nan4 = (math.nan,) * 3, (math.nan,) * 4
        sp = step.setpoint
        # the attitude asked for, in the state's frames (ZYX Euler of FLU -> ENU); none
        # for rate, torque and position setpoints
        att_sp = (
            euler_zyx_from_rotmat(quat_to_rotmat(frames.quat_ned_frd_to_enu_flu(sp.q_ned_frd)))
            if isinstance(sp, AttitudeSetpoint)
            else nan3
        )
        values = [
            state.t_s, *state.pos_m.tolist(), *state.vel_m_s.tolist(), *ref.tolist(),
            *(nan3 if out is None else out.d_hat.tolist()), math.nan if out is None else out.thrust_n,
            *(nan3 if out is None else out.torque_n_m.tolist()), *(nan4 if out is None else out.V.tolist()),
            0.0 if out is None else out.solve_time_s, 0.0 if out is None else float(out.used_solver),
            *euler_zyx_from_rotmat(quat_to_rotmat(state.q_wxyz)), *state.rates_rad_s.tolist(), latency_s,
            thrust_norm, step.hover_thrust, *att_sp,
        ]  # fmt: skip
        array("d", values).tofile(self._file)  # binary: formatting text cost more than the step
        self.steps += 1
        self.last_t_s = state.t_s
        self.latency.add(latency_s)

    def series(self, from_step: int = 0) -> dict[str, Array]:
        """The rows from step ``from_step`` on (all by default), a column each."""
        width = sum(w for _, w in self.COLUMNS)
        self._file.flush()
        self._file.seek(from_step * width * 8)
        table = np.frombuffer(self._file.read(), dtype=np.float64).reshape(-1, width)
        self._file.seek(0, 2)
        out: dict[str, Array] = {}
        column = 0
        for name, w in self.COLUMNS:
            out[name] = table[:, column] if w == 1 else table[:, column : column + w]
            column += w
        return out
