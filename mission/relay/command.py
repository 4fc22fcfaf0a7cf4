"""``flmpc relay`` (and ``python -m mission.relay``): the relay from the command line,
run until ``--duration``, SIGINT or SIGTERM, its counters printed at exit; SIGUSR1 cuts
the link with ``--outage-on-signal``. See ``docs/relay.md``."""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from types import FrameType
from typing import Any

from mission.relay.engine import Address, Relay
from mission.relay.impairment import COUNTERS, Direction, Impairment, Mode
from mission.schema import ConfigError
from offboard.validation import InvalidValue


def run_relay(
    relay: Relay,
    duration_s: float | None = None,
    stop: threading.Event | None = None,
    on_started: Callable[[Relay], None] | None = None,
) -> dict[str, dict[str, int]]:
    """Start ``relay``, run it until ``duration_s`` has passed or ``stop`` is set, stop it
    and return its final stats. ``on_started(relay)`` is called once it is bound."""
    stop = stop if stop is not None else threading.Event()
    with relay:
        if on_started is not None:
            on_started(relay)
        stop.wait(duration_s)
    return relay.stats()


def format_stats(relay: Relay, stats: dict[str, dict[str, int]]) -> str:
    """The stats as a table, with what is needed to reproduce the run."""
    lines = [
        f"relay {_address_text(relay.listen_address)} -> {_address_text(relay.target)} "
        f"({relay.mode}), {relay.uptime_s:.1f} s, seed {relay.seed}",
        f"{'counter':<20}{'uplink':>12}{'downlink':>12}",
    ]
    for name in COUNTERS:
        lines.append(f"{name:<20}{stats['uplink'][name]:>12}{stats['downlink'][name]:>12}")
    return "\n".join(lines)


@dataclass(frozen=True)
class _Option:
    field: str  # Impairment field
    flag: str  # --FLAG, --uplink-FLAG, --downlink-FLAG
    parse: Callable[[str], Any]
    metavar: str
    help: str


def _address(text: str) -> Address:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return (host, int(port))


def _window(text: str) -> tuple[float, float]:
    start, sep, duration = text.partition(":")
    try:
        if not sep:
            raise ValueError
        return (float(start), float(duration))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected START_S:DURATION_S, got {text!r}") from None


def _jitter_kind(text: str) -> str:
    if text not in ("uniform", "gaussian"):
        raise argparse.ArgumentTypeError(f"expected uniform or gaussian, got {text!r}")
    return text


_OPTIONS: tuple[_Option, ...] = (
    _Option("loss", "loss", float, "P", "probability a datagram is lost"),
    _Option("delay_ms", "delay-ms", float, "MS", "fixed delay"),
    _Option("jitter_ms", "jitter-ms", float, "MS", "jitter: uniform half-width or gaussian sigma"),
    _Option(
        "jitter_distribution",
        "jitter-dist",
        _jitter_kind,
        "uniform|gaussian",
        "jitter law (uniform)",
    ),
    _Option("duplicate", "duplicate", float, "P", "probability a datagram is sent twice"),
    _Option(
        "reorder", "reorder", float, "P", "probability a datagram is held back behind later ones"
    ),
    _Option("reorder_gap", "reorder-gap", int, "N", "later datagrams that pass a held one (1)"),
    _Option("reorder_timeout_ms", "reorder-timeout-ms", float, "MS", "longest hold-back (100)"),
    _Option("corrupt", "corrupt", float, "P", "probability a datagram has bytes flipped"),
    _Option("corrupt_max_bytes", "corrupt-bytes", int, "K", "flip 1..K bytes (1)"),
    _Option(
        "outages",
        "outage",
        _window,
        "START:DURATION",
        "link down from START s for DURATION s (repeatable)",
    ),
    _Option("rate_kbit_s", "rate-kbit-s", float, "KBIT", "rate limit, payload kbit/s (none)"),
    _Option("queue_limit_ms", "queue-ms", float, "MS", "longest wait behind the rate limit (1000)"),
)


DESCRIPTION = (
    "Relay UDP between --listen and --target, impairing each direction "
    "(uplink = offboard client -> vehicle, downlink = vehicle -> client). client-first: "
    "the offboard client sends to --listen and --target is the vehicle. target-first: "
    "the vehicle sends to --listen (as PX4 SITL sends to 14540) and --target is the "
    "offboard process's udpin port. Options apply to both directions; --uplink-X and "
    "--downlink-X override them for one. The stats are printed at exit, SIGINT or "
    "SIGTERM. See docs/relay.md."
)


def add_relay_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``flmpc relay``."""
    relay = subparsers.add_parser(
        "relay",
        help="a UDP relay that impairs the link (loss, delay, jitter, outages, ...)",
        description=DESCRIPTION,
    )
    configure_relay_arguments(relay)
    relay.set_defaults(handler=run_relay_command)


def configure_relay_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--listen",
        type=_address,
        required=True,
        metavar="HOST:PORT",
        help="where the relay binds: the side that sends first sends here (port 0: any)",
    )
    parser.add_argument(
        "--target",
        type=_address,
        required=True,
        metavar="HOST:PORT",
        help="where the relay forwards what arrives on --listen",
    )
    parser.add_argument(
        "--mode",
        choices=[mode.value for mode in Mode],
        default=Mode.CLIENT_FIRST.value,
        help="who sends first: the client (default) or the vehicle",
    )
    parser.add_argument("--seed", type=int, metavar="N", help="seed (default: random, printed)")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    parser.add_argument("--json", action="store_true", help="print the stats as JSON")
    parser.add_argument(
        "--outage-on-signal",
        type=float,
        metavar="S",
        help="on SIGUSR1, cut the link both ways for S seconds from then (kill -USR1 PID): "
        "an outage at a moment of the flight chosen from outside",
    )
    for prefix, title in (
        ("", "impairments (both directions)"),
        ("uplink-", "uplink only (client -> vehicle), overriding the above"),
        ("downlink-", "downlink only (vehicle -> client), overriding the above"),
    ):
        group = parser.add_argument_group(
            title,
            f"--{prefix}FLAG for each flag above, e.g. --{prefix}loss 0.2" if prefix else None,
        )
        for option in _OPTIONS:
            repeated = option.field == "outages"
            group.add_argument(
                f"--{prefix}{option.flag}",
                dest=_dest(prefix, option),
                type=option.parse,
                metavar=option.metavar,
                action="append" if repeated else "store",
                default=None,
                help=option.help if not prefix else argparse.SUPPRESS,
            )


def _dest(prefix: str, option: _Option) -> str:
    return prefix.replace("-", "_") + option.field


def _impairment_from_args(args: argparse.Namespace, prefix: str) -> Impairment:
    values: dict[str, Any] = {}
    flags: dict[str, str] = {}
    for option in _OPTIONS:
        for source in (prefix, ""):  # the direction's own value wins
            value = getattr(args, _dest(source, option), None)
            if value is not None:
                values[option.field] = tuple(value) if option.field == "outages" else value
                flags[option.field] = f"--{source}{option.flag}"
                break
    try:
        return Impairment(**values)
    except InvalidValue as exc:
        raise ConfigError(flags.get(exc.key, exc.key), exc.value, exc.expected) from None


def relay_from_args(args: argparse.Namespace) -> Relay:
    return Relay(
        listen=args.listen,
        target=args.target,
        mode=args.mode,
        uplink=_impairment_from_args(args, "uplink-"),
        downlink=_impairment_from_args(args, "downlink-"),
        seed=args.seed,
    )


def run_relay_command(args: argparse.Namespace) -> int:
    """``flmpc relay``: run until --duration, SIGINT or SIGTERM; print the stats."""
    for flag, value in (
        ("--duration", args.duration),
        ("--outage-on-signal", args.outage_on_signal),
    ):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise ConfigError(flag, value, "a duration > 0 s")
    relay = relay_from_args(args)
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    def on_outage_signal(signum: int, frame: FrameType | None) -> None:
        if relay.started_at is None:
            return  # not bound yet: nothing to cut
        relay.outage(args.outage_on_signal)
        print(f"relay: SIGUSR1 at {relay.uptime_s:.3f} s, link cut both ways for "
              f"{args.outage_on_signal:g} s", file=sys.stderr, flush=True)  # fmt: skip

    handlers: dict[signal.Signals, Callable[[int, FrameType | None], None]] = {
        signal.SIGINT: on_signal,
        signal.SIGTERM: on_signal,
    }
    if args.outage_on_signal is not None:
        handlers[signal.SIGUSR1] = on_outage_signal
    previous: dict[signal.Signals, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for sig, handler in handlers.items():
            previous[sig] = signal.signal(sig, handler)
    try:
        stats = run_relay(relay, args.duration, stop, on_started=_announce)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if args.json:
        summary = {
            "listen": _address_text(relay.listen_address),
            "target": _address_text(relay.target),
            "mode": relay.mode.value,
            "seed": relay.seed,
            "uptime_s": round(relay.uptime_s, 3),
            **stats,
        }
        print(json.dumps(summary, indent=2))
    else:
        print(format_stats(relay, stats))
    return 0


def _announce(relay: Relay) -> None:
    up, down = relay.impairment(Direction.UPLINK), relay.impairment(Direction.DOWNLINK)
    print(
        f"relay: {_address_text(relay.listen_address)} <-> {_address_text(relay.target)} "
        f"from {_address_text(relay.upstream_address)} ({relay.mode}), seed {relay.seed}, "
        f"arrival times from the {'kernel' if relay.kernel_timestamps else 'relay thread'}\n"
        f"  uplink:   {_describe(up)}\n  downlink: {_describe(down)}",
        file=sys.stderr,
        flush=True,
    )


def _describe(imp: Impairment) -> str:
    default = Impairment()
    changed = [
        f"{f.name}={getattr(imp, f.name)!r}"
        for f in fields(imp)
        if getattr(imp, f.name) != getattr(default, f.name)
    ]
    return ", ".join(changed) if changed else "transparent"


def _address_text(address: Address) -> str:
    return f"{address[0]}:{address[1]}"


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m mission.relay ARGS``: the same as ``flmpc relay ARGS``."""
    parser = argparse.ArgumentParser(prog="python -m mission.relay", description=DESCRIPTION)
    configure_relay_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run_relay_command(args)
    except (ConfigError, OSError, ValueError) as exc:
        print(f"relay: {exc}", file=sys.stderr)
        return 2
