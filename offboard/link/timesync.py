"""Time sync: TIMESYNC requests and answers, the round trip and the vehicle's clock offset
(the real-time loop's estimate of a sample's age)."""

from __future__ import annotations

import time
from typing import Any

from offboard.link.transport import Transport


class TimeSyncService(Transport):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.timesync_rtt_s: list[float] = []
        self.timesync_offset_ns: float | None = None  # vehicle clock - our clock
        self._timesync_pending: dict[int, float] = {}
        self._decoders["TIMESYNC"] = self._decode_timesync

    def _decode_timesync(self, msg: Any) -> None:
        self._on_timesync(msg.tc1, msg.ts1)

    def send_timesync(self) -> None:
        """TIMESYNC request; the answer updates ``timesync_rtt_s`` and the offset."""
        now_ns = time.monotonic_ns()
        self._timesync_pending[now_ns] = self.clock()
        if len(self._timesync_pending) > 16:
            self._timesync_pending.pop(next(iter(self._timesync_pending)))
        self._send(self.mav.timesync_send, 0, now_ns)

    def _on_timesync(self, tc1: int, ts1: int) -> None:
        if tc1 == 0:  # a request from the vehicle: answer with our time
            self._send(self.mav.timesync_send, time.monotonic_ns(), ts1)
            return
        if ts1 not in self._timesync_pending:
            return
        self._timesync_pending.pop(ts1)
        now_ns = time.monotonic_ns()
        rtt_ns = now_ns - ts1
        self.timesync_rtt_s.append(rtt_ns * 1e-9)
        # Vehicle time at the midpoint of the exchange minus ours then.
        self.timesync_offset_ns = tc1 - (ts1 + rtt_ns / 2.0)

    def one_way_latency_s(self) -> float:
        """Half the median of the last TIMESYNC round trips (0 before any)."""
        recent = sorted(self.timesync_rtt_s[-9:])
        return 0.5 * recent[len(recent) // 2] if recent else 0.0
