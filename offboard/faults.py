"""Why the controller did not apply its nominal law: an enum, counted, never a bare string."""

from __future__ import annotations

import enum
from collections import Counter


class Fault(enum.Enum):
    QP_FAILED = "qp_failed"  # the solver (OSQP, IPOPT) did not return a solution: shifted plan used
    QP_TIME_BUDGET = "qp_time_budget"  # the solver hit its time limit: its iterate is not trusted
    THRUST_LOW = "thrust_low"  # collective thrust below the range where beta is invertible
    TILT_LIMIT = "tilt_limit"  # attitude beyond the guard: inverse refused, hover-hold law
    NONFINITE_STATE = "nonfinite_state"  # NaN or inf in the state: hover-hold law
    NONFINITE_OUTPUT = "nonfinite_output"  # law produced NaN or inf: hover-hold law
    STALE_TELEMETRY = "stale_telemetry"  # no valid state for longer than the limit


class FaultCounter:
    """Counts faults by reason; ``as_dict()`` goes into summaries and logs."""

    def __init__(self) -> None:
        self._counts: Counter[Fault] = Counter()

    def record(self, fault: Fault) -> None:
        self._counts[fault] += 1

    def count(self, fault: Fault) -> int:
        return self._counts[fault]

    def total(self) -> int:
        return sum(self._counts.values())

    def as_dict(self) -> dict[str, int]:
        return {fault.value: self._counts[fault] for fault in Fault}
