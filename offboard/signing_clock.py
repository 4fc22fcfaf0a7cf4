"""MAVLink 2 signing timestamps: 10 us units since 2015-01-01 UTC. Apart from the link
package (which imports pymavlink) so that key tools and launchers read the clock without
loading the MAVLink stack."""

from __future__ import annotations

import time

SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01 UTC


def signing_timestamp_now(unix_s: float | None = None) -> int:
    """Now (or ``unix_s``) as a MAVLink signing timestamp: 10 us units since 2015-01-01."""
    t = time.time() if unix_s is None else unix_s
    return max(0, int((t - SIGNING_EPOCH_UNIX_S) * 100_000))
