"""The relay's counter identity (``mission.relay.impairment.COUNTERS``), for tests of its
schedule and of its engine alike."""

from __future__ import annotations


def assert_balanced(stats: dict[str, int]) -> None:
    """Every datagram is accounted for: forwarded, dropped for a reason, or queued."""
    dropped = sum(v for k, v in stats.items() if k.startswith("dropped_"))
    assert stats["received"] + stats["duplicated"] == stats["forwarded"] + dropped + stats["queued"]
