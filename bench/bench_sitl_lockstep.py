"""Real-time factor of the SITL in lockstep with a peer that answers every tick at once.

Starts ``python -m mission.sitl_launch --lockstep`` (1 kHz physics by default) and plays
a minimal pymavlink peer: it decodes only ODOMETRY frames and answers each with a
SET_ATTITUDE_TARGET stamped with the odometry's time (docs/lockstep.md), arms at 2 s and
hovers in OFFBOARD, so the vehicle's whole control cascade runs. RTF = simulated
seconds / wall seconds from the first answer to the last tick; median and p10 (the
slowest tenth) over ``--runs`` runs.

``--quiet`` (also in ``--streams both``, the default) has the peer first turn off every
stream but ODOMETRY with SET_MESSAGE_INTERVAL -1, as flmpc's offboard process does on
``flmpc run`` (``link.quiet_unused_streams``): PX4's default api streams are ~450
messages a second the SITL encodes and sends.

``--vehicle-only`` times the same flight with ``Vehicle.step`` called directly (no
MAVLink, no second process): what the vehicle alone costs, the baseline of the ratios.

    python bench/bench_sitl_lockstep.py [--runs 5] [--duration 20] [--period 0.01] [--streams default|quiet|both]
"""

from __future__ import annotations

import argparse
import math
import os
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as ml

from sitl_plant.mavlink.config import API_RATES_HZ

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

ODOMETRY = ml.MAVLINK_MSG_ID_ODOMETRY
ARM_AT_S, OFFBOARD_AT_S = 2.1, 2.2


def _free_ports(count: int) -> list[int]:
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(count)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def _odometry_frames(mav: ml.MAVLink, data: bytes) -> list:
    """The ODOMETRY messages of a datagram (several MAVLink 2 frames per datagram, as PX4
    sends): walk the frame headers, decode only ODOMETRY (a minimal, fast peer)."""
    out, i, n = [], 0, len(data)
    while i + 12 <= n and data[i] == 0xFD:
        size = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
        if data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16) == ODOMETRY:
            out.append(mav.decode(bytearray(data[i : i + size])))
        i += size
    return out


def _hover_thrust(airframe: str) -> float:
    from mission.airframes import load_airframe

    return load_airframe(airframe).hover_thrust_normalized


def run_once(args: argparse.Namespace, quiet: bool) -> tuple[float, int, str]:
    """(real-time factor, ticks answered, the SITL's last stderr line)."""
    api, api_local, gcs, gcs_local = _free_ports(4)
    cmd = [
        sys.executable, "-m", "mission.sitl_launch", "--lockstep",
        "--lockstep-period", str(args.period), "--physics-rate", str(args.physics_rate),
        "--duration", str(args.duration), "--airframe", args.airframe,
        "--api-port", str(api), "--api-local-port", str(api_local),
        "--gcs-port", str(gcs), "--gcs-local-port", str(gcs_local),
    ]  # fmt: skip
    if args.control_rate:
        cmd += ["--control-rate", str(args.control_rate)]
    if args.spin:
        cmd += ["--lockstep-spin", str(args.spin)]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", api))
    sock.settimeout(10.0)
    mav = ml.MAVLink(None, srcSystem=245, srcComponent=190)
    hover = _hover_thrust(args.airframe)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen(cmd, cwd=REPO, stderr=subprocess.PIPE, text=True, env=env)
    ticks, t_first, t_last, last_ms = 0, None, 0.0, -1
    armed = offboard = False
    silenced = not quiet
    end_ms = round(args.duration * 1000)
    try:
        while last_ms < end_ms:
            try:
                data, addr = _receive(sock, args.spin)
            except TimeoutError:
                break
            for odo in _odometry_frames(mav, data):
                t_ms = odo.time_usec // 1000
                if t_ms <= last_ms:
                    continue  # a re-send while the SITL waited for us
                last_ms = t_ms
                if not silenced:
                    for msg_id in API_RATES_HZ:
                        if msg_id not in (ODOMETRY, ml.MAVLINK_MSG_ID_HEARTBEAT):
                            cmd_off = mav.command_long_encode(
                                1, 1, 511, 0, msg_id, -1, 0, 0, 0, 0, 0
                            )
                            sock.sendto(cmd_off.pack(mav), addr)
                    silenced = True
                if not armed and t_ms >= ARM_AT_S * 1000:
                    sock.sendto(
                        mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav), addr
                    )
                    armed = True
                if not offboard and t_ms >= OFFBOARD_AT_S * 1000:
                    sock.sendto(
                        mav.command_long_encode(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0).pack(mav), addr
                    )
                    offboard = True
                thrust = hover * (1.2 if t_ms < 4000 else 1.0)
                sp = mav.set_attitude_target_encode(
                    t_ms, 1, 1, 0b111, [1, 0, 0, 0], 0, 0, 0, thrust
                )
                sock.sendto(sp.pack(mav), addr)
                ticks += 1
                now = time.perf_counter()
                if t_first is None:
                    t_first, first_ms = now, t_ms
                t_last = now
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        sock.close()
    stderr = proc.stderr.read() if proc.stderr else ""
    if t_first is None or t_last <= t_first:
        raise RuntimeError(f"no lockstep ticks answered:\n{stderr}")
    rtf = (last_ms - first_ms) / 1000.0 / (t_last - t_first)
    return rtf, ticks, stderr.strip().splitlines()[-1] if stderr.strip() else ""


def _receive(sock: socket.socket, spin_s: float) -> tuple[bytes, Any]:
    """The next datagram; looked for without sleeping for ``spin_s`` first (as the
    SITL's ``--lockstep-spin`` and ``flmpc run``'s offboard side do)."""
    if spin_s > 0.0:
        end = time.perf_counter() + spin_s
        sock.setblocking(False)
        try:
            while time.perf_counter() < end:
                try:
                    return sock.recvfrom(65535)
                except BlockingIOError:
                    pass
        finally:
            sock.settimeout(10.0)
    return sock.recvfrom(65535)


def vehicle_only(args: argparse.Namespace) -> float:
    """RTF of the same flight with no wire: ``Vehicle.step`` in a loop."""
    from mission.airframes import load_airframe
    from mission.sitl_launch import choose_control_rate
    from sitl_plant.vehicle import Vehicle

    airframe = load_airframe(args.airframe)
    rate = choose_control_rate(args.physics_rate, args.period, args.control_rate or None)
    v = Vehicle(airframe, physics_rate_hz=args.physics_rate, control_rate_hz=rate)
    hover = airframe.hover_thrust_normalized
    n = round(args.duration / args.period)
    nan3 = (math.nan, math.nan, math.nan)
    start = time.perf_counter()
    for k in range(n):
        t = k * args.period
        if abs(t - ARM_AT_S) < args.period / 2:
            v.command_arm(True)
        if abs(t - OFFBOARD_AT_S) < args.period / 2:
            v.command_set_mode(1, 6, 0)
        v.set_attitude_target((1.0, 0.0, 0.0, 0.0), nan3, hover * (1.2 if t < 4.0 else 1.0))
        v.step(args.period)
    return args.duration / (time.perf_counter() - start)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run")
    p.add_argument("--period", type=float, default=0.01, help="lockstep period (s)")
    p.add_argument("--physics-rate", type=float, default=1000.0)
    p.add_argument("--control-rate", type=float, default=0.0, help="0: the launcher's choice")
    p.add_argument("--airframe", default="sih-quadx")
    p.add_argument("--vehicle-only", action="store_true", help="time Vehicle.step alone too")
    p.add_argument("--streams", choices=("default", "quiet", "both"), default="both")
    p.add_argument(
        "--spin",
        type=float,
        default=0.0,
        metavar="S",
        help="both sides look for the answer without sleeping this long first "
        "(the SITL's --lockstep-spin; default 0: both sleep at once)",
    )
    args = p.parse_args()

    medians = {}
    for quiet in {"default": [False], "quiet": [True], "both": [False, True]}[args.streams]:
        label = "quiet streams" if quiet else "default streams"
        rtfs = []
        for i in range(args.runs):
            rtf, ticks, last = run_once(args, quiet)
            rtfs.append(rtf)
            print(
                f"{label} run {i + 1}: RTF {rtf:6.2f}  ({ticks} ticks answered)  {last}", flush=True
            )
        rtfs.sort()
        p10 = rtfs[max(0, math.ceil(0.1 * len(rtfs)) - 1)]
        medians[label] = statistics.median(rtfs)
        print(
            f"lockstep RTF, {label}, over {len(rtfs)} runs of {args.duration:g} s (period "
            f"{args.period:g} s, physics {args.physics_rate:g} Hz): median {medians[label]:.2f}, p10 {p10:.2f}"
        )
    if args.vehicle_only:
        alone = vehicle_only(args)
        ratios = ", ".join(f"{label} {m / alone:.2f}" for label, m in medians.items())
        print(f"vehicle alone (no wire): RTF {alone:.2f}; lockstep / alone: {ratios}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
