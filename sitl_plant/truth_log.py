"""The vehicle's record of its TRUE state: a CSV file, one row per sample.

Written by the vehicle itself (not from telemetry), so a flight can be judged against
what really happened rather than against what the wire said. Format:

- a header row of column names (``TRUTH_LOG_COLUMNS`` with one ``rotorN_rad_s`` column
  per rotor), then one row per sample;
- floats as ``'%.9g'`` and integers as ``'%d'``: identical runs give byte-identical
  files;
- rows are buffered and flushed every ``flush_period_s`` of simulated time (1 s by
  default; the vehicle runs at most as fast as the simulation, so at least once a
  wall-clock second when it runs in real time or faster) and at ``close``: a killed
  process leaves a readable file whose last row may be cut, which ``read_truth_log``
  drops.

Columns: ``t_s``; position NED (m); velocity NED (m/s); attitude quaternion FRD -> NED;
body rates FRD (rad/s); wind acceleration NED (m/s^2); rotor speeds (rad/s); ``armed``
(0/1); ``nav_state`` (PX4 NAVIGATION_STATE_*), ``custom_main`` / ``custom_sub`` (PX4
custom mode); ``landed_state`` (MAV_LANDED_STATE). A vehicle with sensor noise adds its
estimate (what its loops and telemetry used, ``sitl_plant.ekf2``) at the end:
``est_pos_*_m``, ``est_vel_*_m_s`` (NED), ``est_q_w..est_q_z``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sitl_plant.floats import float_list

TRUTH_LOG_COLUMNS: tuple[str, ...] = (
    "t_s",
    "pos_n_m", "pos_e_m", "pos_d_m",
    "vel_n_m_s", "vel_e_m_s", "vel_d_m_s",
    "q_w", "q_x", "q_y", "q_z",
    "rate_x_rad_s", "rate_y_rad_s", "rate_z_rad_s",
    "wind_n_m_s2", "wind_e_m_s2", "wind_d_m_s2",
)  # fmt: skip
STATUS_COLUMNS: tuple[str, ...] = (
    "armed",
    "nav_state",
    "custom_main",
    "custom_sub",
    "landed_state",
)
ESTIMATE_COLUMNS: tuple[str, ...] = (
    "est_pos_n_m", "est_pos_e_m", "est_pos_d_m",
    "est_vel_n_m_s", "est_vel_e_m_s", "est_vel_d_m_s",
    "est_q_w", "est_q_x", "est_q_y", "est_q_z",
)  # fmt: skip

# Grouped views that read_truth_log adds: name -> its columns.
_GROUPS: dict[str, tuple[str, ...]] = {
    "pos_ned_m": ("pos_n_m", "pos_e_m", "pos_d_m"),
    "vel_ned_m_s": ("vel_n_m_s", "vel_e_m_s", "vel_d_m_s"),
    "q_wxyz": ("q_w", "q_x", "q_y", "q_z"),
    "rates_frd_rad_s": ("rate_x_rad_s", "rate_y_rad_s", "rate_z_rad_s"),
    "wind_accel_ned_m_s2": ("wind_n_m_s2", "wind_e_m_s2", "wind_d_m_s2"),
    "est_pos_ned_m": ("est_pos_n_m", "est_pos_e_m", "est_pos_d_m"),
    "est_vel_ned_m_s": ("est_vel_n_m_s", "est_vel_e_m_s", "est_vel_d_m_s"),
    "est_q_wxyz": ("est_q_w", "est_q_x", "est_q_y", "est_q_z"),
}


def truth_log_columns(rotor_count: int, estimate: bool = False) -> tuple[str, ...]:
    """All column names of a log of a vehicle with ``rotor_count`` rotors (and its
    estimate, ``estimate``)."""
    rotors = tuple(f"rotor{i}_rad_s" for i in range(rotor_count))
    extra = ESTIMATE_COLUMNS if estimate else ()
    return TRUTH_LOG_COLUMNS + rotors + STATUS_COLUMNS + extra


@dataclass(frozen=True)
class ArmedSpan:
    """The rows of one arming in the file: bytes ``[start_byte, end_byte)`` (the rows
    from the first armed one to the last; ``end_byte`` grows while the vehicle is
    armed) and the simulated times of its first and last rows (s)."""

    start_byte: int
    end_byte: int
    start_t_s: float
    end_t_s: float


def _fmt(value: float) -> str:
    # '%.9g' is exact enough for float32-level review and repr-stable across runs
    return f"{value:.9g}"


class TruthLogWriter:
    """Buffered CSV writer. ``write`` one sample at a time; ``close`` at the end (or use
    it as a context manager)."""

    def __init__(
        self,
        path: str | Path,
        rotor_count: int,
        flush_period_s: float = 1.0,
        estimate: bool = False,
    ) -> None:
        if rotor_count < 1:
            raise ValueError(f"rotor_count must be >= 1, got {rotor_count}")
        if not flush_period_s > 0.0:
            raise ValueError(f"flush_period_s must be > 0, got {flush_period_s!r}")
        self.path = Path(path)
        self.rotor_count = rotor_count
        self.flush_period_s = float(flush_period_s)
        self.estimate = bool(estimate)
        self.columns = truth_log_columns(rotor_count, self.estimate)
        self._file: TextIO | None = self.path.open("w", encoding="ascii", newline="\n")
        self._rows: list[str] = [",".join(self.columns)]
        self._last_flush_t_s = -math.inf
        self.header_bytes = len(self._rows[0]) + 1  # the header row and its newline
        self._size_bytes = self.header_bytes  # written and buffered
        self._spans: list[ArmedSpan] = []
        self._armed = False

    def write(
        self,
        t_s: float,
        pos_ned_m: ArrayLike,
        vel_ned_m_s: ArrayLike,
        q_wxyz: ArrayLike,
        rates_frd_rad_s: ArrayLike,
        wind_accel_ned_m_s2: ArrayLike,
        rotor_speeds_rad_s: ArrayLike,
        armed: bool,
        nav_state: int,
        custom_main: int,
        custom_sub: int,
        landed_state: int,
        estimate: tuple[ArrayLike, ArrayLike, ArrayLike, ArrayLike] | None = None,
    ) -> None:
        """Append one sample (SI units, NED/FRD; see the module docstring). ``estimate``
        ``(pos, vel, q_wxyz, ...)`` is required by a writer made with ``estimate=True``
        (its first three entries are written) and ignored otherwise."""
        if self._file is None:
            raise ValueError(f"truth log {self.path} is closed")
        floats = [float(t_s)]
        for group, size in (
            (pos_ned_m, 3),
            (vel_ned_m_s, 3),
            (q_wxyz, 4),
            (rates_frd_rad_s, 3),
            (wind_accel_ned_m_s2, 3),
            (rotor_speeds_rad_s, self.rotor_count),
        ):
            values = float_list(group)
            if len(values) != size:
                raise ValueError(f"expected {size} values, got {len(values)}")
            floats.extend(values)
        ints = (
            int(bool(armed)),
            int(nav_state),
            int(custom_main),
            int(custom_sub),
            int(landed_state),
        )
        fields = [*map(_fmt, floats), *(str(i) for i in ints)]
        if self.estimate:
            if estimate is None:
                raise ValueError("this truth log records the estimate: pass estimate=")
            est: list[float] = []
            for group, size in ((estimate[0], 3), (estimate[1], 3), (estimate[2], 4)):
                values = float_list(group)
                if len(values) != size:
                    raise ValueError(f"expected {size} estimate values, got {len(values)}")
                est.extend(values)
            fields.extend(map(_fmt, est))
        row = ",".join(fields)
        self._rows.append(row)
        self._track_arming(ints[0] == 1, float(t_s), len(row) + 1)
        if t_s - self._last_flush_t_s >= self.flush_period_s:
            self.flush()
            self._last_flush_t_s = t_s

    def _track_arming(self, armed: bool, t_s: float, row_bytes: int) -> None:
        if armed and not self._armed:
            self._spans.append(ArmedSpan(self._size_bytes, self._size_bytes, t_s, t_s))
        if armed:
            span = self._spans[-1]
            self._spans[-1] = ArmedSpan(
                span.start_byte, self._size_bytes + row_bytes, span.start_t_s, t_s
            )
        self._armed = armed
        self._size_bytes += row_bytes

    @property
    def armed_spans(self) -> tuple[ArmedSpan, ...]:
        """One span per arming so far, oldest first (the last one still growing while
        the vehicle is armed)."""
        return tuple(self._spans)

    @property
    def armed(self) -> bool:
        """Whether the last row was armed."""
        return self._armed

    def read_bytes(self, start_byte: int, end_byte: int) -> bytes:
        """Bytes ``[start_byte, end_byte)`` of the file, buffered rows included (they are
        flushed first). The header is bytes ``[0, header_bytes)``."""
        self.flush()
        with self.path.open("rb") as handle:
            handle.seek(start_byte)
            return handle.read(max(0, end_byte - start_byte))

    def flush(self) -> None:
        """Write the buffered rows to the file and flush it to the OS."""
        if self._file is None:
            return
        if self._rows:
            self._file.write("\n".join(self._rows) + "\n")
            self._rows = []
        self._file.flush()

    def close(self) -> None:
        if self._file is None:
            return
        self.flush()
        self._file.close()
        self._file = None

    @property
    def closed(self) -> bool:
        return self._file is None

    def __enter__(self) -> TruthLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_truth_log(path: str | Path) -> dict[str, NDArray[np.float64]]:
    """Columns of a truth log as float arrays (N,), plus grouped views:
    ``pos_ned_m``, ``vel_ned_m_s``, ``rates_frd_rad_s``, ``wind_accel_ned_m_s2`` (N, 3),
    ``q_wxyz`` (N, 4) and ``rotor_speeds_rad_s`` (N, n).

    A last row cut short by a killed writer (no newline, or too few fields) is dropped.
    Status columns (``armed``, ``nav_state``, ...) are returned as floats holding ints.
    """
    text = Path(path).read_text(encoding="ascii")
    lines = text.split("\n")
    if not lines or not lines[0]:
        raise ValueError(f"{path}: empty truth log")
    header = lines[0].split(",")
    complete = lines[1:-1] if not text.endswith("\n") else lines[1:]
    rows = []
    for i, line in enumerate(complete):
        if not line:
            continue
        fields = line.split(",")
        if len(fields) != len(header):
            if i == len(complete) - 1:
                break  # cut short: the writer was killed mid-row
            raise ValueError(f"{path}: row with {len(fields)} fields, header has {len(header)}")
        rows.append([float(f) for f in fields])
    data = np.array(rows, dtype=float).reshape(len(rows), len(header))
    out: dict[str, NDArray[np.float64]] = {name: data[:, i].copy() for i, name in enumerate(header)}
    for group, names in _GROUPS.items():
        if all(n in out for n in names):
            out[group] = np.column_stack([out[n] for n in names])
    rotor_names = sorted(
        (n for n in header if n.startswith("rotor") and n.endswith("_rad_s")),
        key=lambda n: int(n[len("rotor") : -len("_rad_s")]),
    )
    if rotor_names:
        out["rotor_speeds_rad_s"] = np.column_stack([out[n] for n in rotor_names])
    return out
