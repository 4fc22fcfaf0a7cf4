"""Tracking figures of a run, in the paper's Table 2 format and as JSON-ready dicts."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

LABEL_WIDTH = 28  # the row labels' column: "paper, without disturbance" and a space

# The paper's Table 2 (helix, RMSE in m), for comparison in printed tables.
PAPER_TABLE2 = {
    "without disturbance": {"x": 0.028, "y": 0.016, "z": 1.453, "3d": 1.551},
    "with disturbance": {"x": 0.031, "y": 0.023, "z": 1.453, "3d": 1.561},
}


@dataclass(frozen=True)
class AxisRmse:
    """RMSE per axis and in 3D (m); NaN over no sample. JSON: ``{"x", "y", "z", "3d"}``."""

    x_m: float
    y_m: float
    z_m: float
    three_d_m: float

    def as_json(self) -> dict[str, float]:
        return {"x": self.x_m, "y": self.y_m, "z": self.z_m, "3d": self.three_d_m}


@dataclass(frozen=True)
class DisturbanceEstimateFigures:
    """The observer's estimate against the true disturbance (m/s^2)."""

    rms_after_10s_m_s2: float
    at_10s_m_s2: float
    relative_at_10s: float | None  # relative to the true disturbance; None in still air

    def as_json(self) -> dict[str, float | None]:
        return {
            "rms_after_10s_m_s2": self.rms_after_10s_m_s2,
            "at_10s_m_s2": self.at_10s_m_s2,
            "relative_at_10s": self.relative_at_10s,
        }


@dataclass(frozen=True)
class TrackingFigures:
    """Figures over the whole run and after the first 10 s (the reference's initial
    velocity makes part of any whole-run figure a start transient); NaN where the run has
    no sample (a flight shorter than 10 s: ``null`` in summary.json)."""

    rmse: AxisRmse
    rmse_after_10s: AxisRmse
    final_error_m: float
    max_error_m: float
    max_error_after_10s_m: float
    max_error_after_20s_m: float
    disturbance_estimate: DisturbanceEstimateFigures | None = None

    def as_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "rmse_m": self.rmse.as_json(),
            "rmse_after_10s_m": self.rmse_after_10s.as_json(),
            "final_error_m": self.final_error_m,
            "max_error_m": self.max_error_m,
            "max_error_after_10s_m": self.max_error_after_10s_m,
            "max_error_after_20s_m": self.max_error_after_20s_m,
        }
        if self.disturbance_estimate is not None:
            out["disturbance_estimate_error"] = self.disturbance_estimate.as_json()
        return out


def rmse_by_axis(error_m: Array) -> AxisRmse:
    """RMSE per axis and ``3d = sqrt(mean(|e|^2))`` (m), over rows of ``error_m`` (n, 3)."""
    if error_m.shape[0] == 0:
        return AxisRmse(math.nan, math.nan, math.nan, math.nan)
    x, y, z = (float(v) for v in np.sqrt(np.mean(error_m**2, axis=0)))
    return AxisRmse(x, y, z, float(np.sqrt(np.mean(np.sum(error_m**2, axis=1)))))


def _largest(values: Array) -> float:
    return float(values.max()) if values.size else math.nan


def tracking_figures(
    t_s: Array,
    pos_m: Array,
    ref_m: Array,
    d_hat: Array | None = None,
    d_true: Array | None = None,
) -> TrackingFigures:
    """The tracking figures of a flight's samples; with ``d_hat`` and ``d_true`` the
    disturbance estimate's too."""
    error = pos_m - ref_m
    norm = np.linalg.norm(error, axis=1)
    after_10 = t_s >= 10.0
    disturbance = None
    if d_hat is not None and d_true is not None:
        gap = np.linalg.norm(d_hat - d_true, axis=1)
        scale = np.linalg.norm(d_true, axis=1)
        i10 = min(int(np.searchsorted(t_s, 10.0)), gap.size - 1)
        disturbance = DisturbanceEstimateFigures(
            rms_after_10s_m_s2=float(np.sqrt(np.mean(gap[after_10] ** 2)))
            if after_10.any()
            else math.nan,
            at_10s_m_s2=float(gap[i10]),
            relative_at_10s=float(gap[i10] / scale[i10]) if scale[i10] > 1e-9 else None,
        )
    return TrackingFigures(
        rmse=rmse_by_axis(error),
        rmse_after_10s=rmse_by_axis(error[after_10]),
        final_error_m=float(norm[-1]) if norm.size else math.nan,
        max_error_m=_largest(norm),
        max_error_after_10s_m=_largest(norm[after_10]),
        max_error_after_20s_m=_largest(norm[t_s >= 20.0]),
        disturbance_estimate=disturbance,
    )


def _figure(value: float | None) -> str:
    """A figure of the table; one the flight does not have (null: shorter than 10 s) is '-'."""
    return "-" if value is None or not math.isfinite(value) else f"{value:.4f}"


def _metres(value: float | None) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.4f} m"


def format_table(summary: dict[str, Any], title: str = "") -> str:
    """RMSE table like the paper's Table 2, over the whole run and after 10 s."""
    lines = [title] if title else []
    lines.append(f"{'RMSE (m)':<{LABEL_WIDTH}}{'X':>9}{'Y':>9}{'Z':>9}{'3D':>9}")
    for label, key in (("whole run", "rmse_m"), ("after 10 s", "rmse_after_10s_m")):
        row = summary[key]
        cells = "".join(f"{_figure(row[axis]):>9}" for axis in ("x", "y", "z", "3d"))
        lines.append(f"{label:<{LABEL_WIDTH}}{cells}")
    # the paper's Table 2 is the helix's: beside another trajectory it would mislead
    paper_rows = (
        PAPER_TABLE2.items() if summary.get("trajectory", {}).get("kind") == "helix" else ()
    )
    for label, row in paper_rows:
        lines.append(
            f"{'paper, ' + label:<{LABEL_WIDTH}}{row['x']:>9.3f}{row['y']:>9.3f}{row['z']:>9.3f}{row['3d']:>9.3f}"
        )
    lines.append(
        f"final error {_metres(summary['final_error_m'])}, max {_metres(summary.get('max_error_m'))}, "
        f"max after 10 s {_metres(summary['max_error_after_10s_m'])}"
    )
    if "disturbance_estimate_error" in summary:
        dist = summary["disturbance_estimate_error"]
        relative = dist["relative_at_10s"]
        share = f" ({100 * relative:.1f} % of the wind)" if relative is not None else ""
        lines.append(
            f"disturbance estimate error: {dist['at_10s_m_s2']:.4f} m/s^2 at 10 s{share}, "
            f"rms after 10 s {dist['rms_after_10s_m_s2']:.4f} m/s^2"
        )
    return "\n".join(lines)
