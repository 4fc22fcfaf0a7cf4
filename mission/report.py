"""The figures of a run (``flmpc report RUN_DIR``, the plot extra): what a control
engineer reads, and the paper's.

- ``tracking_error.png``: |position - reference| per axis and its norm against time, log
  scale;
- ``attitude.png``: roll, pitch, yaw of the attitude setpoint against the vehicle's
  (the setpoint sent in attitude mode; in ``flmpc sim``, with no autopilot between, the
  attitude the reference asks for, by flatness);
- ``thrust_torque.png``: the law's thrust and torques against the airframe's bounds;
- ``disturbance.png``: the observer's estimate against the true wind (the simulation's,
  or the SITL's truth log for ``flmpc run``);
- ``timing.png``: the MPC solve time and, offboard, each step's latency against the
  control period, with the deadline misses;
- the paper's (Figs. 2-11): ``position.png`` (each axis against the reference) and
  ``path3d.png`` (the path in 3-D), with ``--against RUN_DIR`` another run's path
  overlaid (the paper's with / without the disturbance observer, No.1 and No.2).

Run directories of ``flmpc sim --out``, ``flmpc run`` and ``flmpc offboard`` hold
different columns; a figure whose columns are missing is not drawn and the report says
so (``notes``). Everything is in the controller's frames: z-up world (ENU), FLU body.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
PLOT_HINT = "pip install -e '.[plot]'"
TRUTH_FILE = "truth.csv"
AXES = "xyz"


@dataclass(frozen=True)
class Bounds:
    """The airframe's actuator range as the controller knows it (N, N m, body FLU), and
    the roll / pitch torque the MPC's plan may use (``torque_fraction_for_snap`` of it;
    None when the run's mission file is not found)."""

    thrust_min_n: float
    thrust_max_n: float
    torque_max_n_m: tuple[float, float, float]
    plan_torque_max_n_m: tuple[float, float] | None


@dataclass(frozen=True)
class Run:
    """A run directory's contents: ``series`` (columns by name, z-up world), ``summary``,
    the true wind (N, 3) m/s^2 ENU on the series' times (None if unknown) and the bounds
    (None if the airframe is unknown)."""

    name: str
    series: dict[str, Array]
    summary: dict[str, Any]
    true_wind_m_s2: Array | None
    bounds: Bounds | None


class PlotExtraMissing(RuntimeError):
    """matplotlib is not installed: ``PLOT_HINT`` says how to get it."""


def import_pyplot() -> Any:
    """matplotlib's pyplot on the Agg backend (files only, no display)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise PlotExtraMissing(f"figures need matplotlib: {PLOT_HINT}") from exc
    return plt


def read_run_dir(run_dir: Path) -> tuple[Run, list[str]]:
    """The ``Run`` in ``run_dir`` and a note for each of its files missing or unreadable
    (a run killed early may lack its series or its summary); ValueError when it has
    neither."""
    from mission.runs import read_series, read_summary

    notes: list[str] = []
    series: dict[str, Array] = {}
    summary: dict[str, Any] = {}
    try:
        series = read_series(run_dir)
    except ValueError as exc:
        notes.append(f"no time series: {exc}")
    try:
        summary = read_summary(run_dir)
    except ValueError as exc:
        notes.append(f"no summary: {exc}")
    if not series and not summary:
        raise ValueError(f"{run_dir}: neither a time series nor a summary: not a run directory")
    return load_run(run_dir, series, summary), notes


def load_run(run_dir: Path, series: dict[str, Array], summary: dict[str, Any]) -> Run:
    """A ``Run`` of a run directory's series and summary, with the true wind (the series'
    own, else the truth log's) and the bounds of the summary's airframe."""
    name = str(summary.get("mission", run_dir.name))
    if summary.get("observer") is False:
        name += " (no observer)"
    return Run(name, series, summary, _true_wind(run_dir, series, summary), _bounds(summary))


def _true_wind(run_dir: Path, series: dict[str, Array], summary: dict[str, Any]) -> Array | None:
    if "wind_m_s2" in series:
        return series["wind_m_s2"]
    truth_path = run_dir / TRUTH_FILE
    t0 = (summary.get("timing") or {}).get("offboard_t0_s")
    if not truth_path.exists() or t0 is None or "t_s" not in series:
        return None
    from sitl_plant.truth_log import read_truth_log

    truth = read_truth_log(truth_path)
    return truth_at_steps(truth, float(t0), series["t_s"], "wind_accel_ned_m_s2")


def truth_at_steps(truth: dict[str, Array], t0_s: float, step_t_s: Array, column: str) -> Array:
    """The truth log's NED vector ``column`` in ENU (n, 3), interpolated to the steps'
    times ``step_t_s`` (flight time: s since the first step's sample at vehicle time
    ``t0_s``)."""
    from offboard import frames

    enu = frames.ned_to_enu(truth[column].T).T  # each of x, y, z a row
    t = truth["t_s"] - t0_s
    return np.column_stack([np.interp(step_t_s, t, enu[:, axis]) for axis in range(3)])


def _bounds(summary: dict[str, Any]) -> Bounds | None:
    airframe = summary.get("airframe")
    if not isinstance(airframe, str):
        return None
    from mission.airframes import controller_model, load_airframe

    try:
        model = controller_model(load_airframe(airframe))
    except (OSError, ValueError):
        return None
    tau = model.torque_max_n_m
    return Bounds(model.thrust_min_n, model.thrust_max_n, tau, _plan_torque(summary, tau))


def _plan_torque(
    summary: dict[str, Any], torque_max_n_m: tuple[float, float, float]
) -> tuple[float, float] | None:
    from mission.config import load_mission

    try:
        fraction = load_mission(str(summary.get("mission"))).controller.mpc.torque_fraction_for_snap
    except (OSError, ValueError):
        return None
    return fraction * torque_max_n_m[0], fraction * torque_max_n_m[1]


TABLE_KEYS = ("rmse_m", "rmse_after_10s_m", "final_error_m", "max_error_after_10s_m")


def table_summary(run: Run) -> tuple[dict[str, Any] | None, str | None]:
    """The summary the tracking table prints and a note when it is not the run's own: a
    run stopped early wrote only part of its summary, whose figures are then computed
    from the time series. None: no figures to print at all."""
    gone = [key for key in TABLE_KEYS if key not in run.summary]
    if not gone:
        return run.summary, None
    if missing(run.series, "t_s", "pos_m", "ref_pos_m"):
        return None, "no tracking table: the summary lacks " + ", ".join(gone)
    from mission.metrics import tracking_figures

    s = run.series
    computed = {**run.summary, **tracking_figures(s["t_s"], s["pos_m"], s["ref_pos_m"]).as_json()}
    return computed, "the summary lacks " + ", ".join(gone) + ": the table is the time series'"


def missing(series: dict[str, Array], *names: str) -> list[str]:
    """The columns among ``names`` the series lacks or holds only NaN in."""
    return [n for n in names if n not in series or not np.isfinite(series[n]).any()]


def draw_report(
    run_dir: Path, run: Run, against: Run | None = None, files: Sequence[str] | None = None
) -> tuple[list[Path], list[str]]:
    """The figures ``files`` (default: all, ``FIGURES``) that ``run`` has the columns
    for, as PNG in ``run_dir``; returns the files written and one note per figure not
    drawn (what it lacked). Raises ``PlotExtraMissing`` without matplotlib."""
    plt = import_pyplot()
    written: list[Path] = []
    notes: list[str] = []
    for figure in FIGURES:
        if files is not None and figure.file not in files:
            continue
        gone = missing(run.series, *figure.needs)
        if gone:
            lack = "no " + ", ".join(gone) + " in the time series" + figure.when_missing
            notes.append(f"{figure.file}: not drawn: {lack}")
        else:
            written.append(save(plt, figure.draw(plt, run, against), run_dir / figure.file))
    return written, notes


def save(plt: Any, fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def tracking_error(plt: Any, run: Run, against: Run | None = None) -> Any:
    s = run.series
    err = np.abs(s["pos_m"] - s["ref_pos_m"])
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i, label in enumerate(AXES):
        ax.semilogy(s["t_s"], _positive(err[:, i]), label=f"|e_{label}|", lw=0.8)
    ax.semilogy(s["t_s"], _positive(np.linalg.norm(err, axis=1)), "k", label="|e|", lw=1.2)
    if against is not None and not missing(against.series, "t_s", "pos_m", "ref_pos_m"):
        o = against.series
        other = np.linalg.norm(o["pos_m"] - o["ref_pos_m"], axis=1)
        ax.semilogy(o["t_s"], _positive(other), color="grey", ls="--", label=f"|e|, {against.name}")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("tracking error (m)")
    ax.set_title(f"{run.name}: tracking error per axis")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper right", ncol=3)
    return fig


def _positive(values: Array) -> Array:
    """``values`` with zeros as NaN: a log axis has no zero (an error below the CSV's nine
    digits reads as 0), and a gap says so where a floor would draw a false level."""
    return np.where(values > 0.0, values, np.nan)


def attitude(plt: Any, run: Run, against: Run | None = None) -> Any:
    s = run.series
    # offboard: the setpoint sent; in process: the reference's attitude (no autopilot)
    target = next((n for n in ("att_sp_euler_rad", "att_ref_euler_rad") if not missing(s, n)), None)
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
    for i, label in enumerate(("roll", "pitch", "yaw")):
        ax = axes[i]
        ax.plot(s["t_s"], np.degrees(_unwrap(s["euler_rad"][:, i])), label="vehicle", lw=1.6)
        if target is not None:  # on top, thin and dashed: where the two agree both show
            name = "setpoint" if target == "att_sp_euler_rad" else "reference"
            ax.plot(s["t_s"], np.degrees(_unwrap(s[target][:, i])), "k--", label=name, lw=0.9)
        ax.set_ylabel(f"{label} (deg)")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[-1].set_xlabel("t (s)")
    note = {
        "att_sp_euler_rad": " setpoint against the vehicle's",
        "att_ref_euler_rad": " the reference asks for (flatness) against the vehicle's",
        None: " (no attitude setpoint in this run)",
    }[target]
    axes[0].set_title(f"{run.name}: attitude{note}")
    return fig


def _unwrap(angle_rad: Array) -> Array:
    """NaN-safe unwrap: a yaw through +-180 deg is drawn as one line."""
    out = np.array(angle_rad, dtype=float)
    finite = np.isfinite(out)
    out[finite] = np.unwrap(out[finite])
    return out


def thrust_torque(plt: Any, run: Run, against: Run | None = None) -> Any:
    s = run.series
    t, b = s["t_s"], run.bounds
    fig, axes = plt.subplots(4, 1, sharex=True, figsize=(8, 8))
    axes[0].plot(t, s["thrust_n"], lw=1.0, label="thrust")
    if b is not None:
        for value in (b.thrust_min_n, b.thrust_max_n):
            axes[0].axhline(value, color="r", ls=":", lw=1.0)
    axes[0].set_ylabel("U1 (N)")
    for i, label in enumerate(AXES):
        ax = axes[i + 1]
        ax.plot(t, s["torque_n_m"][:, i], lw=1.0)
        if b is not None:
            for sign in (-1.0, 1.0):
                ax.axhline(sign * b.torque_max_n_m[i], color="r", ls=":", lw=1.0)
        if b is not None and b.plan_torque_max_n_m is not None and i < 2:
            for sign in (-1.0, 1.0):  # what the plan may use: where its torque tops out
                ax.axhline(sign * b.plan_torque_max_n_m[i], color="orange", ls="--", lw=0.8)
        ax.set_ylabel(f"tau_{label} (N m)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    bounds = "airframe unknown: no bounds"
    if b is not None:
        bounds = "rotors' bounds dotted"
        bounds += "" if b.plan_torque_max_n_m is None else ", the MPC plan's dashed"
    axes[0].set_title(f"{run.name}: thrust and torques ({bounds})")
    return fig


def disturbance(plt: Any, run: Run, against: Run | None = None) -> Any:
    s = run.series
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
    for i, label in enumerate(AXES):
        axes[i].plot(s["t_s"], s["d_hat_m_s2"][:, i], label="estimate", lw=1.6)
        if run.true_wind_m_s2 is not None:
            axes[i].plot(s["t_s"], run.true_wind_m_s2[:, i], "k--", label="true", lw=0.9)
        axes[i].set_ylabel(f"d_{label} (m/s^2)")
        axes[i].grid(True, alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[-1].set_xlabel("t (s)")
    note = "" if run.true_wind_m_s2 is not None else " (true wind unknown)"
    axes[0].set_title(f"{run.name}: disturbance estimate{note}")
    return fig


def timing(plt: Any, run: Run, against: Run | None = None) -> Any:
    s = run.series
    t = s["t_s"]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.semilogy(t, np.maximum(s["solve_time_s"] * 1e3, 1e-3), lw=0.8, label="MPC solve")
    if not missing(s, "latency_s"):
        ax.semilogy(t, np.maximum(s["latency_s"] * 1e3, 1e-3), lw=0.8, label="step latency")
    rate = run.summary.get("control_rate_hz")
    if isinstance(rate, int | float) and rate > 0:
        ax.axhline(1e3 / rate, color="r", ls=":", lw=1.0, label="control period")
    times = run.summary.get("timing") or {}
    # in lockstep the vehicle waits for each step: a latency over the period misses nothing
    for k, (t_miss, _periods) in enumerate(times.get("deadline_miss_events") or []):
        ax.axvline(t_miss, color="m", alpha=0.5, lw=0.8, label="deadline miss" if k == 0 else None)
    mode = f" ({times['mode']})" if "mode" in times else ""
    misses = times.get("deadline_misses")
    count = "" if misses is None else f", {misses} deadline misses"
    ax.set_title(f"{run.name}: timing{mode}{count}")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("time (ms)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper right")
    return fig


def position(plt: Any, run: Run, against: Run | None = None) -> Any:
    s = run.series
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
    for i, label in enumerate(AXES):
        axes[i].plot(s["t_s"], s["pos_m"][:, i], label=run.name, lw=1.6)
        if against is not None and not missing(against.series, "t_s", "pos_m"):
            o = against.series
            axes[i].plot(o["t_s"], o["pos_m"][:, i], label=against.name, lw=1.2)
        axes[i].plot(s["t_s"], s["ref_pos_m"][:, i], "k--", label="reference", lw=0.9)
        axes[i].set_ylabel(f"{label} (m)")
        axes[i].grid(True, alpha=0.3)
    axes[0].legend(loc="best")
    axes[0].set_title(f"{run.name}: position against the reference")
    axes[-1].set_xlabel("t (s)")
    return fig


def path3d(plt: Any, run: Run, against: Run | None = None) -> Any:
    s = run.series
    fig = plt.figure(figsize=(7, 6.5))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*s["pos_m"].T, label=run.name, lw=1.6)
    if against is not None and not missing(against.series, "pos_m"):
        ax.plot(*against.series["pos_m"].T, label=against.name, lw=1.2)
    # its end marked: a set point (No.1, No.2) is a reference of one point
    ax.plot(*s["ref_pos_m"].T, "k--", label="reference", lw=0.9, marker="x", markevery=[-1])
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"{run.name}: path in 3-D")
    ax.legend(loc="upper left")
    _equal_xy(ax, s)
    return fig


def _equal_xy(ax: Any, s: dict[str, Array]) -> None:
    """Same scale on x and y (a circle looks round); z keeps its own range."""
    xy = np.vstack([s["pos_m"][:, :2], s["ref_pos_m"][:, :2]])
    xy = xy[np.isfinite(xy).all(axis=1)]
    if xy.size == 0:
        return
    centre = (xy.max(axis=0) + xy.min(axis=0)) / 2
    half = max(float(np.max(xy.max(axis=0) - xy.min(axis=0))) / 2, 0.5)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)


@dataclass(frozen=True)
class Figure:
    """A figure of the report: its file, the columns it needs, how it is drawn, and what
    a missing column means (said in the note)."""

    file: str
    needs: tuple[str, ...]
    draw: Callable[[Any, Run, Run | None], Any]
    when_missing: str = ""


FIGURES = (
    Figure("tracking_error.png", ("t_s", "pos_m", "ref_pos_m"), tracking_error),
    Figure("attitude.png", ("t_s", "euler_rad"), attitude),
    Figure("thrust_torque.png", ("t_s", "thrust_n", "torque_n_m"), thrust_torque),
    Figure("disturbance.png", ("t_s", "d_hat_m_s2"), disturbance, " (the observer was off)"),
    Figure("timing.png", ("t_s", "solve_time_s"), timing),
    Figure("position.png", ("t_s", "pos_m", "ref_pos_m"), position),
    Figure("path3d.png", ("pos_m", "ref_pos_m"), path3d),
)
PAPER_FIGURES = ("position.png", "path3d.png", "disturbance.png")  # drawn when a run ends
