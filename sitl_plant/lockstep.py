"""Lockstep between the SITL vehicle and its offboard peer: the handshake state, pure.

The vehicle advances in ticks; after a tick whose telemetry carried an ODOMETRY to the
lockstep peer, it does not advance again until the peer has answered that tick with a
setpoint whose ``time_boot_ms`` is at least the tick's (the peer echoes
``ODOMETRY.time_usec // 1000``), or until a wall-clock timeout. The protocol is written
up in ``docs/lockstep.md``; the sockets and the clock live in
``sitl_plant.mavlink.server``, which drives this class.

No clocks, no I/O: every time is passed in (``now_s``, wall seconds from any monotonic
origin), so the state machine is tested without sockets.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

# the bounded busy wait for the peer's answer (``SitlWireConfig.lockstep_spin_s``; the
# offboard side's alike): its upper bound, and how many waits sleep at once after one
# that outlasted the spin
MAX_LOCKSTEP_SPIN_S = 0.01
SPIN_BACKOFF_WAITS = 50


class GateEvent(StrEnum):
    """What ``LockstepGate.answer`` made of a peer's time stamp."""

    ANSWERED = "answered"  # the stamp answers the awaited tick (or a later one)
    STALE = "stale"  # an older tick: counted, no effect
    FUTURE = "future"  # later than any tick sent: not from a lockstep peer, ignored


@dataclass
class LockstepGate:
    """Which tick the peer still has to answer.

    ``awaited_ms``: time_boot_ms (ms, simulated) of the latest tick sent to the peer with
    an ODOMETRY; the vehicle may advance once ``answered_ms >= awaited_ms``.
    ``sent_ms``: the newest tick time sent at all; answers stamped later than it cannot
    echo our telemetry (a peer stamping its own clock) and are ignored.
    Before the peer's first answer there is no timeout: the peer may still be starting.
    """

    timeout_s: float = 2.0  # wall clock, once the peer has answered at least once
    resend_s: float = 0.5  # wall clock: re-send the awaited telemetry while waiting
    awaited_ms: int = -1
    answered_ms: int = -1
    sent_ms: int = -1
    peer_seen: bool = False
    timeouts: int = 0
    wait_started_s: float | None = None
    last_resend_s: float = 0.0

    def __post_init__(self) -> None:
        if not self.timeout_s > 0.0:
            raise ValueError(f"timeout_s must be > 0, got {self.timeout_s!r}")
        if not self.resend_s > 0.0:
            raise ValueError(f"resend_s must be > 0, got {self.resend_s!r}")

    @property
    def answered(self) -> bool:
        """True when the vehicle may take its next tick."""
        return self.answered_ms >= self.awaited_ms

    def sent(self, time_boot_ms: int, awaits_answer: bool) -> None:
        """A tick's telemetry went out; ``awaits_answer``: it carried an ODOMETRY."""
        self.sent_ms = max(self.sent_ms, time_boot_ms)
        if awaits_answer:
            self.awaited_ms = max(self.awaited_ms, time_boot_ms)

    def answer(self, time_boot_ms: int) -> GateEvent:
        """The peer sent a setpoint stamped ``time_boot_ms`` (ms)."""
        if time_boot_ms > self.sent_ms:
            return GateEvent.FUTURE
        self.peer_seen = True
        if time_boot_ms <= self.answered_ms:
            return GateEvent.STALE
        self.answered_ms = time_boot_ms
        return GateEvent.ANSWERED

    def start_wait(self, now_s: float) -> None:
        """The vehicle has stopped to wait for an answer at wall time ``now_s``."""
        if self.wait_started_s is None:
            self.wait_started_s = now_s
            self.last_resend_s = now_s

    def end_wait(self) -> None:
        self.wait_started_s = None

    def deadline_s(self) -> float | None:
        """Wall time at which the wait must end (timeout or re-send), None if not waiting."""
        if self.wait_started_s is None:
            return None
        resend = self.last_resend_s + self.resend_s
        if not self.peer_seen:
            return resend
        return min(resend, self.wait_started_s + self.timeout_s)

    def due_resend(self, now_s: float) -> bool:
        """True (once per ``resend_s``) when the awaited telemetry should go out again."""
        if self.wait_started_s is None or now_s < self.last_resend_s + self.resend_s:
            return False
        self.last_resend_s = now_s
        return True

    def timed_out(self, now_s: float) -> bool:
        """True if the peer, once seen, has not answered within ``timeout_s``; the tick is
        then taken as answered (and counted) so that the vehicle goes on."""
        if not self.peer_seen or self.wait_started_s is None:
            return False
        if now_s < self.wait_started_s + self.timeout_s:
            return False
        self.timeouts += 1
        self.answered_ms = self.awaited_ms
        return True
