"""Bad input everywhere, in flight: while the bundled SITL (subprocess, lockstep) and the
offboard process fly the helix for 20 s, a stranger's socket sends 10,000 malformed
datagrams to each of them (random bytes, cut and garbled frames of every message the
receiver handles, broken CRCs, unknown message ids, wrong target ids, absurd values,
empty datagrams and datagrams of 65,507 bytes), 2,000 a second (the mission, connect to
landed, takes longer than the fuzzer's 5 s of wall time).

What must hold: both processes keep running and the mission completes (exit code 0);
the counters account for what was sent (the SITL's stop line by reason, exactly as a
fresh pymavlink parser classifies each datagram; the offboard link's ``foreign_address``
for every datagram from the stranger, whose address is not the vehicle's it pinned at
the first heartbeat); the truth log's 3D tracking RMSE within 1.2x of a clean run.

Each flight runs once per module and is shared by the tests that judge it; every flight
is bounded (``WALL_LIMIT_S``). Kernel drops at a receiving socket (``/proc/net/udp``) are
read while it is open and taken off what it could have counted.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import random
import signal
import socket
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from functools import cache
from pathlib import Path
from typing import Any

import pytest

from mission.config import load_mission
from mission.offboard_run import run_offboard
from mission.sitl_run import run_with_sitl, truth_figures
from offboard.process import OffboardProcess
from tests.helpers.udp_table import udp_socket_row

from .conftest import launch_sitl

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as ml

pytestmark = pytest.mark.integration

MISSION = "helix"
DURATION_S = 20.0  # offboard flight, simulated: the mission outlasts the fuzzer (5 s wall)
DATAGRAMS = 10_000  # to each process
RATE_HZ = 2000.0  # datagrams per second to each process: all sent within the flight
OVERSIZED = 20  # of them 65,507 bytes long (each fills a third of a default socket buffer)
# whole offboard mission, wall, then it is stopped: a guard against a hung flight, not a
# bound on speed (at load 11-12 on 2 cores a flight took 57 s)
WALL_LIMIT_S = 180.0
RMSE_FACTOR = 1.2
VEHICLE_SYSID = 1
STRANGER_SYSID, STRANGER_COMPID = 77, 190
OTHER_SYSTEM = 42  # targets nobody here
ABSURD = (math.nan, math.inf, -math.inf, 1e38, -1e38, 3.4028235e38, 1e-45, 2.0**31)
PARSE_REASONS = (
    "bad_crc",
    "bad_prefix",
    "bad_data",
    "truncated",
    "unknown_message",
    "parser_error",
)
TARGETED = {
    "COMMAND_LONG", "COMMAND_INT", "SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED",
    "SET_ACTUATOR_CONTROL_TARGET", "PARAM_SET", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST",
    "SET_MODE", "MISSION_REQUEST_LIST", "FILE_TRANSFER_PROTOCOL",
}  # fmt: skip


# ---------------------------------------------------------------------------------------
# The corpora
# ---------------------------------------------------------------------------------------


def _parse(datagram: bytes) -> tuple[list[Any], bool, bool]:
    """(messages incl. BAD_DATA, cut frame left over, parser raised) of a fresh parser."""
    mav = ml.MAVLink(None)
    mav.robust_parsing = True
    try:
        msgs = mav.parse_buffer(datagram) or []
    except Exception:
        return [], False, True
    return msgs, mav.buf_len() > 0, False


def classify(datagram: bytes) -> Counter[str]:
    """The SITL's counters (``WireEvent`` names) for one datagram, as a fresh pymavlink
    parser sees it (docs/sitl-wire.md, "Robustness and counters")."""
    msgs, cut, raised = _parse(datagram)
    out: Counter[str] = Counter(datagram=1)
    if raised:
        out["parser_error"] += 1
    if cut:
        out["truncated"] += 1
    for msg in msgs:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            reason = str(getattr(msg, "reason", ""))
            out[
                "bad_crc" if "CRC" in reason else "bad_prefix" if "prefix" in reason else "bad_data"
            ] += 1
        elif kind.startswith("UNKNOWN_"):
            out["unknown_message"] += 1
        else:
            out["message"] += 1
            if kind in TARGETED:
                out["not_for_us"] += 1  # every targeted frame here is for OTHER_SYSTEM
    return out


def _accepted(datagram: bytes) -> bool:
    """True if pymavlink accepts any frame in it (a known id with a right CRC, or any
    unknown id, whose CRC it cannot check)."""
    return any(m.get_type() != "BAD_DATA" for m in _parse(datagram)[0])


def _f(r: random.Random) -> float:
    return r.choice(ABSURD) if r.random() < 0.5 else r.uniform(-1e3, 1e3)


def vehicle_frames(r: random.Random, mav: Any, target: int) -> list[Callable[[], bytes]]:
    """A valid frame of each message the SITL handles, addressed to ``target``, each
    drawn when called (a datagram takes one or two: the three corpora took 9.6 CPU s with
    every frame drawn for each datagram, 4.3 s so)."""
    f = lambda: _f(r)  # noqa: E731
    msgs = [
        lambda: mav.command_long_encode(target, 1, r.choice([400, 176, 22, 21, 20, 511, 510, 512, 520, 410, 31000]), 0, *[f() for _ in range(7)]),
        lambda: mav.command_int_encode(target, 1, 0, r.choice([400, 176, 22, 511]), 0, 0, f(), f(), f(), f(),
                               r.randint(-(2**31), 2**31 - 1), r.randint(-(2**31), 2**31 - 1), f()),
        lambda: mav.set_attitude_target_encode(r.randint(0, 2**32 - 1), target, 1, r.randint(0, 255), [f() for _ in range(4)], f(), f(), f(), f()),
        lambda: mav.set_position_target_local_ned_encode(r.randint(0, 2**32 - 1), target, 1, r.choice([1, 8, 7, 0]), r.randint(0, 65535),
                                                 *[f() for _ in range(11)]),
        lambda: mav.set_actuator_control_target_encode(r.randint(0, 2**64 - 1), r.randint(0, 3), target, 1, [f() for _ in range(8)]),
        lambda: mav.param_set_encode(target, 1, r.choice([b"MPC_XY_P", b"COM_OF_LOSS_T", b"NOPE", b"\xff\xfe"]), f(), r.randint(0, 10)),
        lambda: mav.param_request_read_encode(target, 1, b"MPC_XY_P", r.randint(-32768, 32767)),
        lambda: mav.param_request_list_encode(target, 1),
        lambda: mav.set_mode_encode(target, r.randint(0, 255), r.randint(0, 2**32 - 1)),
        lambda: mav.mission_request_list_encode(target, 1, 0),
        lambda: mav.file_transfer_protocol_encode(0, target, 1, [r.randint(0, 255) for _ in range(251)]),
        lambda: mav.timesync_encode(r.randint(1, 2**62), r.randint(-(2**63), 2**63 - 1)),  # not a request
        lambda: mav.heartbeat_encode(r.randint(0, 255), r.randint(0, 255), r.randint(0, 255), r.randint(0, 2**32 - 1), 4, 3),
    ]  # fmt: skip
    return [lambda encode=encode: bytes(encode().pack(mav)) for encode in msgs]


def telemetry_frames(r: random.Random, mav: Any) -> list[Callable[[], bytes]]:
    """A valid frame of each message the offboard link decodes, from ``mav``'s ids (the
    vehicle's: spoofed), each drawn when called."""
    f = lambda: _f(r)  # noqa: E731
    t32 = lambda: r.randint(0, 2**32 - 1)  # noqa: E731
    msgs = [
        lambda: mav.odometry_encode(r.randint(0, 2**64 - 1), r.choice([1, 20, 8, 0]), r.choice([1, 8, 12, 0]), f(), f(), f(),
                            [f() for _ in range(4)], f(), f(), f(), f(), f(), f(), [f()] * 21, [f()] * 21, 0, 8, 0),
        lambda: mav.local_position_ned_encode(t32(), f(), f(), f(), f(), f(), f()),
        lambda: mav.attitude_encode(t32(), f(), f(), f(), f(), f(), f()),
        lambda: mav.attitude_quaternion_encode(t32(), f(), f(), f(), f(), f(), f(), f(), [f() for _ in range(4)]),
        lambda: mav.heartbeat_encode(2, 12, r.randint(0, 255), t32(), r.randint(0, 255), 3),
        lambda: mav.command_ack_encode(r.choice([176, 400, 22, 21, 511]), r.randint(0, 255), 0, 0, 245, 191),
        lambda: mav.statustext_encode(r.randint(0, 255), bytes(r.randbytes(50)), r.randint(0, 65535), 0),
        lambda: mav.extended_sys_state_encode(r.randint(0, 255), r.randint(0, 255)),
        lambda: mav.global_position_int_encode(t32(), *[r.randint(-(2**31), 2**31 - 1) for _ in range(4)], 0, 0, 0, 0),
        lambda: mav.timesync_encode(r.randint(-(2**63), 2**63 - 1), r.randint(-(2**63), 2**63 - 1)),
    ]  # fmt: skip
    return [lambda encode=encode: bytes(encode().pack(mav)) for encode in msgs]


def mutate(r: random.Random, frames: list[Callable[[], bytes]]) -> bytes:
    """One datagram made from the valid ``frames``: garbled, cut, extended, ..., or noise."""
    fr = bytearray(r.choice(frames)())
    kind = r.choice(("same", "empty", "noise", "bad_crc", "cut", "bitflip", "extend", "insert", "delete",
                     "length", "msgid", "glued_cut"))  # fmt: skip
    if kind == "empty":
        return b""
    if kind == "noise":
        return r.randbytes(r.randint(1, 1400))
    if kind == "bad_crc":
        fr[-1 - r.randint(0, 1)] ^= r.randint(1, 255)
    elif kind == "cut":
        fr = fr[: r.randint(1, len(fr) - 1)]
    elif kind == "bitflip":
        for _ in range(r.randint(1, 8)):
            fr[r.randrange(len(fr))] ^= 1 << r.randrange(8)
    elif kind == "extend":
        fr += r.randbytes(r.randint(1, 64))
    elif kind == "insert":
        i = r.randrange(len(fr))
        fr[i:i] = r.randbytes(r.randint(1, 8))
    elif kind == "delete":
        i = r.randrange(len(fr))
        del fr[i : i + r.randint(1, 8)]
    elif kind == "length":
        fr[1] = r.randint(0, 255)
    elif kind == "msgid":  # an id the dialect lacks: pymavlink accepts it unchecked
        fr[7:10] = r.randint(0x10000, 0xFFFFFF).to_bytes(3, "little")
    elif kind == "glued_cut":
        fr += r.choice(frames)()[: r.randint(1, 20)]
    return bytes(fr)


def _oversized(r: random.Random) -> bytes:
    return b"\x55" * 65507 if r.random() < 0.5 else r.randbytes(65507)


@cache
def malformed_for_sitl(seed: int = 11) -> tuple[bytes, ...]:
    """Datagrams in which pymavlink accepts no frame (nothing for the SITL to act on),
    from frames addressed to it and to others."""
    r = random.Random(seed)
    mav = ml.MAVLink(None, srcSystem=STRANGER_SYSID, srcComponent=STRANGER_COMPID)
    out: list[bytes] = []
    while len(out) < DATAGRAMS - OVERSIZED:
        datagram = mutate(r, vehicle_frames(r, mav, r.choice([VEHICLE_SYSID, 0, OTHER_SYSTEM])))
        if not _accepted(datagram):
            out.append(datagram)
    while len(out) < DATAGRAMS:
        datagram = _oversized(r)
        if not _accepted(datagram):
            out.insert(r.randrange(len(out)), datagram)
    return tuple(out)


@cache
def stranger_frames_for_sitl(seed: int = 12) -> tuple[bytes, ...]:
    """Datagrams with frames pymavlink accepts (valid ones for another system, unknown
    ids, absurd values), mixed with malformed ones; nothing addressed to the vehicle."""
    r = random.Random(seed)
    mav = ml.MAVLink(None, srcSystem=STRANGER_SYSID, srcComponent=STRANGER_COMPID)
    out = [mutate(r, vehicle_frames(r, mav, OTHER_SYSTEM)) for _ in range(DATAGRAMS - OVERSIZED)]
    for _ in range(OVERSIZED):
        out.insert(r.randrange(len(out)), _oversized(r))
    return tuple(out)


@cache
def for_offboard(seed: int = 13) -> tuple[bytes, ...]:
    """Telemetry as the vehicle sends it, garbled or spoofed (system 1) or from another
    system, noise, empty and oversized datagrams: a stranger's, all of it."""
    r = random.Random(seed)
    spoof = ml.MAVLink(None, srcSystem=VEHICLE_SYSID, srcComponent=1)
    other = ml.MAVLink(None, srcSystem=STRANGER_SYSID, srcComponent=1)
    out = [
        mutate(r, telemetry_frames(r, r.choice([spoof, other])))
        for _ in range(DATAGRAMS - OVERSIZED)
    ]
    for _ in range(OVERSIZED):
        out.insert(r.randrange(len(out)), _oversized(r))
    return tuple(out)


def expected_sitl(corpus: tuple[bytes, ...]) -> Counter[str]:
    total: Counter[str] = Counter()
    for datagram in corpus:
        total += classify(datagram)
    return total


# ---------------------------------------------------------------------------------------
# A flight with a fuzzer
# ---------------------------------------------------------------------------------------


def udp_drops(port: int) -> int | None:
    """The kernel's drop count of the UDP socket bound to ``port`` (None: no such socket)."""
    row = udp_socket_row(port)
    return None if row is None else row.drops


@dataclasses.dataclass
class Fuzzer:
    """Sends ``to_sitl`` and ``to_offboard`` interleaved at ``RATE_HZ`` each, from one
    socket, once ``start`` is set; stops sending to the offboard process when
    ``flight_over`` is set (its socket is gone). Counts what comes back to the stranger,
    by source port (``heard_from``): neither process should send it anything."""

    sitl_port: int
    offboard_port: int
    to_sitl: tuple[bytes, ...]
    to_offboard: tuple[bytes, ...]
    start: threading.Event = dataclasses.field(default_factory=threading.Event)
    flight_over: threading.Event = dataclasses.field(default_factory=threading.Event)
    sent_sitl: int = 0
    sent_sitl_in_flight: int = 0  # before the offboard mission ended
    sent_offboard: int = 0
    finished_in_flight: bool = False
    drops_sitl: int | None = None
    drops_offboard: int | None = None
    wall_s: float = 0.0
    heard_from: Counter[int] = dataclasses.field(default_factory=Counter)

    def _listen(self, sock: socket.socket) -> None:
        while True:
            try:
                _, (_, port) = sock.recvfrom(65535, socket.MSG_DONTWAIT)
            except BlockingIOError:
                return
            self.heard_from[port] += 1

    def run(self) -> None:
        if not self.start.wait(30.0):
            return
        sitl, offboard = ("127.0.0.1", self.sitl_port), ("127.0.0.1", self.offboard_port)
        drops0 = (udp_drops(self.sitl_port) or 0, udp_drops(self.offboard_port) or 0)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.bind(("127.0.0.1", 0))
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 21)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            t0 = time.monotonic()
            for i in range(max(len(self.to_sitl), len(self.to_offboard))):
                if i < len(self.to_sitl):
                    sock.sendto(self.to_sitl[i], sitl)
                    self.sent_sitl += 1
                    self.sent_sitl_in_flight += not self.flight_over.is_set()
                if i < len(self.to_offboard) and not self.flight_over.is_set():
                    sock.sendto(self.to_offboard[i], offboard)
                    self.sent_offboard += 1
                if i % 10 == 9:
                    self._listen(sock)
                    if (ahead := t0 + (i + 1) / RATE_HZ - time.monotonic()) > 0:
                        time.sleep(ahead)
            self.wall_s = time.monotonic() - t0
            time.sleep(0.5)  # let both receivers read what is queued
            self._listen(sock)
            self.finished_in_flight = not self.flight_over.is_set()
            drops = (udp_drops(self.sitl_port), udp_drops(self.offboard_port))
            self.drops_sitl = None if drops[0] is None else drops[0] - drops0[0]
            self.drops_offboard = None if drops[1] is None else drops[1] - drops0[1]


@dataclasses.dataclass
class Flight:
    code: int
    summary: dict[str, Any]
    sitl_counters: dict[str, int]
    sitl_alive_at_end: bool
    sitl_returncode: int | None
    fuzzer: Fuzzer
    wall_s: float

    @property
    def link(self) -> dict[str, int]:
        return dict(self.summary["link"]["counters"])

    @property
    def rmse_3d_m(self) -> float:
        return float(self.summary["rmse_m"]["3d"])

    def report(self, name: str) -> str:
        fz = self.fuzzer
        rmse = self.summary.get("rmse_m", {}).get("3d")
        return (f"{name}: exit {self.code}, wall {self.wall_s:.1f} s, rmse 3d {rmse}, sent sitl "
                f"{fz.sent_sitl} (drops {fz.drops_sitl}) offboard {fz.sent_offboard} (drops "
                f"{fz.drops_offboard}) in {fz.wall_s:.1f} s, heard from {dict(fz.heard_from)}, sitl "
                f"{self.sitl_counters}, "
                f"offboard link {self.summary.get('link', {}).get('counters')}")  # fmt: skip


@contextlib.contextmanager
def _bounded_missions(wall_s: float) -> Iterator[None]:
    """Every OffboardProcess run here ends within about ``wall_s``: its own wall-clock
    limit, and a stop request (as SIGINT would) for the waits that do not check it."""
    original = OffboardProcess.run

    def run(self: OffboardProcess) -> Any:
        self.cfg = dataclasses.replace(self.cfg, wall_limit_s=wall_s)
        timer = threading.Timer(wall_s, self.request_stop)
        timer.daemon = True
        timer.start()
        try:
            return original(self)
        finally:
            timer.cancel()

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(OffboardProcess, "run", run)
        yield


def fly_fuzzed(out: Path, to_sitl: tuple[bytes, ...], to_offboard: tuple[bytes, ...]) -> Flight:
    """The helix for DURATION_S in lockstep, the fuzzer starting once the offboard link
    has pinned the vehicle (its ``vehicle: ...`` line)."""
    out.mkdir(parents=True, exist_ok=True)
    truth = out / "truth.csv"
    sitl = launch_sitl(out, "--airframe", "paper", "--lockstep", "--no-gcs", "--physics-rate", "1000",
                       "--truth-log", str(truth))  # fmt: skip
    try:
        fuzzer = Fuzzer(sitl.api_local_port, sitl.api_port, to_sitl, to_offboard)

        def say(text: str) -> None:
            print(f"flmpc: {text}", file=sys.stderr, flush=True)
            if text.startswith("vehicle:"):
                fuzzer.start.set()

        thread = threading.Thread(target=fuzzer.run, daemon=True)
        thread.start()
        wall0 = time.monotonic()
        with _bounded_missions(WALL_LIMIT_S):
            code, summary, process = run_offboard(
                load_mission(MISSION), f"udpin://127.0.0.1:{sitl.api_port}", out / "run",
                lockstep=True, duration_s=DURATION_S, say=say,
            )  # fmt: skip
        wall = time.monotonic() - wall0
        fuzzer.flight_over.set()
        fuzzer.start.set()  # (if the mission failed before it pinned the vehicle)
        thread.join(timeout=2.0 * DATAGRAMS / RATE_HZ + 10.0)
        assert not thread.is_alive(), "the fuzzer did not finish"
        alive = sitl.proc.poll() is None
    finally:
        sitl.stop()
    judged = truth_figures(truth, process)
    if judged is not None:
        summary = {**summary, **judged.as_json(), "telemetry_source": "truth"}
    return Flight(int(code), summary, sitl.counters(), alive, sitl.proc.returncode, fuzzer, wall)


def _fly(
    factory: pytest.TempPathFactory,
    name: str,
    to_sitl: tuple[bytes, ...],
    to_offboard: tuple[bytes, ...],
) -> Flight:
    flight = fly_fuzzed(factory.mktemp(name), to_sitl, to_offboard)
    print(flight.report(name), file=sys.stderr)
    return flight


@pytest.fixture(scope="module")
def clean_rmse_m(tmp_path_factory: pytest.TempPathFactory) -> float:
    code, summary = run_with_sitl(
        MISSION, tmp_path_factory.mktemp("clean"), duration_s=DURATION_S, land_at_end=False
    )
    assert code == 0, summary
    print(f"clean: rmse 3d {summary['rmse_m']['3d']:.5f} m", file=sys.stderr)
    return float(summary["rmse_m"]["3d"])


@pytest.fixture(scope="module")
def sitl_stranger(tmp_path_factory: pytest.TempPathFactory) -> Flight:
    return _fly(tmp_path_factory, "sitl-stranger", stranger_frames_for_sitl(), ())


@pytest.fixture(scope="module")
def both_fuzzed(tmp_path_factory: pytest.TempPathFactory) -> Flight:
    return _fly(tmp_path_factory, "both", malformed_for_sitl(), for_offboard())


def _assert_sitl_counted(flight: Flight, corpus: tuple[bytes, ...]) -> None:
    """The SITL's counters, by reason, against the corpus: exact without kernel drops;
    otherwise none over and the shortfall the drops."""
    fz, got = flight.fuzzer, Counter(flight.sitl_counters)
    assert fz.sent_sitl == len(corpus)
    assert fz.drops_sitl is not None, "the SITL's socket was gone before the drops were read"
    # drops follow the machine's load (a lockstep SITL descheduled for tens of ms while
    # 2,000 a second arrive: 12 % at a load of 12 on 2 cores); those the kernel counts
    # are taken off, and most of the corpus must still be counted
    assert fz.drops_sitl <= 0.25 * len(corpus), f"{fz.drops_sitl} datagrams lost in the kernel"
    expected = expected_sitl(corpus)
    # the offboard process sends one valid frame per datagram: datagram - message is ours;
    # the socket's drops take the fuzzer's and the offboard process's datagrams alike
    ours = got["datagram"] - got["message"]
    assert abs(ours - (len(corpus) - expected["message"])) <= fz.drops_sitl
    for reason in (*PARSE_REASONS, "not_for_us"):
        if fz.drops_sitl == 0:
            assert got[reason] == expected[reason], reason
        else:
            assert got[reason] <= expected[reason], reason
    for never in ("handler_error", "encode_error", "invalid_setpoint", "command_unsupported",
                  "param_refused", "param_unknown", "lockstep_future_stamp"):  # fmt: skip
        assert got[never] == 0, (never, flight.sitl_counters)


# ---------------------------------------------------------------------------------------
# The SITL under 10,000 malformed datagrams
# ---------------------------------------------------------------------------------------


def test_that_the_sitl_counts_10000_malformed_datagrams_by_reason(both_fuzzed: Flight) -> None:
    assert both_fuzzed.sitl_alive_at_end, "the SITL died"
    assert both_fuzzed.fuzzer.heard_from[both_fuzzed.fuzzer.sitl_port] == 0
    assert both_fuzzed.sitl_returncode == 0
    _assert_sitl_counted(both_fuzzed, malformed_for_sitl())
    assert both_fuzzed.fuzzer.sent_sitl_in_flight >= 0.9 * DATAGRAMS, "not during the flight"


# ---------------------------------------------------------------------------------------
# The SITL under a stranger's valid frames, none addressed to the vehicle
# ---------------------------------------------------------------------------------------


def test_that_the_sitl_counts_a_strangers_frames_and_keeps_running(sitl_stranger: Flight) -> None:
    assert sitl_stranger.sitl_alive_at_end, "the SITL died"
    assert sitl_stranger.sitl_returncode == 0
    expected = expected_sitl(stranger_frames_for_sitl())
    assert expected["message"] > 1000 and expected["unknown_message"] > 1000  # it is what it says
    _assert_sitl_counted(sitl_stranger, stranger_frames_for_sitl())


def test_that_the_helix_flies_as_clean_while_a_stranger_sends_frames_not_for_the_vehicle(
    sitl_stranger: Flight, clean_rmse_m: float
) -> None:
    sitl_port = sitl_stranger.fuzzer.sitl_port
    assert sitl_stranger.fuzzer.heard_from[sitl_port] == 0, (
        "the SITL sent its telemetry to the stranger"
    )
    assert sitl_stranger.code == 0, sitl_stranger.report("sitl-stranger")
    assert sitl_stranger.rmse_3d_m <= RMSE_FACTOR * clean_rmse_m


# ---------------------------------------------------------------------------------------
# Both processes, 10,000 malformed datagrams each
# ---------------------------------------------------------------------------------------


def test_that_both_processes_survive_10000_malformed_datagrams_each(both_fuzzed: Flight) -> None:
    assert both_fuzzed.sitl_alive_at_end, "the SITL died"
    # the offboard process returned (no exception) with its summary, having read the junk
    assert both_fuzzed.fuzzer.sent_offboard >= 0.9 * DATAGRAMS
    link = both_fuzzed.link
    assert link["bad_data"] + link["foreign_address"] > 0


def test_that_the_offboard_link_counts_every_strangers_datagram_as_foreign_and_flies_on(
    both_fuzzed: Flight, clean_rmse_m: float
) -> None:
    fz, link = both_fuzzed.fuzzer, both_fuzzed.link
    assert fz.finished_in_flight, "the flight ended before the fuzzer did"
    assert fz.drops_offboard is not None
    # the socket's drop count also takes in the vehicle's own datagrams lost in a burst,
    # so with drops the stranger's share is bounded, not known
    if fz.drops_offboard == 0:
        assert link["foreign_address"] == fz.sent_offboard
    else:
        assert fz.sent_offboard - fz.drops_offboard <= link["foreign_address"] <= fz.sent_offboard
        assert fz.drops_offboard <= 0.05 * fz.sent_offboard, (
            f"{fz.drops_offboard} lost in the kernel"
        )
    assert fz.heard_from[fz.offboard_port] == 0, "the offboard process sent to the stranger"
    for never in ("bad_data", "parser_error", "decode_error", "not_from_vehicle"):
        assert link[never] == 0, (never, link)
    assert both_fuzzed.code == 0, both_fuzzed.report("both")
    assert both_fuzzed.rmse_3d_m <= RMSE_FACTOR * clean_rmse_m


def test_that_the_stop_line_counters_are_read(tmp_path: Path) -> None:
    """The harness itself: SIGTERM gives the stop line, parsed into a dict."""
    sitl = launch_sitl(tmp_path, "--no-gcs", "--lockstep")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for datagram in (b"", b"\x01\x02", b"\xfd\x09"):
            sock.sendto(datagram, ("127.0.0.1", sitl.api_local_port))
        time.sleep(0.3)
    sitl.proc.send_signal(signal.SIGTERM)
    sitl.stop()
    assert sitl.counters() == {"datagram": 3, "bad_prefix": 1, "truncated": 1}
