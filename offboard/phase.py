"""Where an offboard mission is: what the process streams and commands depends on it."""

from __future__ import annotations

import enum


class Phase(enum.Enum):
    CONNECT = "connect"
    ARM = "arm"
    TAKEOFF = "takeoff"
    PRE_OFFBOARD = "pre_offboard"
    OFFBOARD = "offboard"
    LINK_LOST = "link_lost"  # not commanding: the vehicle's offboard-loss failsafe flies it
    RESUME = "resume"  # the link is back: the law streams (not learning) until it flies the vehicle again
    HOLD = "hold"
    LAND = "land"
    DONE = "done"
