"""A sweep's grid: the YAML file (and the CLI's shorthands) expanded into cells, checked up front.

A cell is one run of one kind (an experiment, a workspace collection, a benchmark's cell) at one
seed. Everything about a grid is checked before anything runs, so a bad grid writes nothing: an
unknown key or preset, a value of the wrong type, and every experiment cell's configuration
(ExperimentConfig's own checks).

    seeds: [0, 1, 2, 3, 4]          # or "0-4"
    experiment:                     # softarm-experiment cells
      quick: true                   # its --quick budgets (explicit options still win)
      methods: [hindsight, workspace-init]
      arms: [kinematic, realistic]
      options: {epochs: [2, 4]}     # ExperimentConfig fields; a list is one more axis
    workspace:                      # workspace collection only (SD: actions -> features)
      arms: [twin]
      options: {workspace_size: 3200}
    transfer:                       # benchmarks/bench_transfer.py --core cells
      quick: true
      plants: [nominal, twin]
      methods: [cacla, broyden]
      options: {targets: 20}
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from .cli import QUICK
from .config import ExperimentConfig
from .sweep_bench import BENCHMARKS

# softarm-experiment's learner choices, by name (the options they stand for).
METHODS: dict[str, dict[str, Any]] = {
    "cacla": {"init": "none", "hindsight": False},  # the paper's plain CACLA (--no-hindsight)
    "hindsight": {"init": "none", "hindsight": True},  # softarm-experiment's default protocol
    "workspace-init": {"init": "workspace", "hindsight": True},  # --init workspace (the demo's policy)
}
# The simulated arms, by name.
ARMS: dict[str, dict[str, Any]] = {
    "kinematic": {"fidelity": "kinematic", "features": "exact", "modules": 1},
    "realistic": {"fidelity": "realistic", "features": "lockin", "modules": 1},
    "twin": {"fidelity": "twin", "features": "lockin", "modules": 1},
    "two-module": {"fidelity": "kinematic", "features": "exact", "modules": 2},
}
# Config fields a grid may set: the seed is the grid's own axis, the action box is the arm's.
EXPERIMENT_OPTIONS = {f.name: f for f in dataclasses.fields(ExperimentConfig) if f.name not in ("seed", "actions")}
# Grid sections that name a benchmark not wired in yet (sweep_bench.BENCHMARKS says how).
PENDING = tuple(name for name in ("shapes",) if name not in BENCHMARKS)
SECTIONS = ("experiment", "workspace", *BENCHMARKS)
TOP_KEYS = ("seeds", *SECTIONS, *PENDING)


class GridError(ValueError):
    """A grid that cannot run; the message says which key and why."""


@dataclass(frozen=True)
class Cell:
    """One run: ``kind`` with ``params`` (sorted name/value pairs, everything but the seed) at ``seed``."""

    kind: str
    params: tuple[tuple[str, Any], ...]
    seed: int

    @property
    def group(self) -> str:
        """The cell less its seed: what the merge averages over seeds."""
        return " ".join([self.kind, *(f"{k}={show(v)}" for k, v in self.params)])

    @property
    def id(self) -> str:
        """A stable file name: the same cell is the same file in every run of the sweep."""
        digest = hashlib.sha1(json.dumps([self.kind, self.params], sort_keys=True).encode()).hexdigest()[:10]
        return f"{self.kind}-{digest}-s{self.seed}"

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "params": dict(self.params), "seed": self.seed}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Cell:
        return cls(str(d["kind"]), tuple(sorted(dict(d["params"]).items())), int(d["seed"]))


def show(value: Any) -> str:
    return "yes" if value is True else "no" if value is False else str(value)


def parse_seeds(value: Any) -> list[int]:
    """``[0, 3, 7]``, ``"0-4"`` (inclusive) or ``"0,3,7"``; duplicates are an error."""
    if isinstance(value, int) and not isinstance(value, bool):
        seeds = [value]
    elif isinstance(value, str):
        try:
            seeds = []
            for part in (p.strip() for p in value.split(",") if p.strip()):
                lo, _, hi = part.partition("-")
                seeds += list(range(int(lo), int(hi) + 1)) if hi else [int(lo)]
        except ValueError:
            raise GridError(f"seeds: {value!r} is not a list like 0-4 or 0,3,7") from None
    elif isinstance(value, list) and all(isinstance(s, int) and not isinstance(s, bool) for s in value):
        seeds = list(value)
    else:
        raise GridError(f"seeds: {value!r} is not a list of integers")
    if not seeds:
        raise GridError("seeds: no seed given")
    if len(set(seeds)) != len(seeds):
        raise GridError(f"seeds: {seeds} lists a seed twice")
    return seeds


def load_grid(path: Path) -> dict[str, Any]:
    """The grid file as a mapping (GridError on unreadable or non-mapping YAML)."""
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise GridError(f"{path}: {exc}") from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise GridError(f"{path}: a grid is a mapping of {', '.join(TOP_KEYS)}, not {type(data).__name__}")
    return data


def _check_keys(where: str, d: Any, allowed: tuple[str, ...] | Mapping[str, Any]) -> dict[str, Any]:
    if not isinstance(d, dict):
        raise GridError(f"{where}: expected a mapping, got {d!r}")
    unknown = sorted(str(k) for k in d if k not in allowed)
    if unknown:
        raise GridError(f"{where}: unknown key(s) {', '.join(unknown)} (known: {', '.join(allowed)})")
    return d


def _axis(where: str, value: Any) -> list[Any]:
    values = value if isinstance(value, list) else [value]
    if not values:
        raise GridError(f"{where}: an empty list gives no cell")
    return values


def _names(where: str, value: Any, known: tuple[str, ...] | Mapping[str, Any]) -> list[str]:
    names = _axis(where, value)
    bad = [n for n in names if n not in known]
    if bad:
        raise GridError(f"{where}: unknown {', '.join(map(str, bad))} (known: {', '.join(known)})")
    return names


def _typed(where: str, value: Any, kind: type) -> Any:
    """``value`` if it is of the option's type (an int for a float is fine), else GridError."""
    if isinstance(value, bool):
        ok = kind is bool
    elif kind is float:
        ok = isinstance(value, (int, float))
    else:
        ok = isinstance(value, kind)
    if not ok:
        raise GridError(f"{where}: {value!r} is not a {kind.__name__}")
    return float(value) if kind is float else value


def _option_axes(where: str, options: Any, types: Mapping[str, type]) -> list[list[tuple[str, Any]]]:
    """One axis per option: its values as (name, value) pairs, type-checked."""
    options = _check_keys(where, options or {}, tuple(types))
    return [[(k, _typed(f"{where}.{k}", v, types[k])) for v in _axis(f"{where}.{k}", vs)] for k, vs in options.items()]


def _field_type(f: dataclasses.Field) -> type:
    """The option's type from ExperimentConfig's annotation (str | None fields take a str)."""
    text = str(f.type)
    return bool if text == "bool" else int if text == "int" else float if text == "float" else str


EXPERIMENT_TYPES = {name: _field_type(f) for name, f in EXPERIMENT_OPTIONS.items()}


def experiment_config(cell: Cell) -> ExperimentConfig:
    """The configuration of an experiment or workspace cell: --quick's budgets, then the method's
    and the arm's options, then the cell's own."""
    p = dict(cell.params)
    quick, method, arm = p.pop("quick", False), p.pop("method", None), p.pop("arm")
    values = {**(QUICK if quick else {}), **(METHODS[method] if method else {}), **ARMS[arm], **p}
    try:
        return ExperimentConfig(**values, seed=cell.seed)
    except (ValueError, TypeError) as exc:
        raise GridError(f"{cell.group}: {exc}") from exc


def _experiment_cells(kind: str, section: Any, seeds: list[int]) -> list[Cell]:
    """experiment (methods x arms x options) or workspace (arms x options) cells, each checked."""
    keys = ("quick", "methods", "arms", "options") if kind == "experiment" else ("quick", "arms", "options")
    section = _check_keys(kind, section or {}, keys)
    quick = _typed(f"{kind}.quick", section.get("quick", False), bool)
    methods = _names(f"{kind}.methods", section.get("methods", ["hindsight"]), METHODS) if "methods" in keys else [None]
    arms = _names(f"{kind}.arms", section.get("arms", ["kinematic"]), ARMS)
    axes = _option_axes(f"{kind}.options", section.get("options"), EXPERIMENT_TYPES)
    cells = []
    for method, arm, *options in itertools.product(methods, arms, *axes):
        params = {"arm": arm, "quick": quick, **dict(options), **({"method": method} if method else {})}
        for seed in seeds:
            cell = Cell(kind, tuple(sorted(params.items())), seed)
            experiment_config(cell)  # raises on a configuration softarm-experiment would refuse
            cells.append(cell)
    return cells


def _benchmark_cells(name: str, section: Any, seeds: list[int], choices: Mapping[str, tuple[str, ...]]) -> list[Cell]:
    kind = BENCHMARKS[name]
    section = _check_keys(name, section or {}, ("quick", *kind.axes, "options"))
    quick = _typed(f"{name}.quick", section.get("quick", False), bool)
    axes = [
        [(key, v) for v in _names(f"{name}.{key}", section.get(key, list(choices[key])), choices[key])]
        for key in kind.axes
    ]
    axes += _option_axes(f"{name}.options", section.get("options"), kind.options)
    cells = []
    for combo in itertools.product(*axes):
        params = tuple(sorted({"quick": quick, **dict(combo)}.items()))
        cells += [Cell(name, params, seed) for seed in seeds]
    return cells


def expand(data: Mapping[str, Any], choices: Callable[[str], Mapping[str, tuple[str, ...]]]) -> list[Cell]:
    """Every cell of the grid (GridError on anything that would not run, or on no cell at all).

    ``choices(name)`` gives the names a benchmark's axes accept (read from the benchmark itself)."""
    data = _check_keys("grid", dict(data), TOP_KEYS)
    for name in PENDING:
        if name in data:
            raise GridError(f"{name}: bench_{name} cells are not wired in yet (a BenchmarkKind in sweep_bench.py)")
    seeds = parse_seeds(data.get("seeds", [0]))
    cells = []
    for kind in ("experiment", "workspace"):
        if kind in data:
            cells += _experiment_cells(kind, data[kind], seeds)
    for name in BENCHMARKS:
        if name in data:
            try:
                accepted = choices(name)
            except (OSError, ImportError) as exc:
                raise GridError(f"{name}: {exc}") from exc
            cells += _benchmark_cells(name, data[name], seeds, accepted)
    if not cells:
        raise GridError(f"the grid has no cell: give at least one of {', '.join(SECTIONS)}")
    if len({c.id for c in cells}) != len(cells):
        raise GridError("the grid lists a cell twice (an axis repeats a value)")
    return cells
