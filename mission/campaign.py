"""Campaign files: one base mission flown over many cases (``flmpc campaign FILE``).

A campaign is YAML, bundled by name (``mission/campaigns/NAME.yaml``) or given as a path.
It names a base mission and the dimensions its cases vary:

- ``fixed``: values every case takes;
- ``grid``: the product of the listed values;
- ``sweeps``: a list of grids flown one after the other (``[{a: [..]}, {b: [..]}]``
  varies ``a`` alone, then ``b`` alone), each crossed with ``grid``;
- ``monte_carlo``: ``draws`` seeded draws of distributions, each crossed with all the
  above (draw ``i`` takes the same values at every grid point: common random numbers).

A dimension is a run option (``RUN_OPTIONS``, ``OPTIONAL_RUN_OPTIONS``) or a mission key by dotted path
(``wind.gust_seed``, ``controller.mpc.weight_jerk``, ``wind.constant_m_s2[0]``), laid
over the base mission's YAML document. Every case's mission is then built as
``load_mission`` builds it, before any flight starts, so a bad value is the usual one
line naming the campaign key, the value and what the mission expected (exit 2).

Each case has a stable hash of its parameters (``case_hash``): results are keyed by it,
so an interrupted campaign resumes with the cases not yet in its table.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml

from mission.config import MISSIONS_DIR, Mission, load_mission
from mission.dotted_keys import plain_yaml, set_dotted
from mission.relay.impairment import Direction, Impairment
from mission.schema import ConfigError, build, bundled_names, read_yaml, require, resolve_bundled
from offboard.nmpc import import_casadi
from offboard.validation import InvalidValue

CAMPAIGNS_DIR = Path(__file__).parent / "campaigns"

FLIGHTS = ("sim", "lockstep")  # in process (flmpc sim), or over MAVLink (flmpc run)
CONTROLLERS = ("flmpc", "nmpc", "px4-position")
IN_PROCESS_CONTROLLERS = ("flmpc", "nmpc")  # the laws that fly the plant in process
# Run options a case may set besides mission keys, with their defaults.
RUN_OPTIONS: dict[str, Any] = {
    "mission": None,  # the campaign's base mission unless a dimension names another
    "flight": "sim",
    "controller": "flmpc",
    "sensor_noise": False,
    # The seed of the case's gusts (wind.gust_seed) and, in lockstep, of the SITL vehicle
    # (its sensor noise): None leaves both to the mission (the vehicle's is 0).
    "seed": None,
}
# Run options that enter a case's parameters only where the campaign sets them (a case
# without them keeps the hash it had before they existed), with their meaning when absent.
OPTIONAL_RUN_OPTIONS: dict[str, Any] = {
    # lockstep: land after the trajectory; false, as flmpc run --no-land: the flight ends
    # holding (its figures are the flight's; a helix's landing from 105 m is 77 s more)
    "land": True,
}
# Link impairment, lockstep only: ``relay.KEY`` (both directions), ``relay.uplink.KEY`` or
# ``relay.downlink.KEY`` (one, over the former), ``relay.seed``: a relay (flmpc relay's
# engine) between the case's SITL and its offboard process. No defaults in RUN_OPTIONS:
# a case without them keeps the hash it had before they existed.
RELAY_PREFIX = "relay."
# The lockstep vehicle waits for each tick's setpoint; it sends the tick's ODOMETRY again
# after 0.5 s, but the offboard process answers a state once: a setpoint lost or damaged
# on the way stalls the flight for the SITL's lockstep timeout (60 s) and then lets it
# run ahead. Datagrams lost on the downlink are sent again (the vehicle's re-send).
LOCKSTEP_LOSSLESS_UPLINK = ("loss", "corrupt")
RELAY_KEYS = (
    "loss", "delay_ms", "jitter_ms", "jitter_distribution", "duplicate", "reorder", "reorder_gap",
    "reorder_timeout_ms", "corrupt", "corrupt_max_bytes", "rate_kbit_s", "queue_limit_ms",
)  # fmt: skip
# In process the solver's wall-clock budget would make a flight depend on the machine's
# load: campaign flights run it on OSQP's iteration limit alone (as lockstep does).
SOLVER_TIME_LIMIT_KEY = "controller.mpc.solver_time_limit_s"
NO_SOLVER_TIME_LIMIT_S = 1e10
MAX_CASES = 1_000_000
LOCKSTEP_ONLY_KEYS = ("vehicle_airframe", "vehicle_mismatch")  # mission keys of the SITL's vehicle
_PATH = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\[\d+\])?(\.[A-Za-z_][A-Za-z0-9_]*(\[\d+\])?)*$")


@dataclass(frozen=True)
class UniformDraw:
    kind: Literal["uniform"]
    low: float
    high: float

    def _validate(self) -> None:
        require(self.high > self.low, "high", self.high, f"a number > low ({self.low:g})")

    def sample(self, rng: np.random.Generator, n: int) -> list[Any]:
        return [float(v) for v in rng.uniform(self.low, self.high, n)]


@dataclass(frozen=True)
class NormalDraw:
    kind: Literal["normal"]
    mean: float
    std: float

    def _validate(self) -> None:
        require(self.std > 0, "std", self.std, "a standard deviation > 0")

    def sample(self, rng: np.random.Generator, n: int) -> list[Any]:
        return [float(v) for v in rng.normal(self.mean, self.std, n)]


@dataclass(frozen=True)
class IntegersDraw:
    """Integers from ``low`` to ``high``, both included (seeds: ``{low: 0, high: 999}``)."""

    kind: Literal["integers"]
    low: int
    high: int

    def _validate(self) -> None:
        require(self.high >= self.low, "high", self.high, f"an integer >= low ({self.low})")

    def sample(self, rng: np.random.Generator, n: int) -> list[Any]:
        return [int(v) for v in rng.integers(self.low, self.high, n, endpoint=True)]


@dataclass(frozen=True)
class ChoiceDraw:
    kind: Literal["choice"]
    values: tuple[Any, ...]

    def _validate(self) -> None:
        require(len(self.values) > 0, "values", list(self.values), "a non-empty list")

    def sample(self, rng: np.random.Generator, n: int) -> list[Any]:
        return [self.values[int(i)] for i in rng.integers(0, len(self.values), n)]


Draw = UniformDraw | NormalDraw | IntegersDraw | ChoiceDraw


@dataclass(frozen=True)
class MonteCarloSpec:
    """``draws`` draws of ``dimensions`` (none: no draws, one case per grid point)."""

    draws: int = 1
    seed: int = 0
    dimensions: dict[str, Draw] = field(default_factory=dict)

    def _validate(self) -> None:
        require(1 <= self.draws <= MAX_CASES, "draws", self.draws, f"1 to {MAX_CASES} draws")
        require(self.seed >= 0, "seed", self.seed, "a seed >= 0")
        for name in self.dimensions:
            _check_dimension_name(f"dimensions.{name}", name)


@dataclass(frozen=True)
class CampaignSpec:
    name: str
    mission: str  # base mission: a bundled name or a path (relative to the campaign file)
    description: str = ""
    fixed: dict[str, Any] = field(default_factory=dict)
    grid: dict[str, tuple[Any, ...]] = field(default_factory=dict)
    sweeps: tuple[dict[str, tuple[Any, ...]], ...] = ()
    monte_carlo: MonteCarloSpec = field(default_factory=MonteCarloSpec)
    timeout_s: float = 600.0  # wall seconds a case may take before it is stopped

    def _validate(self) -> None:
        require(bool(self.name.strip()), "name", self.name, "a non-empty name")
        require(0 < self.timeout_s <= 86400, "timeout_s", self.timeout_s, "0 < timeout <= 86400 s")
        for name in self.fixed:
            _check_dimension_name(f"fixed.{name}", name)
        for where, grid in [("grid", self.grid)] + [
            (f"sweeps[{i}]", s) for i, s in enumerate(self.sweeps)
        ]:
            for name, values in grid.items():
                _check_dimension_name(f"{where}.{name}", name)
                require(
                    len(values) > 0, f"{where}.{name}", list(values), "a non-empty list of values"
                )
        for i, sweep in enumerate(self.sweeps):
            require(
                len(sweep) > 0, f"sweeps[{i}]", sweep, "a mapping of dimensions to lists of values"
            )
        seen: dict[str, str] = {}
        sections: list[tuple[str, dict[str, Any]]] = [
            ("fixed", self.fixed),
            ("grid", self.grid),
            ("monte_carlo.dimensions", self.monte_carlo.dimensions),
        ]
        for where, names in sections:
            for name in names:
                require(
                    name not in seen,
                    f"{where}.{name}",
                    name,
                    f"a dimension set once (also in {seen.get(name)})",
                )
                seen[name] = where
        for i, sweep in enumerate(self.sweeps):
            for name in sweep:
                also = seen.get(name)
                require(
                    also is None,
                    f"sweeps[{i}].{name}",
                    name,
                    f"a dimension set once (also in {also})",
                )


def _check_dimension_name(key: str, name: str) -> None:
    require(
        name in RUN_OPTIONS or name in OPTIONAL_RUN_OPTIONS or bool(_PATH.match(name)),
        key,
        name,
        f"a run option ({', '.join([*RUN_OPTIONS, *OPTIONAL_RUN_OPTIONS])}) or a mission key by "
        "dotted path (wind.gust_seed)",
    )


@dataclass(frozen=True)
class Case:
    """One flight of a campaign. ``params`` holds every dimension the campaign sets (in the
    file's order) and the run options with their defaults; ``sources`` where in the
    campaign file each value came from (for errors)."""

    index: int
    params: dict[str, Any]
    sources: dict[str, str]

    @property
    def hash(self) -> str:
        return case_hash(self.params)

    @property
    def mission_overrides(self) -> dict[str, Any]:
        return {
            k: v
            for k, v in self.params.items()
            if k not in RUN_OPTIONS
            and k not in OPTIONAL_RUN_OPTIONS
            and not k.startswith(RELAY_PREFIX)
        }


@dataclass(frozen=True)
class LinkImpairment:
    """A lockstep case's relay: what it does to each direction, and its seed."""

    uplink: Impairment
    downlink: Impairment
    seed: int


def link_impairment(params: dict[str, Any]) -> LinkImpairment | None:
    """The case's relay from its ``relay.*`` parameters; None when it sets none. The
    relay's seed is ``relay.seed``, else the case's ``seed``, else 0: a case's datagram
    decisions are the same on every run. Raises InvalidValue naming the parameter."""
    relay = {k[len(RELAY_PREFIX) :]: v for k, v in params.items() if k.startswith(RELAY_PREFIX)}
    if not relay:
        return None
    both: dict[str, Any] = {}
    legs: dict[str, dict[str, Any]] = {d.value: {} for d in Direction}
    seed = relay.pop("seed", None)
    for name, value in relay.items():
        leg, _, key = name.partition(".") if name.split(".")[0] in legs else ("", "", name)
        if key not in RELAY_KEYS:
            raise InvalidValue(RELAY_PREFIX + name, value, f"a relay key ({', '.join(RELAY_KEYS)}), "
                               f"as relay.KEY, relay.uplink.KEY or relay.downlink.KEY")  # fmt: skip
        (legs[leg] if leg else both)[key] = value
    made = {}
    for leg, own in legs.items():
        merged = both | own
        for key, value in merged.items():
            expected = "a number" if key != "jitter_distribution" else "'uniform' or 'gaussian'"
            if key != "jitter_distribution" and (
                isinstance(value, bool) or not isinstance(value, int | float)
            ):
                raise InvalidValue(_relay_name(key, leg, own), value, expected)
        try:
            made[leg] = Impairment(**merged)
        except InvalidValue as exc:
            raise InvalidValue(_relay_name(exc.key, leg, own), exc.value, exc.expected) from None
        for key in LOCKSTEP_LOSSLESS_UPLINK if leg == Direction.UPLINK else ():
            if getattr(made[leg], key) > 0.0:
                raise InvalidValue(_relay_name(key, leg, own), merged[key], "0 on the uplink in "
                                   "lockstep (a setpoint lost there is not sent again: the vehicle "
                                   "waits 60 s for it); set relay.downlink.KEY")  # fmt: skip
    if seed is None:
        seed = params.get("seed") or 0
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise InvalidValue(RELAY_PREFIX + "seed", seed, "an integer >= 0")
    return LinkImpairment(uplink=made["uplink"], downlink=made["downlink"], seed=seed)


def _relay_name(key: str, leg: str, own: dict[str, Any]) -> str:
    return f"{RELAY_PREFIX}{leg}.{key}" if key in own else f"{RELAY_PREFIX}{key}"


def case_hash(params: dict[str, Any]) -> str:
    """16 hex digits of SHA-256 over the parameters as canonical JSON: the same for the
    same parameters whatever their order, on every machine and Python version."""
    text = json.dumps(params, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


@dataclass(frozen=True)
class Campaign:
    spec: CampaignSpec
    path: Path  # the campaign file (relative mission paths are relative to its folder)
    cases: tuple[Case, ...]

    @property
    def dimensions(self) -> list[str]:
        """The dimensions that vary (grid, sweeps, draws), in the file's order."""
        names: list[str] = list(self.spec.grid)
        for sweep in self.spec.sweeps:
            names += [n for n in sweep if n not in names]
        names += list(self.spec.monte_carlo.dimensions)
        return names


def bundled_campaigns() -> list[str]:
    return bundled_names(CAMPAIGNS_DIR)


def campaign_path(name_or_path: str | Path) -> Path:
    return resolve_bundled(name_or_path, CAMPAIGNS_DIR, "campaign")


def load_campaign(name_or_path: str | Path, *, check_missions: bool = True) -> Campaign:
    """Load, validate and expand a campaign. With ``check_missions`` every case's mission
    is built (a ConfigError names the campaign key of the first bad value)."""
    path = campaign_path(name_or_path)
    spec = build(CampaignSpec, read_yaml(path), source=str(path))
    cases = expand(spec, str(path))
    campaign = Campaign(spec=spec, path=path.resolve(), cases=cases)
    if check_missions:
        check_cases(campaign)
    return campaign


def expand(spec: CampaignSpec, source: str = "") -> tuple[Case, ...]:
    """Every case: fixed values, then grid x (sweep 1 + sweep 2 + ...) x draws."""
    grid_points = _product(spec.grid, "grid")
    if spec.sweeps:
        sweep_points = [p for i, s in enumerate(spec.sweeps) for p in _product(s, f"sweeps[{i}]")]
        grid_points = [(g[0] | s[0], g[1] | s[1]) for g in grid_points for s in sweep_points]
    draws: list[tuple[dict[str, Any], dict[str, str]]] = [({}, {})]
    if spec.monte_carlo.dimensions:
        draws = _draws(spec.monte_carlo)
    count = len(grid_points) * len(draws)
    if count > MAX_CASES:
        raise ConfigError("<document>", count, f"at most {MAX_CASES} cases", source)
    fixed_sources = {name: f"fixed.{name}" for name in spec.fixed}
    for name, value in spec.fixed.items():
        _check_finite(fixed_sources[name], value, source)
    for point, where in grid_points:
        for name, value in point.items():
            _check_finite(where[name], value, source)
    cases: list[Case] = []
    seen: set[str] = set()
    for (point, point_src), (draw, draw_src) in itertools.product(grid_points, draws):
        params: dict[str, Any] = {}
        params.update(spec.fixed)
        params.update(point)
        params.update(draw)
        for option, default in RUN_OPTIONS.items():
            params.setdefault(option, spec.mission if option == "mission" else default)
        digest = case_hash(params)
        if digest in seen:  # the same flight twice (repeated draws): flown and listed once
            continue
        seen.add(digest)
        cases.append(
            Case(index=len(cases), params=params, sources=fixed_sources | point_src | draw_src)
        )
    return tuple(cases)


def _check_finite(key: str, value: Any, source: str) -> None:
    """NaN and infinity are no parameter (and have no canonical JSON for the hash)."""
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(key, value, "a finite number", source)
    if isinstance(value, list):
        for i, item in enumerate(value):
            _check_finite(f"{key}[{i}]", item, source)
    if isinstance(value, dict):
        for name, item in value.items():
            _check_finite(f"{key}.{name}", item, source)


def _product(
    grid: dict[str, tuple[Any, ...]], where: str
) -> list[tuple[dict[str, Any], dict[str, str]]]:
    names = list(grid)
    out = []
    for picks in itertools.product(*(range(len(grid[n])) for n in names)):
        values = {n: plain_yaml(grid[n][i]) for n, i in zip(names, picks, strict=True)}
        sources = {n: f"{where}.{n}[{i}]" for n, i in zip(names, picks, strict=True)}
        out.append((values, sources))
    return out


def _draws(spec: MonteCarloSpec) -> list[tuple[dict[str, Any], dict[str, str]]]:
    """``spec.draws`` draws; each dimension has its own stream, seeded by the campaign's
    seed and the dimension's name, so adding a dimension leaves the others' values."""
    columns: dict[str, list[Any]] = {}
    for name, draw in spec.dimensions.items():
        entropy = [spec.seed, *hashlib.sha256(name.encode()).digest()[:8]]
        rng = np.random.default_rng(np.random.SeedSequence(entropy))
        columns[name] = [plain_yaml(v) for v in draw.sample(rng, spec.draws)]
    src = {name: f"monte_carlo.dimensions.{name}" for name in spec.dimensions}
    return [({n: columns[n][i] for n in columns}, src) for i in range(spec.draws)]


# -- a case's mission --------------------------------------------------------------------


def base_mission_path(case: Case, campaign_path: Path) -> Path:
    """The case's base mission file: a bundled name, or a path relative to the campaign."""
    ref = str(case.params["mission"])
    path = resolve_bundled(ref, MISSIONS_DIR, "mission")
    return path if path.is_absolute() else campaign_path.parent / path


def mission_document(case: Case, campaign_path: Path) -> dict[str, Any]:
    """The base mission's YAML document with the case's mission keys laid over it: what
    the case's ``mission.yaml`` holds. ``inner_loop_file`` becomes absolute (the file is
    written elsewhere); in-process flights get no solver time budget (see above)."""
    base = base_mission_path(case, campaign_path)
    document = read_yaml(base)
    for dotted, value in case.mission_overrides.items():
        document = set_dotted(document, dotted, value)
    if isinstance(document.get("inner_loop_file"), str):
        document["inner_loop_file"] = str((base.parent / document["inner_loop_file"]).resolve())
    if case.params.get("seed") is not None:
        document = set_dotted(document, "wind.gust_seed", case.params["seed"])
    if case.params["flight"] == "sim" and SOLVER_TIME_LIMIT_KEY not in case.params:
        document = set_dotted(document, SOLVER_TIME_LIMIT_KEY, NO_SOLVER_TIME_LIMIT_S)
    return document


def write_mission(case: Case, campaign_path: Path, folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "mission.yaml"
    text = yaml.safe_dump(mission_document(case, campaign_path), sort_keys=False)
    path.write_text(text, encoding="utf-8")
    return path


def case_mission(case: Case, campaign_path: Path, folder: Path) -> Mission:
    """Build the case's mission as ``flmpc sim`` / ``run`` would from its file. A bad
    value raises ConfigError naming the campaign key it came from."""
    try:
        return load_mission(write_mission(case, campaign_path, folder))
    except ConfigError as exc:
        raise _campaign_error(case, exc, campaign_path) from None


def _campaign_error(case: Case, exc: ConfigError, campaign_path: Path) -> ConfigError:
    key = exc.key
    for name in sorted(case.mission_overrides, key=len, reverse=True):
        if (
            key == name
            or key.startswith((f"{name}.", f"{name}["))
            or name.startswith((f"{key}.", f"{key}["))
        ):
            where = case.sources.get(name, name)
            return ConfigError(
                where, case.params[name], f"{exc.expected} (mission key {key})", str(campaign_path)
            )
    return ConfigError(
        f"mission ({key})" if key else "mission", exc.value, exc.expected, str(campaign_path)
    )


def check_cases(campaign: Campaign) -> None:
    """Every case's run options and mission, before anything starts."""
    with tempfile.TemporaryDirectory(prefix="flmpc-campaign-") as scratch:
        checked: set[str] = set()  # cases that differ in run options only fly one mission
        for case in campaign.cases:
            _check_run_options(case, campaign.path)
            mission = [
                case.params["mission"],
                case.params["flight"],
                case.params.get("seed"),
                case.mission_overrides,
            ]
            digest = case_hash({"mission": mission})
            if digest not in checked:
                checked.add(digest)
                case_mission(case, campaign.path, Path(scratch))


def _check_run_options(case: Case, source: Path) -> None:
    p, where = case.params, case.sources

    def fail(name: str, expected: str) -> None:
        raise ConfigError(where.get(name, name), p[name], expected, str(source))

    if p["flight"] not in FLIGHTS:
        fail("flight", "one of " + ", ".join(repr(f) for f in FLIGHTS))
    if p["controller"] not in CONTROLLERS:
        fail("controller", "one of " + ", ".join(repr(c) for c in CONTROLLERS))
    if p["controller"] == "nmpc":
        try:
            import_casadi()
        except InvalidValue as exc:
            fail("controller", exc.expected)
    if not isinstance(p["sensor_noise"], bool):
        fail("sensor_noise", "true or false")
    if "land" in p and not isinstance(p["land"], bool):
        fail("land", "true or false")
    seed = p["seed"]
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        fail("seed", "an integer >= 0 (or null: the mission's)")
    if seed is not None and "wind.gust_seed" in p:
        fail("seed", "seed or wind.gust_seed, not both (seed sets the gusts' seed too)")
    if not isinstance(p["mission"], str):
        fail("mission", "a bundled mission or a path to a mission file")
    try:
        if not base_mission_path(case, source).is_file():
            fail(
                "mission",
                "a bundled mission or a path to a mission file (relative to the campaign)",
            )
    except ConfigError as exc:
        fail("mission", exc.expected)
    if p["flight"] == "sim":
        _check_in_process(p, fail)
    try:
        link_impairment(p)
    except InvalidValue as exc:
        raise ConfigError(
            where.get(exc.key, exc.key), exc.value, exc.expected, str(source)
        ) from None


def _check_in_process(p: dict[str, Any], fail: Callable[[str, str], None]) -> None:
    """An in-process case sets nothing that only a flight over MAVLink has: the baseline,
    the SITL's vehicle, the relay, its sensor noise, a landing."""
    if p["controller"] not in IN_PROCESS_CONTROLLERS:
        fail(
            "controller",
            "flmpc or nmpc with flight: sim (the baseline flies its vehicle's own loops: lockstep)",
        )
    # flmpc run's SITL flies the mismatched vehicle; in process the plant is the
    # mission's airframe, and a mismatch there would be a silent no-op
    for name in p:
        if name.split(".")[0] in LOCKSTEP_ONLY_KEYS:
            fail(
                name,
                f"flight: lockstep for {name} (in process the plant is the mission's airframe)",
            )
    relay = [name for name in p if name.startswith(RELAY_PREFIX)]
    if relay:
        fail(relay[0], f"flight: lockstep for {relay[0]} (the relay impairs the MAVLink link)")
    if p["sensor_noise"]:
        fail(
            "sensor_noise", "false with flight: sim (sensor noise is the SITL vehicle's: lockstep)"
        )
    if "land" in p:
        fail("land", "flight: lockstep for land (in process the flight ends with its trajectory)")
