"""Real-time scheduling of the offboard process (``--realtime-priority``, Linux).

On a companion computer shared with a camera pipeline or a mapping stack, the control
loop at normal priority waits for a core whenever the others are busy: measured here with
three CPU-bound processes on two cores, the real-time helix got 70-120 ms gaps between
steps and diverged (the tracking-error guard landed it). Under SCHED_FIFO it preempts
them and flies as on an idle machine. The loop sleeps between steps (it never spins in
real time), so it takes no more CPU at a real-time priority than at a normal one.
Children started afterwards inherit the policy: ``flmpc run``'s SITL vehicle too; the
one that is not part of the loop (the run's figures, drawn while the vehicle lands) goes
back to normal priority (``normal_priority``).
"""

from __future__ import annotations

import os
import sys
from typing import Any

from mission.schema import ConfigError

OPTION = "--realtime-priority"
PRIORITY_RANGE = (1, 99)  # SCHED_FIFO's on Linux


def use_realtime_priority(priority: int) -> None:
    """Run this process (and the children it starts later) under SCHED_FIFO at
    ``priority``. ConfigError naming the option when the value or the system refuses it
    (it needs root or CAP_SYS_NICE), so that nothing starts at the wrong priority."""
    low, high = PRIORITY_RANGE
    if not low <= priority <= high:
        raise ConfigError(OPTION, priority, f"{low} to {high}")
    if not sys.platform.startswith("linux"):
        raise ConfigError(OPTION, priority, "Linux (SCHED_FIFO)")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError as exc:
        raise ConfigError(
            OPTION, priority, "permission to use SCHED_FIFO (root or CAP_SYS_NICE)"
        ) from exc


def normal_priority() -> None:
    """This process back to the normal policy if it inherited a real-time one: its work
    (seconds of CPU for the figures) would otherwise hold a core until it ends from the
    loop's processes at the same priority (SCHED_FIFO does not time-slice them)."""
    if hasattr(os, "sched_getscheduler") and os.sched_getscheduler(0) in (
        os.SCHED_FIFO,
        os.SCHED_RR,
    ):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def scheduling_figures() -> dict[str, Any]:
    """This process's scheduling policy and priority, for the run's summary."""
    if not hasattr(os, "sched_getscheduler"):
        return {"policy": "default", "priority": 0}
    policy = os.sched_getscheduler(0)
    name = {os.SCHED_FIFO: "fifo", os.SCHED_RR: "rr"}.get(policy, "normal")
    return {"policy": name, "priority": os.sched_getparam(0).sched_priority}


__all__ = ["OPTION", "normal_priority", "scheduling_figures", "use_realtime_priority"]
