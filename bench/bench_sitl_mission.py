"""A mission of take-off, five waypoints and RTL on the SITL vehicle: its path against
what PX4 flies (acceptance radius, cruise, climb and descent speeds: PX4's parameters)
and its wall time.

The mission is uploaded over loopback UDP with the mission protocol (pymavlink, the
upload's wall time printed) to an in-process SITL server, started with
MAV_CMD_MISSION_START, and stepped in lockstep ticks (``--period``) as fast as it runs:
a lockstep peer that answers at once. ``--vehicle-only`` flies the same mission with
``Vehicle.step`` and no wire (the vehicle's own cost). The waypoints take PX4's default
acceptance radius (``NAV_ACC_RAD``, 10 m) unless ``--acceptance`` gives param2.

    python bench/bench_sitl_mission.py [--runs 3] [--acceptance 0] [--period 0.01] [--vehicle-only]
"""

from __future__ import annotations

import argparse
import math
import socket
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as ml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mission.airframes import load_airframe  # noqa: E402
from sitl_plant import nav_commands  # noqa: E402
from sitl_plant.mavlink.config import SitlWireConfig  # noqa: E402
from sitl_plant.mavlink.missions import item_from_message  # noqa: E402
from sitl_plant.mavlink.server import SitlServer  # noqa: E402
from sitl_plant.mission_items import MissionType  # noqa: E402
from sitl_plant.modes import NavState  # noqa: E402
from sitl_plant.vehicle import Vehicle  # noqa: E402

WAYPOINTS = [(30.0, 0.0), (30.0, 30.0), (0.0, 30.0), (-20.0, 15.0), (10.0, -10.0)]
ALT_M = 10.0
REL = ml.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def mission_messages(vehicle: Vehicle, acceptance_m: float) -> list[Any]:
    def at(seq: int, command: int, north: float, east: float, alt: float, p2: float = 0.0) -> Any:
        lat, lon, _ = vehicle.lat_lon_alt((north, east, 0.0))
        return ml.MAVLink_mission_item_int_message(
            1, 1, seq, REL, command, 0, 1, 0.0, p2, 0.0, math.nan,
            round(lat * 1e7), round(lon * 1e7), alt, 0,
        )  # fmt: skip

    items = [at(0, ml.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, ALT_M)]
    for seq, (n, e) in enumerate(WAYPOINTS, start=1):
        items.append(at(seq, ml.MAV_CMD_NAV_WAYPOINT, n, e, ALT_M, acceptance_m))
    items.append(ml.MAVLink_mission_item_int_message(
        1, 1, len(items), ml.MAV_FRAME_MISSION, ml.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 1,
        0, 0, 0, 0, 0, 0, 0, 0,
    ))  # fmt: skip
    return items


@dataclass
class Flight:
    """What one flight measured (simulated time s, NED m)."""

    wall_s: float = 0.0
    cpu_s: float = 0.0  # this process's CPU time (the wall time counts the machine's load)
    upload_wall_s: float = 0.0
    sim_s: float = 0.0
    samples: list[tuple[float, tuple[float, ...], tuple[float, ...], int]] = field(
        default_factory=list
    )  # (t, pos, vel, nav_state)
    reached: dict[int, tuple[float, tuple[float, ...]]] = field(default_factory=dict)


def _record(v: Vehicle, flight: Flight, reached: list[int]) -> None:
    s = v.plant_state
    flight.samples.append((v.t_s, tuple(s.pos_ned_m), tuple(s.vel_ned_m_s), int(v.nav_state)))
    for seq in reached:
        flight.reached[seq] = (v.t_s, tuple(s.pos_ned_m))


def fly_on_wire(acceptance_m: float, period_s: float) -> Flight:
    flight = Flight()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        config = SitlWireConfig(
            api_port=sock.getsockname()[1], gcs_enabled=False, api_local_port=0,
            lockstep=True, lockstep_period_s=period_s,
        )  # fmt: skip
        vehicle = Vehicle(load_airframe("sih-quadx"))
        with SitlServer(vehicle, config) as server:
            mav, parser = ml.MAVLink(None, 255, 190), ml.MAVLink(None)
            addr = ("127.0.0.1", server.local_ports["api"])
            step_us = round(period_s * 1e6)

            def drain() -> list[Any]:
                sock.setblocking(False)
                out: list[Any] = []
                try:
                    while True:
                        out += parser.parse_buffer(sock.recv(65535)) or []
                except BlockingIOError:
                    return out

            def send(msg: Any) -> list[Any]:
                sock.sendto(msg.pack(mav), addr)
                server.poll(2.0)
                return drain()

            while vehicle.t_s < 3.0:
                server.tick(step_us)
                drain()
            items = mission_messages(vehicle, acceptance_m)
            started = time.perf_counter()
            answers = send(ml.MAVLink_mission_count_message(1, 1, len(items), 0))
            for it in items:
                assert any(m.get_type() == "MISSION_REQUEST_INT" for m in answers), answers
                answers = send(it)
            assert any(m.get_type() == "MISSION_ACK" and m.type == 0 for m in answers), answers
            flight.upload_wall_s = time.perf_counter() - started
            start = ml.MAVLink_command_long_message(1, 1, ml.MAV_CMD_MISSION_START, 0, *[0] * 7)
            assert any(m.get_type() == "COMMAND_ACK" and m.result == 0 for m in send(start))
            t0, started, cpu0 = vehicle.t_s, time.perf_counter(), time.process_time()
            while vehicle.status.armed:
                server.tick(step_us)
                seqs = [m.seq for m in drain() if m.get_type() == "MISSION_ITEM_REACHED"]
                _record(vehicle, flight, seqs)
            flight.wall_s = time.perf_counter() - started
            flight.cpu_s = time.process_time() - cpu0
            flight.sim_s = vehicle.t_s - t0
    return flight


def fly_alone(acceptance_m: float, period_s: float) -> Flight:
    flight = Flight()
    vehicle = Vehicle(load_airframe("sih-quadx"))
    vehicle.run_until(3.0)
    items = [item_from_message(m) for m in mission_messages(vehicle, acceptance_m)]
    vehicle.navigator.store.replace(MissionType.MISSION, items, 0)
    assert nav_commands.mission_start(vehicle, 0).accepted
    t0, started, cpu0 = vehicle.t_s, time.perf_counter(), time.process_time()
    while vehicle.status.armed:
        vehicle.step(period_s)
        _record(vehicle, flight, vehicle.navigator.pop_reached())
    flight.wall_s = time.perf_counter() - started
    flight.cpu_s = time.process_time() - cpu0
    flight.sim_s = vehicle.t_s - t0
    return flight


def report(flight: Flight, vehicle_params: Any, acceptance_m: float) -> list[str]:
    p = vehicle_params
    radius = acceptance_m if acceptance_m > 0 else p.get_float("NAV_ACC_RAD")
    lines = [f"simulated flight {flight.sim_s:.1f} s (MISSION_START to disarmed)"]
    lines.append("| waypoint | reached at (m from it) | PX4: within | closest pass (m) |")
    lines.append("|---|---|---|---|")
    for seq, (n, e) in enumerate(WAYPOINTS, start=1):
        _, pos = flight.reached[seq]
        at = math.hypot(pos[0] - n, pos[1] - e)
        closest = min(math.hypot(s[1][0] - n, s[1][1] - e) for s in flight.samples)
        lines.append(f"| {seq} ({n:+.0f}, {e:+.0f}) | {at:.2f} | {radius:g} m, "
                     f"alt {p.get_float('NAV_MC_ALT_RAD'):g} m | {closest:.2f} |")  # fmt: skip
    mission = [s for s in flight.samples if s[3] == NavState.AUTO_MISSION]
    rtl = [s for s in flight.samples if s[3] == NavState.AUTO_RTL]
    t_takeoff_done = flight.reached[0][0]
    climb = [-s[2][2] for s in mission if s[0] <= t_takeoff_done]
    legs = [s for s in mission if s[0] > t_takeoff_done]
    speeds = [math.hypot(s[2][0], s[2][1]) for s in legs]
    rtl_xy = [math.hypot(s[2][0], s[2][1]) for s in rtl]
    descent = [s[2][2] for s in rtl]
    alt_err = max(abs(-s[1][2] - ALT_M) for s in legs)
    lines += [
        f"climb: max {max(climb):.2f} m/s (PX4 MPC_TKO_SPEED {p.get_float('MPC_TKO_SPEED'):g})",
        f"legs: max horizontal speed {max(speeds):.2f} m/s, mean {statistics.fmean(speeds):.2f} "
        f"(PX4 MPC_XY_CRUISE {p.get_float('MPC_XY_CRUISE'):g}); altitude within {alt_err:.2f} m "
        f"of {ALT_M:g} m",
        f"RTL: max horizontal speed {max(rtl_xy):.2f} m/s; descent max {max(descent):.2f} m/s "
        f"(PX4 MPC_Z_V_AUTO_DN {p.get_float('MPC_Z_V_AUTO_DN'):g}, MPC_LAND_SPEED "
        f"{p.get_float('MPC_LAND_SPEED'):g}, MPC_LAND_CRWL {p.get_float('MPC_LAND_CRWL'):g})",
    ]
    end = flight.samples[-1][1]
    lines.append(f"landed {math.hypot(end[0], end[1]):.2f} m from home, disarmed")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--acceptance", type=float, default=0.0,
                        help="waypoints' param2 (m); 0: NAV_ACC_RAD")  # fmt: skip
    parser.add_argument("--period", type=float, default=0.01, help="lockstep tick (s)")
    parser.add_argument("--vehicle-only", action="store_true", help="also without the wire")
    args = parser.parse_args()
    params = Vehicle(load_airframe("sih-quadx")).params
    flights = [fly_on_wire(args.acceptance, args.period) for _ in range(args.runs)]
    print("\n".join(report(flights[0], params, args.acceptance)))
    wall = statistics.median(f.wall_s for f in flights)
    cpu = statistics.median(f.cpu_s for f in flights)
    print(f"wall time on the wire (lockstep ticks of {args.period:g} s, median of {args.runs}): "
          f"{wall:.2f} s (CPU {cpu:.2f} s), real-time factor {flights[0].sim_s / wall:.1f}; upload of "
          f"{len(WAYPOINTS) + 2} items {1000 * statistics.median(f.upload_wall_s for f in flights):.1f} ms")  # fmt: skip
    if args.vehicle_only:
        alone = [fly_alone(args.acceptance, args.period) for _ in range(args.runs)]
        wall_alone = statistics.median(f.wall_s for f in alone)
        cpu_alone = statistics.median(f.cpu_s for f in alone)
        print(f"wall time vehicle alone (median of {args.runs}): {wall_alone:.2f} s "
              f"(CPU {cpu_alone:.2f} s), "
              f"real-time factor {alone[0].sim_s / wall_alone:.1f}; wire / alone "
              f"{wall / wall_alone:.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
