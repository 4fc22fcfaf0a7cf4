"""When the real-time loop steps: locked to the state stream, bounded by the control rate.

A step follows each fresh sample at once, so a sample waits only for the step's own work,
not for a free-running clock's next tick (up to a whole period). Never two steps on fresh
samples closer than ``MIN_GAP`` periods; with no fresh sample ``FALLBACK`` periods after
the last step, a step on the latest one (a step without new telemetry), and the next fresh
one is stepped on at once. A step credit (one per period, a little more so that the loop
re-locks to the stream after a delay, at most ``CREDIT_MAX``) bounds the rate: a stream
faster than the control rate or jittery samples never make the loop step faster than the
rate (the controller integrates one period per step).

Deadline misses are the control periods that pass without a step while the loop is never
idle (busy in steps, or woken late from a wait): steps of 1.5 periods miss one period in
three, a 50 ms stall at 100 Hz four; a slow or silent stream, which the loop waits for,
misses none.

Pure: the caller passes the clock's readings and the newest sample's stamp.
"""

from __future__ import annotations

from dataclasses import dataclass

# In control periods: the least spacing of two steps, and how long after a step one
# follows without a fresh sample.
MIN_GAP = 0.75
FALLBACK = 1.25
# The step credit: at most this many steps in advance, earned this much faster than one
# per period (a loop held back by the credit then re-locks to the stream within ~20 steps).
CREDIT_MAX = 1.5
CREDIT_GAIN = 0.05


@dataclass(frozen=True)
class StepTaken:
    missed_periods: int  # deadline misses since the step before
    stale: bool  # on the sample the last step used (no new telemetry)


class RealtimeSchedule:
    def __init__(self, period_s: float, now_s: float) -> None:
        self.period_s = period_s
        self.restart(now_s)

    def restart(self, now_s: float) -> None:
        """The first step at once (also after a link loss)."""
        self._last_step_s = now_s - FALLBACK * self.period_s
        self._credit, self._credited_at_s = CREDIT_MAX, now_s
        self._last_stamp_ms = -1
        self._stale = False
        # the stretch since the loop last waited: its start, and the steps taken in it
        self._busy_since_s, self._busy_steps = now_s, 0

    def wake_time(self, now_s: float, stamp_ms: int) -> float | None:
        """None when a step is due now on the sample ``stamp_ms``; otherwise when to look
        again (what holds the step back: a sample, the gap, the credit, the fallback)."""
        period = self.period_s
        fallback = self._last_step_s + FALLBACK * period
        self._credit = min(
            CREDIT_MAX,
            self._credit + (1.0 + CREDIT_GAIN) * (now_s - self._credited_at_s) / period,
        )
        self._credited_at_s = now_s
        fresh = stamp_ms != self._last_stamp_ms
        earliest = self._last_step_s + (0.0 if self._stale else MIN_GAP * period)
        if fresh and now_s >= earliest and self._credit >= 1.0:
            self._stale = False
            return None
        if now_s >= fallback and self._credit >= 1.0:
            self._stale = not fresh
            return None
        credit_at = now_s + (1.0 - self._credit) * period / (1.0 + CREDIT_GAIN)
        return min(t for t in (fallback, credit_at, earliest if fresh else fallback) if t > now_s)

    def waited(self, wake_s: float, now_s: float) -> None:
        """The loop was idle until ``now_s``: ready again at the wake at latest."""
        self._busy_since_s, self._busy_steps = min(now_s, wake_s), 0

    def take_step(self, now_s: float, stamp_ms: int) -> StepTaken:
        """The step due now goes ahead: the periods it came late by, and whether it is stale."""
        # this step is due at the start of the stretch's period number busy_steps
        missed = max(0, int((now_s - self._busy_since_s) / self.period_s + 1e-6) - self._busy_steps)
        self._busy_steps += missed + 1
        self._last_stamp_ms = stamp_ms
        self._last_step_s = now_s
        self._credit -= 1.0
        return StepTaken(missed, self._stale)
