"""The flights of a truth log cut from the file itself, line by line: what the vehicle's
logs (one per arming) must hold byte for byte."""

from __future__ import annotations

from pathlib import Path


def truth_flights(path: Path) -> list[bytes]:
    """The truth log's header and the rows of each arming (``armed`` 1), one per arming."""
    lines = path.read_bytes().splitlines(keepends=True)
    armed_col = lines[0].decode().rstrip("\n").split(",").index("armed")
    flights: list[list[bytes]] = []
    was_armed = False
    for line in lines[1:]:
        armed = line.decode().split(",")[armed_col] == "1"
        if armed and not was_armed:
            flights.append([])
        if armed:
            flights[-1].append(line)
        was_armed = armed
    return [lines[0] + b"".join(rows) for rows in flights]
