"""Whether a change kept the vehicle's behaviour: the same lockstep flights, ``flmpc run``
on the bundled SITL, flown with a baseline checkout and with this tree, their truth logs
compared byte for byte. Lockstep flights are deterministic end to end, so any difference
is a change of behaviour (of the vehicle, the controller or the wire between them).

    python bench/compare_truth_logs.py --baseline REV [--duration S] [--flights a,b,...]

The baseline is a temporary ``git worktree`` of REV (removed at the end); each side's
flights run with ``PYTHONPATH`` set to its own tree, child processes included. Prints
one line per flight, identical or the first differing row and the largest difference
of a column, and exits 1 on any difference (2 when a flight fails to run).
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TRUTH_FILE = "truth.csv"

# name -> the arguments of `flmpc run` after `run`
FLIGHTS: dict[str, list[str]] = {
    "helix-attitude": ["helix", "--setpoint-mode", "attitude"],
    "helix-rates": ["helix", "--setpoint-mode", "rates"],
    "helix-torque": ["helix", "--setpoint-mode", "torque"],
    "no4": ["no4"],
    "figure-eight": ["figure-eight"],
    "helix-sih-noise": ["helix-sih", "--sensor-noise"],
}


class FlightFailed(Exception):
    pass


def fly(tree: Path, flight: str, out_dir: Path, duration_s: float | None) -> Path:
    """One ``flmpc run`` with ``tree``'s code; returns its truth log. No lockstep spin:
    two flights run at once, and spinning changes no decision, only the wall time."""
    cmd = [sys.executable, "-m", "mission.cli", "run", *FLIGHTS[flight], "--json",
           "--lockstep-spin", "0", "--out", str(out_dir)]  # fmt: skip
    if duration_s is not None:
        cmd += ["--duration", f"{duration_s:g}"]
    env = dict(os.environ, PYTHONPATH=str(tree))
    env.pop("FLMPC_SITL_SENSOR_NOISE", None)  # the flight's own options decide
    proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, check=False)
    truth = out_dir / TRUTH_FILE
    # Exit 6 (a flight that failed its tracking) still writes the log to compare
    if not truth.is_file():
        raise FlightFailed(f"{flight} ({tree}): exit {proc.returncode}, no {TRUTH_FILE}\n"
                           f"{proc.stderr[-2000:]}")  # fmt: skip
    return truth


def first_difference(a: Path, b: Path) -> str | None:
    """None if the files are equal byte for byte, else where they first differ: the
    1-based row (the header is row 1) and both rows."""
    data_a, data_b = a.read_bytes(), b.read_bytes()
    if data_a == data_b:
        return None
    rows_a, rows_b = data_a.splitlines(), data_b.splitlines()
    for i, (row_a, row_b) in enumerate(zip(rows_a, rows_b, strict=False), start=1):
        if row_a != row_b:
            return f"row {i}:\n    baseline {row_a.decode()}\n    current  {row_b.decode()}"
    if len(rows_a) != len(rows_b):
        return f"row counts {len(rows_a)} (baseline) and {len(rows_b)} (current)"
    return "same rows, different line endings"


def largest_difference(a: Path, b: Path) -> str:
    """How far two truth logs of the same rows are apart: the largest absolute
    difference of a numeric column, and that column's largest magnitude."""
    with a.open(newline="") as fa, b.open(newline="") as fb:
        rows_a, rows_b = list(csv.reader(fa)), list(csv.reader(fb))
    if len(rows_a) != len(rows_b) or rows_a[0] != rows_b[0]:
        return f"{len(rows_a)} and {len(rows_b)} rows"
    worst, column, scale = 0.0, "-", 0.0
    for j, name in enumerate(rows_a[0]):
        try:
            x = [float(r[j]) for r in rows_a[1:]]
            y = [float(r[j]) for r in rows_b[1:]]
        except (ValueError, IndexError):
            continue
        diff = max((abs(u - v) for u, v in zip(x, y, strict=True)), default=0.0)
        if diff > worst:
            worst, column, scale = diff, name, max(map(abs, x + y))
    return f"largest difference {worst:.3g} in {column} (of values up to {scale:.3g})"


def make_worktree(rev: str, path: Path) -> None:
    subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", "--quiet", str(path), rev],
                   check=True)  # fmt: skip


def remove_worktree(path: Path) -> None:
    subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(path)],
                   check=False)  # fmt: skip


def compare(baseline: Path, current: Path, flights: list[str], duration_s: float | None,
            work: Path, jobs: int) -> int:  # fmt: skip
    """Fly each flight on both trees; print a line per flight; the exit code."""

    def both(flight: str) -> tuple[str, str | None]:
        logs = [fly(tree, flight, work / side / flight, duration_s)
                for side, tree in (("baseline", baseline), ("current", current))]  # fmt: skip
        diff = first_difference(*logs)
        return flight, diff if diff is None else f"{diff}\n    {largest_difference(*logs)}"

    status = 0
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(both, f) for f in flights]
        for future in futures:
            try:
                flight, diff = future.result()
            except FlightFailed as exc:
                print(f"FAILED     {exc}", flush=True)
                status = 2
                continue
            if diff is None:
                print(f"identical  {flight}", flush=True)
            else:
                print(f"differs    {flight}: first difference at {diff}", flush=True)
                status = max(status, 1)
    return status


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", required=True, metavar="REV", help="a git revision")
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="fly S s of each mission (default: the whole mission)",
    )
    parser.add_argument(
        "--flights",
        default=",".join(FLIGHTS),
        help=f"comma-separated subset of {', '.join(FLIGHTS)}",
    )
    parser.add_argument("--jobs", type=int, default=2,
                        help="flights at once (each flight is two processes)")  # fmt: skip
    args = parser.parse_args()
    flights = args.flights.split(",")
    unknown = [f for f in flights if f not in FLIGHTS]
    if unknown:
        parser.error(f"unknown flights {', '.join(unknown)}; choose from {', '.join(FLIGHTS)}")
    if args.jobs < 1:
        parser.error("--jobs must be at least 1")
    with tempfile.TemporaryDirectory(prefix="compare-truth-") as tmp:
        work = Path(tmp)
        baseline = work / "baseline-tree"
        make_worktree(args.baseline, baseline)
        try:
            rev = subprocess.run(["git", "-C", str(baseline), "rev-parse", "--short", "HEAD"],
                                 capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
            duration = "whole missions" if args.duration is None else f"{args.duration:g} s"
            print(f"baseline {args.baseline} ({rev}) against {REPO}, {duration}", flush=True)
            return compare(baseline, REPO, flights, args.duration, work, args.jobs)
        finally:
            remove_worktree(baseline)


if __name__ == "__main__":
    sys.exit(main())
