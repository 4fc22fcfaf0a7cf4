"""``flmpc campaign report DIR``: per group (a dimension's value, a controller) the
percentiles of the tracking figures and the count of failures, printed; with the plot
extra, box plots of RMSE against each dimension (controllers side by side) and a failure
map over the first two varying dimensions.

It reads ``DIR/results.jsonl`` (one row per case, the first recorded for each hash)."""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from mission.campaign_run import RESULTS_FILE, read_rows

FIGURES = (  # (column, label)
    ("rmse_m.3d", "RMSE (m)"),
    ("rmse_after_10s_m.3d", "after 10 s"),
    ("max_error_after_10s_m", "max after 10 s"),
)
PERCENTILES = (50, 90, 100)
NOT_SET = "(base)"  # a sweep's case that leaves this dimension to the mission
CONTROLLER = "param.controller"


def load_rows(run_dir: Path) -> list[dict[str, Any]]:
    path = run_dir / RESULTS_FILE
    if not path.is_file():
        raise ValueError(
            f"{run_dir}: no {RESULTS_FILE} (not a campaign directory, or nothing flown yet)"
        )
    rows: dict[str, dict[str, Any]] = {}
    for row in read_rows(path):
        rows.setdefault(row["hash"], row)
    return sorted(rows.values(), key=lambda r: int(r["case"]))


def varying(rows: list[dict[str, Any]]) -> list[str]:
    """The parameter columns whose value differs between cases (controller apart)."""
    names: list[str] = []
    for row in rows:
        names += [k for k in row if k.startswith("param.") and k not in names]
    return [n for n in names if n != CONTROLLER and len({_key(r.get(n)) for r in rows}) > 1]


def _key(value: Any) -> str:
    return NOT_SET if value is None else (value if isinstance(value, str) else json.dumps(value))


def _ordered(values: Iterable[str]) -> list[str]:
    def order(text: str) -> tuple[int, float, str]:
        if text == NOT_SET:
            return (0, 0.0, text)
        try:
            return (1, float(text), text)
        except ValueError:
            return (2, 0.0, text)

    return sorted(set(values), key=order)


MAX_LEVELS = 12  # more distinct values (Monte Carlo draws): grouped in quartiles


def levels(rows: list[dict[str, Any]], dim: str) -> tuple[list[str], list[str]]:
    """Each row's group label along ``dim`` and the labels in order: the values
    themselves, or for a numeric dimension of many values its quartiles."""
    keys = [_key(r.get(dim)) for r in rows]
    numbers = [r.get(dim) for r in rows]
    many = len(set(keys)) > MAX_LEVELS
    if not many or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in numbers):
        return keys, _ordered(keys)
    values = np.array(numbers, dtype=float)
    edges = np.percentile(values, [0, 25, 50, 75, 100])
    names = [f"q{i + 1} [{edges[i]:.4g}, {edges[i + 1]:.4g}]" for i in range(4)]
    quartile = [min(3, int(q)) for q in np.searchsorted(edges[1:-1], values, side="right")]
    return [names[q] for q in quartile], [n for n in names if n in {names[q] for q in quartile}]


def _figure(row: dict[str, Any], column: str) -> float:
    value = row.get(column)
    return (
        float(value) if isinstance(value, int | float) and not isinstance(value, bool) else math.nan
    )


def group_stats(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Count, failures, and the figures' percentiles over the rows that flew ok."""
    ok = [r for r in rows if r["status"] == "ok"]
    stats: dict[str, Any] = {"n": len(rows), "failed": len(rows) - len(ok)}
    for column, _ in FIGURES:
        values = np.array([_figure(r, column) for r in ok])
        values = values[np.isfinite(values)]
        stats[column] = (
            [float(np.percentile(values, p)) for p in PERCENTILES] if values.size else None
        )
    return stats


def report_lines(rows: list[dict[str, Any]], by: list[str] | None = None) -> list[str]:
    counts: dict[str, int] = {}
    for row in rows:
        counts[row["status"]] = counts.get(row["status"], 0) + 1
    lines = [f"{len(rows)} cases: " + ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))]
    dims = [f"param.{d}" for d in by] if by else varying(rows)
    controllers = _ordered(_key(r.get(CONTROLLER)) for r in rows)
    head = "".join(f"  {label + ' p50/p90/max':>28}" for _, label in FIGURES)
    groups: list[tuple[str, str, list[dict[str, Any]]]] = [("all", "", rows)]
    for dim in dims:
        labels, order = levels(rows, dim)
        for value in order:
            members = [r for r, label in zip(rows, labels, strict=True) if label == value]
            groups.append((dim.removeprefix("param."), value, members))
    width = max(len(f"{g[0]} = {g[1]}") for g in groups) + 2
    lines.append(f"{'group':<{width}}{'controller':<14}{'n':>5}{'failed':>8}{head}")
    for dim, value, members in groups:
        label = dim if not value else f"{dim} = {value}"
        for controller in controllers:
            chosen = [r for r in members if _key(r.get(CONTROLLER)) == controller]
            if not chosen:
                continue
            stats = group_stats(chosen)
            cells = "".join(
                f"  {'-':>28}"
                if stats[c] is None
                else f"  {' / '.join(f'{v:.3g}' for v in stats[c]):>28}"
                for c, _ in FIGURES
            )
            lines.append(
                f"{label:<{width}}{controller:<14}{stats['n']:>5}{stats['failed']:>8}{cells}"
            )
    return lines


def draw_report_figures(
    run_dir: Path, rows: list[dict[str, Any]], by: list[str] | None = None
) -> list[Path]:
    """Box plots of whole-run RMSE against each varying dimension (controllers side by
    side) and a failure map over the first two; nothing without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return []
    folder = run_dir / "figures"
    folder.mkdir(exist_ok=True)
    dims = [f"param.{d}" for d in by] if by else varying(rows)
    controllers = _ordered(_key(r.get(CONTROLLER)) for r in rows)
    written = []
    for dim in dims:
        labels, values = levels(rows, dim)
        label_of = {r["hash"]: label for r, label in zip(rows, labels, strict=True)}
        fig, ax = plt.subplots(figsize=(max(5.0, 1.1 * len(values) * len(controllers)), 4))
        width = 0.8 / len(controllers)
        for j, controller in enumerate(controllers):
            data, positions = [], []
            for i, value in enumerate(values):
                picked = [_figure(r, "rmse_m.3d") for r in rows if r["status"] == "ok"
                          and label_of[r["hash"]] == value and _key(r.get(CONTROLLER)) == controller]  # fmt: skip
                picked = [v for v in picked if math.isfinite(v)]
                if picked:
                    data.append(picked)
                    positions.append(i + (j - (len(controllers) - 1) / 2) * width)
            if data:
                box = ax.boxplot(data, positions=positions, widths=0.9 * width, patch_artist=True)
                for patch in box["boxes"]:
                    patch.set_facecolor(f"C{j}")
                ax.plot([], [], color=f"C{j}", lw=6, label=controller)
        ax.set_xticks(range(len(values)), values, rotation=30 if len(values) > 6 else 0)
        ax.set_xlabel(dim.removeprefix("param."))
        ax.set_ylabel("whole-run 3D RMSE (m)")
        ax.set_yscale("log")
        ax.legend(loc="best")
        written.append(_save(fig, folder / f"rmse-{_file_name(dim)}.png"))
    if len(dims) >= 2:
        (x_of, xs), (y_of, ys) = levels(rows, dims[0]), levels(rows, dims[1])
        failed = np.zeros((len(ys), len(xs)))
        for row, x, y in zip(rows, x_of, y_of, strict=True):
            failed[ys.index(y), xs.index(x)] += row["status"] != "ok"
        fig, ax = plt.subplots(figsize=(6, 5))
        image = ax.imshow(failed, origin="lower", cmap="Reds", aspect="auto")
        ax.set_xticks(range(len(xs)), xs)
        ax.set_yticks(range(len(ys)), ys)
        ax.set_xlabel(dims[0].removeprefix("param."))
        ax.set_ylabel(dims[1].removeprefix("param."))
        fig.colorbar(image, label="failed cases")
        written.append(_save(fig, folder / "failures.png"))
    return written


def _file_name(dim: str) -> str:
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in dim.removeprefix("param."))


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run_report(run_dir: Path, by: list[str] | None = None) -> int:
    rows = load_rows(run_dir)
    known = {k.removeprefix("param.") for r in rows for k in r if k.startswith("param.")}
    for dim in by or []:
        if dim not in known:
            raise ValueError(
                f"--by {dim}: not a dimension of this campaign ({', '.join(sorted(known))})"
            )
    print(f"campaign {run_dir}")
    for line in report_lines(rows, by):
        print(line)
    drawn = draw_report_figures(run_dir, rows, by)
    if drawn:
        print("figures: " + ", ".join(str(p) for p in drawn), file=sys.stderr)
    return 0
