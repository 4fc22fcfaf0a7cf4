"""A link-impairment relay: a small UDP proxy that loses, delays, jitters, duplicates,
reorders and corrupts datagrams, and cuts the link for outage windows, separately for
each direction and reproducibly for a seed (``docs/relay.md``).

Directions are named after the vehicle link: **uplink** is offboard client -> vehicle,
**downlink** is vehicle -> offboard client. The mode says which side sends first:

- ``client-first``: the offboard client sends first, to ``listen``; ``target`` is the
  vehicle. Uplink = listen -> target.
- ``target-first``: the vehicle sends first (PX4 SITL sends telemetry to 14540 where the
  offboard process listens with ``udpin``); the vehicle is pointed at ``listen`` and
  ``target`` is the offboard process's listening port. Uplink = target -> listen.

Its parts: ``impairment`` (what a direction does, as validated data), ``schedule`` (the
decisions and timing, free of sockets and clocks), ``engine`` (the UDP sockets and the
thread) and ``command`` (``flmpc relay``).
"""

from mission.relay.command import add_relay_parser, relay_from_args, run_relay, run_relay_command
from mission.relay.engine import Relay
from mission.relay.impairment import COUNTERS, Direction, DropReason, Impairment, Mode

__all__ = [
    "COUNTERS",
    "Direction",
    "DropReason",
    "Impairment",
    "Mode",
    "Relay",
    "add_relay_parser",
    "relay_from_args",
    "run_relay",
    "run_relay_command",
]
