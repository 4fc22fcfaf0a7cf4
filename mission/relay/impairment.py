"""What the relay does to a link, as data: the directions, the reasons a datagram is
dropped, the counters, and one direction's :class:`Impairment` (validated on creation)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Literal

from offboard.validation import require

JitterDistribution = Literal["uniform", "gaussian"]


class Mode(StrEnum):
    CLIENT_FIRST = "client-first"  # offboard client sends first to listen; target = vehicle
    TARGET_FIRST = "target-first"  # vehicle sends first to listen; target = offboard process


class Direction(StrEnum):
    UPLINK = "uplink"  # offboard client -> vehicle
    DOWNLINK = "downlink"  # vehicle -> offboard client


class DropReason(StrEnum):
    LOSS = "loss"  # random loss
    OUTAGE = "outage"  # arrived, or came due, inside an outage window
    RATE = "rate"  # would have waited longer than queue_limit_ms behind the rate limit
    NO_PEER = "no_peer"  # from the target before anyone sent to the listen socket
    SEND_ERROR = "send_error"  # sendto() failed (logged at debug level)


# Per-direction counters, in print order. A datagram is counted once when it arrives; a
# duplicate adds one copy. At any moment, for each direction:
#   received + duplicated == forwarded + sum(dropped_*) + queued
COUNTERS: tuple[str, ...] = (
    "received",
    "forwarded",
    *(f"dropped_{reason}" for reason in DropReason),
    "duplicated",
    "reordered",  # copies delivered after a datagram that arrived later than them
    "corrupted",
    "delayed",  # copies sent later than they arrived (delay, jitter, rate queue, hold-back)
    "queued",  # gauge: copies waiting in the scheduler or held back for reordering
    "late_max_us",  # gauge: the latest a copy has left after its due time (relay slack)
    "bytes_received",
    "bytes_forwarded",
)


@dataclass(frozen=True)
class Impairment:
    """What one direction of the link does to datagrams. The default is a perfect link.

    Applied in this order to each arriving datagram: outage, loss, corruption,
    duplication, rate limit, delay + jitter, reordering hold-back.

    - ``loss``: probability a datagram is dropped.
    - ``delay_ms`` + jitter: each datagram waits ``delay_ms + J`` (never below 0), J
      uniform in [-jitter_ms, +jitter_ms] or gaussian with standard deviation
      ``jitter_ms``. Like netem, jitter larger than the spacing of datagrams reorders
      them (counted in ``reordered``); a duplicate leaves with its original.
    - ``duplicate``: probability a datagram is sent twice.
    - ``reorder``: probability a datagram is held back until ``reorder_gap`` later
      datagrams of the same direction have been sent, or for ``reorder_timeout_ms`` if
      they do not come.
    - ``corrupt``: probability 1 .. ``corrupt_max_bytes`` distinct bytes of a datagram
      are XORed with a random non-zero mask (length unchanged; both copies of a
      duplicate carry the same damage).
    - ``outages``: ``(start_s, duration_s)`` windows from relay start in which the link is
      down: nothing that arrives is accepted and nothing that falls due is delivered.
    - ``rate_kbit_s``: serialisation at this rate (datagram payload bytes, no IP/UDP
      headers, like a serial radio); a datagram that would wait longer than
      ``queue_limit_ms`` behind the ones before it is dropped. None: unlimited.
    """

    loss: float = 0.0  # probability per datagram
    delay_ms: float = 0.0
    jitter_ms: float = 0.0  # half-width (uniform) or standard deviation (gaussian)
    jitter_distribution: JitterDistribution = "uniform"
    duplicate: float = 0.0  # probability per datagram
    reorder: float = 0.0  # probability per datagram
    reorder_gap: int = 1  # later datagrams that overtake a held-back one
    reorder_timeout_ms: float = 100.0
    corrupt: float = 0.0  # probability per datagram
    corrupt_max_bytes: int = 1
    outages: tuple[tuple[float, float], ...] = ()  # (start_s, duration_s) from start()
    rate_kbit_s: float | None = None
    queue_limit_ms: float = 1000.0

    def __post_init__(self) -> None:
        self._validate()

    def _validate(self) -> None:
        for name in ("loss", "duplicate", "reorder", "corrupt"):
            value = getattr(self, name)
            require(0.0 <= value <= 1.0, name, value, "a probability in [0, 1]")
        for name in ("delay_ms", "jitter_ms", "reorder_timeout_ms", "queue_limit_ms"):
            value = getattr(self, name)
            require(math.isfinite(value) and value >= 0.0, name, value, "a finite value >= 0 ms")
        require(
            self.jitter_distribution in ("uniform", "gaussian"),
            "jitter_distribution",
            self.jitter_distribution,
            "'uniform' or 'gaussian'",
        )
        require(self.reorder_gap >= 1, "reorder_gap", self.reorder_gap, "an integer >= 1")
        require(
            self.corrupt_max_bytes >= 1,
            "corrupt_max_bytes",
            self.corrupt_max_bytes,
            "an integer >= 1",
        )
        for start_s, duration_s in self.outages:
            require(
                math.isfinite(start_s)
                and start_s >= 0
                and math.isfinite(duration_s)
                and duration_s > 0,
                "outages",
                (start_s, duration_s),
                "(start_s >= 0, duration_s > 0)",
            )
        if self.rate_kbit_s is not None:
            require(
                math.isfinite(self.rate_kbit_s) and self.rate_kbit_s > 0,
                "rate_kbit_s",
                self.rate_kbit_s,
                "a rate > 0 kbit/s, or None for unlimited",
            )
