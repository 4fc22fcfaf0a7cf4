"""Running a campaign: every case flown once, on a local process pool or as Ray tasks,
one result row per case appended as it finishes (``results.jsonl``), the table written
as CSV (and Parquet with pyarrow) from those rows, sorted by case.

The two engines run the same function, :func:`run_case`, in a worker process: it writes
the case's mission file into its run directory, flies it (``flmpc sim`` in process, or
``flmpc run`` in lockstep with its own SITL on the ports the kernel gives), and returns
the row. A case that raises is ``failed``, one past its timeout ``timeout``, one whose
worker died ``crashed``: the campaign goes on. An interrupted campaign (Ctrl-C, a lost
Ray node) resumes: cases whose hash is in ``results.jsonl`` are not flown again.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import multiprocessing
import os
import shutil
import signal
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

from mission.campaign import OPTIONAL_RUN_OPTIONS, Campaign, Case, link_impairment, write_mission
from mission.schema import ConfigError

RESULTS_FILE = "results.jsonl"  # the rows as they come, the resumable record
CSV_FILE = "results.csv"
PARQUET_FILE = "parquet"  # suffix, see table_paths
RUNS_DIR = "runs"
CAMPAIGN_COPY = "campaign.yaml"
STATUSES = ("ok", "failed", "timeout", "crashed")
INTERRUPTED = "interrupted"  # a flight stopped by Ctrl-C: never recorded, flown on resume
EXIT_INTERRUPTED = 130
HEAD = ("case", "hash", "status", "exit_code", "error", "run_dir", "case_wall_s")
# Columns that measure the machine, not the flight: they differ between runs of the same
# case. Everything else in a row is the same on every run, pool or Ray (docs/campaigns.md).
VOLATILE_PREFIXES = (
    "case_wall_s", "wall_s", "real_time_factor", "mpc_solve_ms.", "timing.telemetry_to_setpoint_ms.",
    "timing.offboard_wall_s", "timing.offboard_t0_s", "timing.scheduling.", "timing.deadline_miss",
    "link.timesync_",
    # lockstep: what the offboard process sends includes its HEARTBEAT at 1 Hz of the wall
    # clock, what the vehicle sends its re-sends of a tick's ODOMETRY every 0.5 s of it
    "sitl_counters.datagram", "sitl_counters.message", "link.counters.message",
    "timing.telemetry_rejections.duplicate", "relay.",
)  # fmt: skip
RAY_INSTALL = "pip install -e '.[ray]'"


@dataclass(frozen=True)
class CaseTask:
    """What a worker needs to fly one case (plain data: pickled to a process or to Ray)."""

    index: int
    hash: str
    params: dict[str, Any]
    campaign_path: str
    runs_dir: str
    timeout_s: float
    keep_run: bool


class CaseTimeout(BaseException):
    """Raised in the worker when a case outlives its timeout. A BaseException: the flight's
    own ``except Exception`` handlers must not swallow it."""


def is_volatile(column: str) -> bool:
    return column.startswith(VOLATILE_PREFIXES)


# -- in the worker -----------------------------------------------------------------------


def run_case(task: CaseTask) -> dict[str, Any]:
    """Fly one case and return its row. Runs in a worker process (pool or Ray)."""
    run_dir = Path(task.runs_dir) / f"{task.index:05d}-{task.hash}"
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "case.json").write_text(json.dumps(task.params, indent=2) + "\n", encoding="utf-8")
    wall0 = time.perf_counter()
    summary: dict[str, Any] = {}
    code: int | None = None
    error = ""
    try:
        with (
            (run_dir / "case.log").open("w", encoding="utf-8") as log,
            contextlib.redirect_stderr(log),
            contextlib.redirect_stdout(log),
            _deadline(task.timeout_s),
        ):
            code, summary = _fly(task, run_dir)
        status = _status(code, summary)
        if status == "failed":
            error = _flight_error(code, summary)
    except CaseTimeout:
        status, error = "timeout", f"no result within {task.timeout_s:g} s"
    except Exception as exc:  # any failure of one case is its row, never the campaign's end
        status, error = "failed", f"{exc.__class__.__name__}: {exc}"
        (run_dir / "error.txt").write_text(traceback.format_exc(), encoding="utf-8")
    row = case_row(task, status, code, error, summary)
    row["case_wall_s"] = time.perf_counter() - wall0
    if status == "ok" and not task.keep_run:
        shutil.rmtree(run_dir, ignore_errors=True)
    elif status != INTERRUPTED:
        row["run_dir"] = str(Path(RUNS_DIR) / run_dir.name)
    return row


def _fly(task: CaseTask, run_dir: Path) -> tuple[int, dict[str, Any]]:
    from mission.config import load_mission

    case = Case(index=task.index, params=task.params, sources={})
    mission_file = write_mission(case, Path(task.campaign_path), run_dir)
    if task.params["flight"] == "sim":
        from mission.runs import write_summary
        from mission.sim import run_sim

        result = run_sim(
            load_mission(mission_file), controller=task.params["controller"], attitude=False
        )
        write_summary(run_dir, result.summary)
        return 0, result.summary
    from mission.sitl_run import run_with_sitl

    link = link_impairment(task.params)
    relays: list[Any] = []

    def through_relay(offboard_port: int) -> int:
        # Started once the offboard link has its port; the SITL then sends to the relay's.
        from mission.relay.engine import Relay
        from mission.relay.impairment import Mode

        assert link is not None
        relay = Relay(("127.0.0.1", offboard_port), mode=Mode.TARGET_FIRST, uplink=link.uplink,
                      downlink=link.downlink, seed=link.seed)  # fmt: skip
        relays.append(relay.start())
        return relay.listen_address[1]

    try:
        code, summary = run_with_sitl(
            str(mission_file), run_dir, controller=task.params["controller"], lockstep=True,
            sensor_noise=bool(task.params["sensor_noise"]), lockstep_spin_s=0.0, seed=task.params.get("seed"),
            sitl_api_port=through_relay if link is not None else None,
            land_at_end=bool(task.params.get("land", OPTIONAL_RUN_OPTIONS["land"])),
        )  # fmt: skip
    finally:
        for relay in relays:
            relay.stop()
    if relays:
        from mission.runs import write_summary

        summary["relay"] = relays[0].stats()
        write_summary(run_dir, summary)
    return int(code), summary


def _status(code: int | None, summary: dict[str, Any]) -> str:
    if code == EXIT_INTERRUPTED:
        return INTERRUPTED
    rmse = summary.get("rmse_m", {}).get("3d") if isinstance(summary.get("rmse_m"), dict) else None
    if code != 0 or not isinstance(rmse, float) or not math.isfinite(rmse):
        return "failed"
    return "ok"


def _flight_error(code: int | None, summary: dict[str, Any]) -> str:
    if code != 0:
        return f"exit code {code}"
    return "no finite tracking error (no flight, or it diverged)"


@contextlib.contextmanager
def _deadline(timeout_s: float) -> Iterator[None]:
    """CaseTimeout in this thread after ``timeout_s`` wall seconds (a SIGALRM timer: a
    worker's tasks run in its main thread; elsewhere no timer is set)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def expire(signum: int, frame: FrameType | None) -> None:
        raise CaseTimeout

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, timeout_s)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)


def case_row(
    task: CaseTask, status: str, code: int | None, error: str, summary: dict[str, Any]
) -> dict[str, Any]:
    row: dict[str, Any] = {
        "case": task.index, "hash": task.hash, "status": status, "exit_code": code, "error": error,
        "run_dir": "", "case_wall_s": None,
    }  # fmt: skip
    for name, value in task.params.items():
        row[f"param.{name}"] = value if _scalar(value) else json.dumps(value, separators=(",", ":"))
    row.update(flatten(summary))
    return row


def flatten(summary: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Every scalar of a summary (nested mappings joined with dots; lists left out)."""
    out: dict[str, Any] = {}
    for key, value in summary.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, f"{name}."))
        elif _scalar(value):
            out[name] = value
    return out


def _scalar(value: Any) -> bool:
    return value is None or isinstance(value, bool | int | float | str)


def _worker_init() -> None:
    # Ctrl-C at a terminal reaches the whole process group: the driver decides (it lets
    # the flights in progress finish and records them); a lockstep flight's own handler
    # still lands its vehicle, and such an interrupted flight is not recorded.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def crashed_row(task: CaseTask, why: str) -> dict[str, Any]:
    row = case_row(task, "crashed", None, why, {})
    row["run_dir"] = str(Path(RUNS_DIR) / f"{task.index:05d}-{task.hash}")
    return row


# -- engines -----------------------------------------------------------------------------

Handle = Callable[[dict[str, Any]], None]


def run_on_pool(tasks: list[CaseTask], workers: int, handle: Handle) -> None:
    """Each task on a ``concurrent.futures`` process pool of ``workers`` processes, as
    many in flight as workers. A worker that dies breaks the pool: the cases then in
    flight are flown again, each alone on a fresh one-process pool, and the one that
    kills it again is recorded as crashed."""
    context = multiprocessing.get_context()
    pending = deque(tasks)
    suspects: deque[CaseTask] = deque()
    while pending or suspects:
        while suspects:
            task = suspects.popleft()
            with ProcessPoolExecutor(1, mp_context=context, initializer=_worker_init) as alone:
                try:
                    handle(alone.submit(run_case, task).result())
                except BrokenProcessPool:
                    handle(crashed_row(task, "the worker process died (crash or kill)"))
        if not pending:
            break
        with ProcessPoolExecutor(workers, mp_context=context, initializer=_worker_init) as pool:
            inflight: dict[Future[dict[str, Any]], CaseTask] = {}
            try:
                while pending or inflight:
                    while pending and len(inflight) < workers:
                        task = pending.popleft()
                        inflight[pool.submit(run_case, task)] = task
                    done, _ = wait(inflight, return_when=FIRST_COMPLETED)
                    broken = False
                    for future in done:
                        task = inflight.pop(future)
                        try:
                            handle(future.result())
                        except BrokenProcessPool:
                            suspects.append(task)
                            broken = True
                    if broken:
                        suspects.extend(inflight.values())
                        break
            except KeyboardInterrupt:
                _finish_inflight(inflight, handle)
                raise


def _finish_inflight(inflight: dict[Future[dict[str, Any]], CaseTask], handle: Handle) -> None:
    """After Ctrl-C: the flights in progress end (a lockstep one lands at once); those
    that finished whole are recorded, the interrupted ones are flown on resume."""
    print(
        f"flmpc: campaign interrupted: finishing {len(inflight)} flights in progress",
        file=sys.stderr,
    )
    for future in list(inflight):
        with contextlib.suppress(BrokenProcessPool):
            handle(future.result())


def ray_module(address: str = "local") -> Any:
    """Ray, or ConfigError naming the install command (before anything starts)."""
    try:
        import ray
    except ImportError:
        raise ConfigError("--ray", address, f"Ray installed ({RAY_INSTALL})") from None
    return ray


def run_on_ray(tasks: list[CaseTask], address: str, workers: int, handle: Handle) -> None:
    """Each task as a Ray task (one CPU each) on the cluster at ``address``, or on a local
    Ray of ``workers`` CPUs (``local``). A worker or node lost is retried by Ray (twice);
    a case that still does not come back is recorded as crashed."""
    ray = ray_module(address)
    local = address == "local"
    started = not ray.is_initialized()
    if started:
        kwargs: dict[str, Any] = {"num_cpus": workers} if local else {"address": address}
        ray.init(include_dashboard=False, logging_level="ERROR", log_to_driver=False, **kwargs)
    try:
        remote = ray.remote(num_cpus=1, max_retries=2)(run_case)
        slots = max(1, int(ray.cluster_resources().get("CPU", workers)))
        pending = deque(tasks)
        inflight: dict[Any, CaseTask] = {}
        while pending or inflight:
            while pending and len(inflight) < slots:
                task = pending.popleft()
                inflight[remote.remote(task)] = task
            ready, _ = ray.wait(list(inflight), num_returns=1)
            for ref in ready:
                task = inflight.pop(ref)
                try:
                    handle(ray.get(ref))
                except ray.exceptions.RayError as exc:
                    handle(
                        crashed_row(task, f"{exc.__class__.__name__}: {str(exc).splitlines()[0]}")
                    )
    finally:
        if started:
            ray.shutdown()


# -- the driver --------------------------------------------------------------------------


@dataclass(frozen=True)
class CampaignOutcome:
    total: int  # cases in the campaign
    skipped: int  # already in the table (resumed)
    flown: int  # recorded in this run
    counts: dict[str, int]  # by status, over the whole table
    tables: tuple[Path, ...]


def default_workers() -> int:
    affinity = getattr(os, "sched_getaffinity", None)
    return len(affinity(0)) if affinity is not None else (os.cpu_count() or 1)


def run_campaign(
    campaign: Campaign,
    out_dir: Path,
    *,
    workers: int | None = None,
    ray_address: str | None = None,
    keep_runs: bool = False,
    timeout_s: float | None = None,
    progress_stream: TextIO | None = None,
    on_row: Handle | None = None,
) -> CampaignOutcome:
    """Fly the campaign's cases not yet in ``out_dir``'s table and write the table.
    ``on_row`` sees each row recorded (tests interrupt there)."""
    workers = default_workers() if workers is None else workers
    out_dir.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(campaign.path, out_dir / CAMPAIGN_COPY)
    results = out_dir / RESULTS_FILE
    done = {row["hash"] for _, row in iter_rows(results)}
    runs_dir = (out_dir / RUNS_DIR).resolve()
    todo = [case for case in campaign.cases if case.hash not in done]
    tasks = [
        CaseTask(index=c.index, hash=c.hash, params=c.params, campaign_path=str(campaign.path),
                 runs_dir=str(runs_dir), timeout_s=timeout_s or campaign.spec.timeout_s, keep_run=keep_runs)
        for c in todo
    ]  # fmt: skip
    progress = Progress(campaign.spec.name, len(campaign.cases), len(campaign.cases) - len(todo),
                        progress_stream if progress_stream is not None else sys.stderr)  # fmt: skip
    flown = 0

    def record(row: dict[str, Any]) -> None:
        nonlocal flown
        if row["status"] == INTERRUPTED:
            return
        with results.open("a", encoding="utf-8") as handle:
            handle.write(json.dumps(row) + "\n")
            handle.flush()
            os.fsync(handle.fileno())
        flown += 1
        progress.update(row["status"])
        if on_row is not None:
            on_row(row)

    try:
        if ray_address is not None:
            run_on_ray(tasks, ray_address, workers, record)
        else:
            run_on_pool(tasks, workers, record)
    finally:
        progress.close()
        tables, counts = write_tables(out_dir, campaign)
    return CampaignOutcome(
        len(campaign.cases), len(campaign.cases) - len(todo), flown, counts, tables
    )


def iter_rows(results: Path) -> Iterator[tuple[int, dict[str, Any]]]:
    """``(byte offset, row)`` of each row of ``results.jsonl``, read a line at a time; a
    line cut short by a kill is left out."""
    if not results.exists():
        return
    with results.open("rb") as handle:
        offset = 0
        for line in handle:
            with contextlib.suppress(json.JSONDecodeError, UnicodeDecodeError):
                row = json.loads(line)
                if isinstance(row, dict) and "hash" in row:
                    yield offset, row
            offset += len(line)


def read_rows(results: Path) -> list[dict[str, Any]]:
    """Every row of ``results.jsonl`` (the report's input)."""
    return [row for _, row in iter_rows(results)]


def table_rows(out_dir: Path, campaign: Campaign) -> list[dict[str, Any]]:
    """One row per case of ``campaign`` that has one (the first recorded), by case."""
    if not (out_dir / RESULTS_FILE).exists():
        return []
    with (out_dir / RESULTS_FILE).open("rb") as handle:
        return [
            _row_at(handle, offset, case) for case, offset in _table_index(out_dir, campaign)[0]
        ]


def _row_at(handle: Any, offset: int, case: int) -> dict[str, Any]:
    handle.seek(offset)
    row: dict[str, Any] = json.loads(handle.readline())
    row["case"] = case  # the index in the campaign as it is now
    return row


def _table_index(
    out_dir: Path, campaign: Campaign
) -> tuple[list[tuple[int, int]], list[str], dict[str, int]]:
    """In one pass over ``results.jsonl``, without holding its rows: the ``(case, byte
    offset)`` of each case's first row, sorted by case; the table's columns (the head, the
    parameters in first-seen order, the figures sorted); the count of each status."""
    index = {case.hash: case.index for case in campaign.cases}
    first: dict[str, tuple[int, int]] = {}
    params: dict[str, None] = {}
    figures: set[str] = set()
    counts = {s: 0 for s in STATUSES}
    for offset, row in iter_rows(out_dir / RESULTS_FILE):
        digest = row["hash"]
        if digest not in index or digest in first:
            continue
        first[digest] = (index[digest], offset)
        counts[row["status"]] = counts.get(row["status"], 0) + 1
        for name in row:
            if name.startswith("param."):
                params.setdefault(name)
            elif name not in HEAD:
                figures.add(name)
    return sorted(first.values()), [*HEAD, *params, *sorted(figures)], counts


def write_tables(out_dir: Path, campaign: Campaign) -> tuple[tuple[Path, ...], dict[str, int]]:
    """``results.csv`` always (written a row at a time), ``results.parquet`` when pyarrow
    is installed (read from the CSV: columns, not Python rows, in memory). Returns the
    files and the count of each status."""
    order, columns, counts = _table_index(out_dir, campaign)
    csv_path = out_dir / CSV_FILE
    results = out_dir / RESULTS_FILE
    with csv_path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns, restval="")
        writer.writeheader()
        if order:
            with results.open("rb") as source:
                for case, offset in order:
                    writer.writerow(_row_at(source, offset, case))
    written = [csv_path]
    try:
        import pyarrow as pa
        import pyarrow.csv as pa_csv
        import pyarrow.parquet as pq
    except ImportError:
        return tuple(written), counts
    text_columns = {name: pa.string() for name in ("hash", "status", "error", "run_dir")}
    table = pa_csv.read_csv(csv_path, convert_options=pa_csv.ConvertOptions(column_types=text_columns,
                                                                           strings_can_be_null=True))  # fmt: skip
    parquet_path = out_dir / f"results.{PARQUET_FILE}"
    pq.write_table(table, parquet_path)
    written.append(parquet_path)
    return tuple(written), counts


class Progress:
    """``campaign NAME: 12/40 done (8 before), 1 failed, 4.2 cases/min, 7 min left`` on
    stderr: rewritten in place on a terminal, else a line at most ``interval_s`` apart."""

    def __init__(self, name: str, total: int, skipped: int, stream: TextIO, interval_s: float = 10.0,
                 clock: Callable[[], float] = time.monotonic) -> None:  # fmt: skip
        self.name, self.total, self.skipped, self.stream = name, total, skipped, stream
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.interval_s, self.clock = interval_s, clock
        self.start = clock()
        self.flown = 0
        self.failed = 0
        self._last_line = -math.inf
        self.show(force=True)

    def update(self, status: str) -> None:
        self.flown += 1
        self.failed += status != "ok"
        self.show()

    def line(self) -> str:
        elapsed = self.clock() - self.start
        done = self.skipped + self.flown
        rate = 60.0 * self.flown / elapsed if self.flown and elapsed > 0 else 0.0
        left = self.total - done
        eta = f"{_duration(60.0 * left / rate)} left" if rate > 0 and left else "-"
        before = f" ({self.skipped} before)" if self.skipped else ""
        return (f"campaign {self.name}: {done}/{self.total} done{before}, {self.failed} failed, "
                f"{rate:.1f} cases/min, {eta}")  # fmt: skip

    def show(self, force: bool = False) -> None:
        now = self.clock()
        if self.tty:
            self.stream.write("\r\x1b[K" + self.line())
        elif (
            force
            or now - self._last_line >= self.interval_s
            or self.skipped + self.flown == self.total
        ):
            self.stream.write(self.line() + "\n")
            self._last_line = now
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"
