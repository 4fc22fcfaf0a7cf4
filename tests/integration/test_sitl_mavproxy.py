"""Compatibility with an independent ground station: MAVProxy, driven through its console.

MAVProxy (ArduPilot's command-line GCS, ``pip install MAVProxy``) runs as its own process,
``python -m MAVProxy.mavproxy --master udpin:127.0.0.1:GCS_PORT``, against the SITL's ground
station link (PX4 SITL's 14550 role), and is typed at through its stdin exactly as a user
types at its ``MAV>`` prompt: its own command modules (link, param, arm, mode, cmdlong,
misc) build every message, and its console output is what the checks read. One flight,
in real time, serves every check (module fixture); each check reads what MAVProxy printed
AND, where the vehicle acts, the SITL's truth log.

Simulated-time marks: before each command the script asks MAVProxy ``status ATTITUDE`` and
reads ``time_boot_ms`` from the answer (MAVProxy's copy of the last ATTITUDE, 50 Hz on the
gcs link), so truth-log windows line up with the commands even on a loaded machine where
the SITL drops real-time backlog.

What MAVProxy does that is MAVProxy's own business, not the SITL's (it would do the same
to PX4): ``takeoff ALT`` puts ALT in param7, which PX4 reads as AMSL (ArduPilot: above
home), so we type home + 3 m; it sends param5/6 (lat/lon) 0, which the SITL ignores (PX4
takes (0, 0) as the horizontal target until PX4-Autopilot#28792; the SITL climbs
vertically, as PX4 after that fix); ``arm throttle`` prints "Arming checks disabled" (it
looks for ArduPilot's ARMING_CHECK); ``fence breach`` at connect (its geofence health bit
starts healthy, PX4 reports no geofence sensor).
"""

from __future__ import annotations

import contextlib
import math
import os
import queue
import re
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip(
    "MAVProxy", reason="needs MAVProxy: pip install --no-deps MAVProxy pyserial (as .ci/run does)"
)

from pymavlink import mavutil

from sitl_plant.truth_log import read_truth_log

from .conftest import SitlProcess, launch_sitl

pytestmark = [pytest.mark.integration, pytest.mark.compat]

MAVPROXY_VERSION = version("MAVProxy")
HOME_ALT_M = 489.4  # the SITL's default home, given explicitly below
TAKEOFF_AGL_M = 3.0
DISARM_LAND_S = 1.0  # COM_DISARM_LAND set through MAVProxy (default 2 s)
LOITER, TAKEOFF, LAND = (4, 3), (4, 2), (4, 6)  # PX4 (custom_main, custom_sub)
ON_GROUND = 1  # MAV_LANDED_STATE_ON_GROUND
PROMPT = re.compile(r"^(?:\S+> )+")  # MAVProxy's prompt ("LOITER> ") glued to its lines


@dataclass
class Line:
    wall_s: float  # since the fixture started
    text: str  # without MAVProxy's prompts


@dataclass
class Flight:
    """What one MAVProxy session against one SITL left behind."""

    lines: list[Line]
    marks: dict[str, tuple[int, float]]  # label -> (index into lines, simulated s)
    truth: dict[str, Any]
    sitl_param_count: int
    sitl_counters: dict[str, int]
    sitl_stderr: str
    wall_s: float
    mavproxy_exited: bool
    notes: list[str] = field(default_factory=list)

    def text(self, start: str | None = None, end: str | None = None) -> list[str]:
        """MAVProxy's lines from mark ``start`` (default: the beginning) to mark ``end``."""
        i = self.marks[start][0] if start else 0
        j = self.marks[end][0] if end else len(self.lines)
        return [line.text for line in self.lines[i:j]]

    def find(self, pattern: str, start: str | None = None, end: str | None = None) -> list[str]:
        return [t for t in self.text(start, end) if re.search(pattern, t)]

    def sim(self, label: str) -> float:
        return self.marks[label][1]

    def truth_window(self, start: str, end: str | None = None) -> np.ndarray:
        """Truth-log row mask between two marks (simulated time)."""
        t = self.truth["t_s"]
        hi = self.sim(end) if end else math.inf
        return (t >= self.sim(start)) & (t < hi)

    def modes(self, mask: np.ndarray) -> list[tuple[int, int]]:
        """The PX4 modes the truth log went through in ``mask``, in order, repeats merged."""
        main = self.truth["custom_main"][mask].astype(int)
        sub = self.truth["custom_sub"][mask].astype(int)
        out: list[tuple[int, int]] = []
        for mode in zip(main, sub, strict=True):
            if not out or out[-1] != mode:
                out.append((int(mode[0]), int(mode[1])))
        return out

    def transcript(self) -> str:
        return "\n".join(f"{line.wall_s:6.2f} | {line.text}" for line in self.lines)


class Console:
    """MAVProxy's stdin and stdout; every line it prints is kept with its wall time."""

    def __init__(self, proc: subprocess.Popen[str], t0: float) -> None:
        self.proc = proc
        self.t0 = t0
        self.lines: list[Line] = []
        self._new: queue.Queue[None] = queue.Queue()
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for raw in self.proc.stdout:
            text = PROMPT.sub("", raw.rstrip("\r\n")).strip()
            if text:
                with self._lock:
                    self.lines.append(Line(time.monotonic() - self.t0, text))
                self._new.put(None)

    def send(self, command: str) -> int:
        """Type ``command``; returns the index of the first line that can answer it."""
        with self._lock:
            index = len(self.lines)
            self.lines.append(Line(time.monotonic() - self.t0, f">>> {command}"))
        assert self.proc.stdin is not None
        try:
            self.proc.stdin.write(command + "\n")
            self.proc.stdin.flush()
        except OSError as exc:  # MAVProxy is gone: the waits that follow find nothing
            with self._lock:
                self.lines.append(Line(time.monotonic() - self.t0, f"!!! stdin: {exc!r}"))
        return index

    def expect(self, pattern: str, start: int, timeout_s: float) -> re.Match[str] | None:
        """The first line from ``start`` on matching ``pattern``, waiting ``timeout_s``
        (wall) at most; None if none came."""
        deadline = time.monotonic() + timeout_s
        regex = re.compile(pattern)
        checked = start
        while True:
            with self._lock:
                fresh = self.lines[checked:]
            for line in fresh:
                if not line.text.startswith(">>> ") and (m := regex.search(line.text)):
                    return m
            checked += len(fresh)
            left = deadline - time.monotonic()
            if left <= 0 or self.proc.poll() is not None:
                return None
            with contextlib.suppress(queue.Empty):
                self._new.get(timeout=min(left, 0.2))


def _start_sitl(out: Path, truth: Path) -> SitlProcess:
    """The SITL in real time on fresh ports, with a home whose altitude is known."""
    return launch_sitl(out, "--home", f"47.397743,8.545594,{HOME_ALT_M}", "--truth-log", str(truth))


def _sitl_param_count(api_port: int) -> int:
    """param_count as the running SITL answers it on its other (api) link."""
    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{api_port}", source_system=245, source_component=190, dialect="common"
    )
    try:
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            if conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5) is not None:
                break
        asked = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() - asked > 1.0:
                conn.mav.param_request_read_send(1, 1, b"MAV_SYS_ID", -1)
                asked = time.monotonic()
            msg = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
            if msg is not None:
                return int(msg.param_count)
        raise AssertionError("the SITL answered no PARAM_REQUEST_READ on its api link")
    finally:
        conn.close()


def _fly(out: Path) -> Flight:
    truth_path = out / "truth.csv"
    t0 = time.monotonic()
    sitl = _start_sitl(out, truth_path)
    notes: list[str] = []
    marks: dict[str, tuple[int, float]] = {}
    # MAVProxy as a user starts it: its default modules, its own MAVLink version detection
    # (no MAVLINK20 from our conftest), no ~/.mavinit.scr or state files of the machine
    env = {k: v for k, v in os.environ.items() if k not in ("MAVLINK20", "MAVLINK09", "DISPLAY")}
    env.update(PYTHONUNBUFFERED="1", HOME=str(out))
    args = [sys.executable, "-m", "MAVProxy.mavproxy", "--master",
            f"udpin:127.0.0.1:{sitl.gcs_port}", "--no-state"]  # fmt: skip
    pipe = subprocess.PIPE
    proc = subprocess.Popen(
        args,
        cwd=out,
        env=env,
        text=True,
        bufsize=1,
        stdin=pipe,
        stdout=pipe,
        stderr=subprocess.STDOUT,
    )
    console = Console(proc, t0)
    param_count = -1
    try:

        def expect(pattern: str, start: int, timeout_s: float) -> re.Match[str] | None:
            m = console.expect(pattern, start, timeout_s)
            if m is None:
                notes.append(f"no {pattern!r} within {timeout_s} s")
            return m

        def sim_now() -> tuple[int, float]:
            """(line index, simulated s) now, as MAVProxy last heard the vehicle's clock
            (its copy of ATTITUDE.time_boot_ms)."""
            start = console.send("status ATTITUDE")
            m = expect(r"ATTITUDE \{time_boot_ms : (\d+)", start, 5.0)
            return start, (int(m.group(1)) / 1000.0 if m else math.nan)

        def mark(label: str) -> float:
            marks[label] = sim_now()
            return marks[label][1]

        def sleep_sim(until_s: float, timeout_s: float) -> None:
            """Wait (wall ``timeout_s`` at most) for simulated time ``until_s``."""
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                sim_s = sim_now()[1]
                if sim_s >= until_s:
                    return
                time.sleep(min(0.5, max(0.05, until_s - sim_s)))

        expect(r"Detected vehicle 1:1", 0, 20.0)
        expect(r"^Mode ", 0, 10.0)
        expect(r"Received \d+ parameters", 0, 30.0)
        param_count = _sitl_param_count(sitl.api_port)
        mark("connected")
        start = console.send("mode")
        expect(r"Available modes:", start, 5.0)

        console.send(f"param set COM_DISARM_LAND {DISARM_LAND_S}")
        console.send("param set COM_OBL_RC_ACT 5")  # INT32: MAVProxy packs it bytewise for PX4
        console.send("param set MIS_TAKEOFF_ALT -3")  # out of range: refused, MAVProxy retries
        time.sleep(1.0)
        start = console.send("param fetch COM_DISARM_LAND")
        expect(r"^COM_DISARM_LAND = ", start, 5.0)
        start = console.send("param fetch COM_OBL_RC_ACT")
        expect(r"^COM_OBL_RC_ACT = ", start, 5.0)

        sleep_sim(3.0, 20.0)  # home and pre-arm checks: 2 s after boot
        mark("arm")
        start = console.send("arm throttle")
        expect(r"^ARMED", start, 10.0)

        mark("takeoff")
        start = console.send(f"takeoff {HOME_ALT_M + TAKEOFF_AGL_M:.1f}")
        expect(r"^Mode TAKEOFF", start, 10.0)
        expect(r"^Mode LOITER", start, 30.0)
        sleep_sim(sim_now()[1] + 3.0, 15.0)  # settle at the takeoff altitude
        start = console.send("status GLOBAL_POSITION_INT")
        expect(r"GLOBAL_POSITION_INT \{", start, 5.0)

        mark("mode_land")  # MAVProxy's own mode command
        start = console.send("mode land")
        console.expect(r"^Mode LAND", start, 4.0)

        mark("land")  # MAVProxy's `land`: MAV_CMD_DO_LAND_START (a mission landing)
        # PX4 answers CANCELLED (6: no mission landing); pymavlink 2.4's MAV_RESULT has no
        # name for 6, so MAVProxy prints no ACK line: tests/integration/test_sitl_gcs.py
        # checks the ACK itself
        console.send("land")
        time.sleep(1.5)

        # LAND through MAVProxy's generic COMMAND_LONG, with the numbers MAVProxy's own
        # PX4 mode table (pymavlink's px4_map) holds for LAND
        base, main, sub = mavutil.px4_map["LAND"]
        mark("set_mode_land")
        start = console.send(f"long DO_SET_MODE {base} {main} {sub}")
        expect(r"^Mode LAND", start, 10.0)
        expect(r"^DISARMED", start, 60.0)
        mark("end")
        time.sleep(0.5)
    finally:
        exited = False
        try:
            if proc.stdin is not None:
                proc.stdin.close()  # EOF: MAVProxy's input loop stops it
            proc.wait(timeout=15.0)
            exited = True
        except (subprocess.TimeoutExpired, OSError):
            proc.terminate()
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5.0)
        console._reader.join(timeout=5.0)
        stderr = sitl.stop()
    wall_s = time.monotonic() - t0
    flight = Flight(
        lines=list(console.lines),
        marks=marks,
        truth=read_truth_log(truth_path),
        sitl_param_count=param_count,
        sitl_counters=sitl.counters(),
        sitl_stderr=stderr,
        wall_s=wall_s,
        mavproxy_exited=exited,
        notes=notes,
    )
    (out / "mavproxy.txt").write_text(flight.transcript() + "\n")
    print(
        f"MAVProxy {MAVPROXY_VERSION}: {wall_s:.1f} s wall, transcript {out / 'mavproxy.txt'}; "
        f"waits that ran out: {notes}",
        file=sys.stderr,
    )
    return flight


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Flight]:
    yield _fly(tmp_path_factory.mktemp("mavproxy"))


def _int(pattern: str, text: str) -> int:
    """The integer ``pattern``'s group 1 finds in ``text`` (AssertionError if none)."""
    m = re.search(pattern, text)
    assert m is not None, f"{pattern!r} not in {text!r}"
    return int(m.group(1))


def _ctx(flight: Flight) -> str:
    """Failure context: the waits that ran out and MAVProxy's whole transcript."""
    return f"\nwaits that ran out: {flight.notes}\n{flight.transcript()}"


def test_mavproxy_detects_a_px4_and_decodes_its_flight_mode(flight: Flight) -> None:
    assert flight.find(r"^Detected vehicle 1:1 on link 0"), _ctx(flight)
    assert flight.find(r"^online system 1$"), _ctx(flight)
    # the mode announced at connect, before any command: custom_mode 0x3040000 decoded
    # through PX4's main/sub fields (ArduPilot's table would print "Mode(50593792)")
    first_mode = flight.find(r"^Mode ", end="connected")
    assert first_mode[:1] == ["Mode LOITER"], _ctx(flight)
    assert not flight.find(r"Mode\(|UNKNOWN"), _ctx(flight)
    # MAVProxy chose pymavlink's PX4 mode table (autopilot 12), not ArduCopter's
    (available,) = flight.find(r"^Available modes:")
    names = {n.strip() for n in available.split(":", 1)[1].split(",")}
    assert names == set(mavutil.px4_map), available
    assert {"STABILIZE", "ALT_HOLD", "GUIDED"}.isdisjoint(names)
    # the truth: the vehicle booted in AUTO.LOITER and stayed there until the commands
    assert flight.modes(flight.truth["t_s"] < flight.sim("arm")) == [LOITER]


def test_parameter_download_completes_with_the_sitl_param_count(flight: Flight) -> None:
    received = flight.find(r"^Received \d+ parameters")
    assert len(received) == 1, _ctx(flight)
    count = _int(r"Received (\d+)", received[0])
    assert flight.sitl_param_count > 50
    assert count == flight.sitl_param_count, received
    # MAVProxy asked for the list itself (MAVLink FTP is NAKed: no "(ftp)" download)
    assert "(ftp)" not in received[0]


def test_param_set_is_read_back_and_the_vehicle_uses_it(flight: Flight) -> None:
    # fetched back from the vehicle (PARAM_REQUEST_READ), as MAVProxy prints a fetch
    assert flight.find(rf"^COM_DISARM_LAND = {DISARM_LAND_S:.7f}$"), _ctx(flight)
    # an INT32 both ways bytewise: MAVProxy decodes PX4's raw int32 bytes (5, not 7e-45)
    assert flight.find(r"^COM_OBL_RC_ACT = 5$"), _ctx(flight)
    assert not flight.find(r"^Failed to set (COM_DISARM_LAND|COM_OBL_RC_ACT)"), _ctx(flight)
    # a refused value: the vehicle answers the unchanged value and MAVProxy gives up
    refused = r"^Failed to set MIS_TAKEOFF_ALT to -3 \(invalid returned value 2\.5\)$"
    assert flight.find(refused), _ctx(flight)
    # the truth: the vehicle disarmed COM_DISARM_LAND (1 s, default 2 s) after it landed
    t = flight.truth["t_s"]
    landed = (flight.truth["landed_state"] == ON_GROUND) & (t > flight.sim("set_mode_land"))
    disarmed = (flight.truth["armed"] == 0) & (t > flight.sim("set_mode_land"))
    assert landed.any() and disarmed.any(), _ctx(flight)
    delay = t[disarmed][0] - t[landed][0]
    assert delay == pytest.approx(DISARM_LAND_S, abs=0.15)


def test_arm_throttle_arms(flight: Flight) -> None:
    lines = flight.text("arm", "takeoff")
    assert "AP: Armed by external command" in lines, _ctx(flight)
    assert "Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED" in lines, _ctx(flight)
    assert "ARMED" in lines, _ctx(flight)
    # the truth: disarmed until the command, armed from it on (within 0.5 s)
    t, armed = flight.truth["t_s"], flight.truth["armed"]
    assert not armed[t < flight.sim("arm")].any()
    first = t[(armed == 1) & (t >= flight.sim("arm"))]
    assert first.size and first[0] - flight.sim("arm") < 0.5, _ctx(flight)


def test_takeoff_climbs_to_the_amsl_altitude_and_holds(flight: Flight) -> None:
    lines = flight.text("takeoff", "mode_land")
    assert f"Taking off to {HOME_ALT_M + TAKEOFF_AGL_M:.1f} meters" in lines, _ctx(flight)
    assert "Got COMMAND_ACK: NAV_TAKEOFF: ACCEPTED" in lines, _ctx(flight)
    modes = [t for t in lines if t.startswith("Mode ")]
    assert modes == ["Mode TAKEOFF", "Mode LOITER"], _ctx(flight)
    # MAVProxy's own copy of GLOBAL_POSITION_INT once the vehicle holds
    (pos,) = [t for t in lines if "GLOBAL_POSITION_INT {" in t]
    relative_alt_m = _int(r"relative_alt : (-?\d+)", pos) / 1000.0
    assert relative_alt_m == pytest.approx(TAKEOFF_AGL_M, abs=0.3), pos
    # the truth: TAKEOFF then LOITER, a vertical climb to home + 3 m (MAVProxy's lat/lon 0
    # is not taken as a target), holding there
    window = flight.truth_window("takeoff", "mode_land")
    modes_flown = flight.modes(window)
    assert modes_flown in ([LOITER, TAKEOFF, LOITER], [TAKEOFF, LOITER]), modes_flown
    height = -flight.truth["pos_d_m"][window]
    assert height.max() == pytest.approx(TAKEOFF_AGL_M, abs=0.25)
    assert height[-1] == pytest.approx(TAKEOFF_AGL_M, abs=0.15)
    north = flight.truth["pos_n_m"][window]
    east = flight.truth["pos_e_m"][window]
    assert np.hypot(north - north[0], east - east[0]).max() < 0.3


@pytest.mark.xfail(
    strict=True,
    raises=AssertionError,
    reason=(
        "MAVProxy bug, not the SITL's: MAVProxy's `mode NAME` (mavproxy_mode.cmd_mode) hands "
        "pymavlink's px4_map entry, a (base_mode, custom_main, custom_sub) tuple, to "
        "mavfile.set_mode() as if it were a mode number; set_mode_px4 puts the tuple in "
        "COMMAND_LONG param1 and struct.pack raises 'required argument is not a float' in "
        "MAVProxy, so nothing is sent (the same with a real PX4). Seen in MAVProxy 1.8.75 with "
        "pymavlink 2.4.50; an XPASS means a fixed MAVProxy: drop the `long DO_SET_MODE` "
        "workaround below"
    ),
)
def test_mavproxy_mode_command_switches_the_px4_mode(flight: Flight) -> None:
    lines = flight.text("mode_land", "land")
    assert not [t for t in lines if t.startswith("ERROR in command")], lines
    assert flight.find(r"^Mode LAND", "mode_land", "land")
    assert LAND in flight.modes(flight.truth_window("mode_land", "land"))


def test_land_without_a_mission_landing_does_not_land(flight: Flight) -> None:
    """MAVProxy's `land` is MAV_CMD_DO_LAND_START: "land by the mission's landing sequence".
    With no mission PX4 stays where it is; so does the SITL."""
    assert not flight.find(r"^Mode ", "land", "set_mode_land")
    window = flight.truth_window("land", "set_mode_land")
    assert flight.modes(window) == [LOITER]
    assert (-flight.truth["pos_d_m"][window]).min() > TAKEOFF_AGL_M - 0.2


def test_land_mode_lands_and_the_vehicle_disarms_by_itself(flight: Flight) -> None:
    lines = flight.text("set_mode_land", "end")
    # PX4 answers DO_SET_MODE twice (ACCEPTED, then the commander's result)
    acks = [t for t in lines if t.startswith("Got COMMAND_ACK: DO_SET_MODE")]
    assert acks == ["Got COMMAND_ACK: DO_SET_MODE: ACCEPTED"] * 2, _ctx(flight)
    modes = [t for t in lines if t.startswith("Mode ")]
    assert modes == ["Mode LAND"], _ctx(flight)
    for text in ("AP: Landing at current position", "AP: Landing detected"):
        assert text in lines, _ctx(flight)
    assert "AP: Disarmed by landing" in lines, _ctx(flight)
    assert lines.index("AP: Landing detected") < lines.index("DISARMED"), _ctx(flight)
    # the truth: AUTO.LAND from the command on, down to the ground, disarmed by itself
    window = flight.truth_window("set_mode_land")
    assert flight.modes(window)[:2] in ([LOITER, LAND], [LAND]), flight.modes(window)
    t = flight.truth["t_s"][window]
    land_t = t[flight.truth["custom_sub"][window] == LAND[1]]
    assert land_t.size and land_t[0] - flight.sim("set_mode_land") < 0.5
    height = -flight.truth["pos_d_m"][window]
    armed = flight.truth["armed"][window]
    assert height[-1] < 0.05 and armed[-1] == 0
    assert height[armed == 1].min() < 0.1  # it was still armed on the ground


def test_nothing_mavproxy_sent_broke_the_sitl(flight: Flight) -> None:
    assert flight.mavproxy_exited, "MAVProxy did not exit at the end of its input"
    for counter in ("handler_error", "encode_error", "parser_error"):
        assert flight.sitl_counters.get(counter, 0) == 0, flight.sitl_counters
    assert not flight.notes, _ctx(flight)
    # the link never looked down to MAVProxy (heartbeats kept coming)
    assert not flight.find(r"^no link$|^link .* down$|^heartbeat OK$"), _ctx(flight)
