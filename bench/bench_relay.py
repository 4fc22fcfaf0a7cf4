"""The relay's real-time slack over loopback UDP: the latency it adds to an unimpaired
link (against a direct socket pair, the baseline, in the same run), how closely a
configured delay and jitter come out at the far end, and how long ``stop()`` takes with
datagrams queued. The decisions themselves are exact and tested against a scripted clock
(tests/mission/test_relay_schedule.py); this is what a busy machine adds to them.

    python bench/bench_relay.py [--count N] [--repeats R]

Each figure is the median over R runs of N datagrams (1 ms apart) of each run's median /
p99, with the runs' spread.
"""

from __future__ import annotations

import argparse
import socket
import struct
import sys
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from mission.relay import Impairment, Relay  # noqa: E402

STAMP = struct.Struct("<Id")  # index, send time (time.monotonic() s)
LOOPBACK = "127.0.0.1"


def _socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((LOOPBACK, 0))
    sock.settimeout(5.0)
    return sock


def _latencies_ms(send_to: tuple[str, int], sender: socket.socket, receiver: socket.socket,
                  count: int) -> np.ndarray:  # fmt: skip
    arrivals: list[tuple[float, bytes]] = []

    def record() -> None:
        for _ in range(count):
            data = receiver.recv(256)
            arrivals.append((time.monotonic(), data))

    recorder = threading.Thread(target=record)
    recorder.start()
    for i in range(count):
        sender.sendto(STAMP.pack(i, time.monotonic()), send_to)
        time.sleep(0.001)
    recorder.join(30.0)
    return np.array([(t - STAMP.unpack(d)[1]) * 1e3 for t, d in arrivals])


def direct_ms(count: int) -> np.ndarray:
    sender, receiver = _socket(), _socket()
    try:
        return _latencies_ms(receiver.getsockname(), sender, receiver, count)
    finally:
        sender.close()
        receiver.close()


def relayed_ms(count: int, impairment: Impairment) -> np.ndarray:
    client, vehicle = _socket(), _socket()
    try:
        with Relay(target=vehicle.getsockname(), uplink=impairment, seed=1) as relay:
            return _latencies_ms(relay.listen_address, client, vehicle, count)
    finally:
        client.close()
        vehicle.close()


def stop_ms() -> float:
    client, vehicle = _socket(), _socket()
    try:
        relay = Relay(target=vehicle.getsockname(), uplink=Impairment(delay_ms=10_000.0)).start()
        for i in range(100):
            client.sendto(STAMP.pack(i, 0.0), relay.listen_address)
        deadline = time.monotonic() + 5.0
        while relay.stats()["uplink"]["queued"] < 100 and time.monotonic() < deadline:
            time.sleep(0.001)
        begin = time.perf_counter()
        relay.stop()
        return (time.perf_counter() - begin) * 1e3
    finally:
        client.close()
        vehicle.close()


def _row(name: str, runs: list[np.ndarray], expected: str) -> str:
    medians = [float(np.median(r)) for r in runs]
    p99s = [float(np.percentile(r, 99)) for r in runs]
    return (f"| {name} | {expected} | {np.median(medians):.3f} ({min(medians):.3f}-{max(medians):.3f}) "
            f"| {np.median(p99s):.3f} ({min(p99s):.3f}-{max(p99s):.3f}) |")  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--count", type=int, default=1000, help="datagrams a run (1 ms apart)")
    parser.add_argument("--repeats", type=int, default=5, help="runs per figure")
    args = parser.parse_args()
    direct = [direct_ms(args.count) for _ in range(args.repeats)]
    clean = [relayed_ms(args.count, Impairment()) for _ in range(args.repeats)]
    delayed = [relayed_ms(args.count, Impairment(delay_ms=20.0, jitter_ms=10.0))
               for _ in range(args.repeats)]  # fmt: skip
    stops = [stop_ms() for _ in range(args.repeats)]
    print(f"relay over loopback UDP, {args.repeats} runs of {args.count} datagrams 1 ms apart "
          "(median of the runs' figures, range)")  # fmt: skip
    print("| link | configured | latency median ms | latency p99 ms |")
    print("|---|---|---|---|")
    print(_row("direct socket pair (baseline)", direct, "-"))
    print(_row("relay, unimpaired", clean, "0"))
    print(_row("relay, delay 20 +- 10 ms uniform", delayed, "20 (10-30)"))
    added = np.median([np.median(c) for c in clean]) - np.median([np.median(d) for d in direct])
    ratio = np.median([np.percentile(c, 99) for c in clean]) / max(
        np.median([np.percentile(d, 99) for d in direct]), 1e-9
    )
    late = [float(np.percentile(d, 99)) - 30.0 for d in delayed]
    print(f"relay's added latency, median: {added:.3f} ms; p99 ratio relay / direct: {ratio:.2f}")
    print(
        f"delayed link's p99 beyond its 30 ms bound (the relay's slack): {np.median(late):+.3f} ms"
    )
    print(
        f"stop() with 100 datagrams queued: median {np.median(stops):.2f} ms, max {max(stops):.2f} ms"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
