"""A scorecard suite, as data (``suites/v1.toml``): its name and version, the episode seeds, the
cells (a task on a scenario, the metrics it ranks and those it only reports) and the shipped
controllers it ranks.

A cell whose scenario does not exist yet is kept as *missing* (with the suite's reason): the
cell runs as soon as the scenario file is there, with no change to the suite or the code. The
shipped controllers are the built-in entries the suite lists plus every plug-in TOML (a file
with a ``[plugin]`` table) in the folder it names, so a new baseline file joins the ranking
by being added there.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

from arm_testbed import paths
from arm_testbed.errors import InputError
from arm_testbed.model.config import Table, load_toml

SUITES = paths.ROOT / "suites"

#: Metrics a cell can report, each from the sweep's per-episode scalars
#: (arm_testbed/sim/sweep_stats.py), higher is worse for every one: (unit, what).
METRICS: dict[str, tuple[str, str]] = {
    "x_final": ("rad", "mean ‖x‖ over the last 5 s of the episode"),
    "saturation_fraction": ("", "fraction of control ticks with |u| > ρ"),
    "l2_gain": ("", "empirical L2 gain from the zero initial state (an estimate)"),
    "track_err_rms": ("rad", "RMS of x1 − r over the episode"),
    "failed": ("", "episode failed (diverged, non-finite, MuJoCo warning, controller error)"),
    "limit_violations": ("", "entries into a violation of the scenario's [limits]"),
    "limit_violation_max_rad": ("rad", "largest excess of x1 beyond the joint range"),
    "time_at_limit_s": ("s", "time with x1 within 1 mrad of a range end or beyond"),
}


@dataclass(frozen=True)
class Cell:
    """One task × condition: ``scenario`` (a shipped name or a path), the metrics it ranks,
    the metrics it reports beside them without a rank (``report``: they change no score), and
    why it cannot run yet (``missing``: None when its scenario exists)."""

    name: str
    task: str
    scenario: str
    metrics: tuple[str, ...]
    description: str = ""
    missing: str | None = None
    report: tuple[str, ...] = ()

    @property
    def columns(self) -> tuple[str, ...]:
        """The ranked metrics, then the reported ones."""
        return (*self.metrics, *self.report)


@dataclass(frozen=True)
class Entry:
    """A shipped controller the suite ranks: ``controller`` None is each cell's scenario's own
    controller file (the built-in law with ``overrides``), else a file (plug-in or gain TOML)."""

    name: str
    controller: Path | None
    overrides: dict = field(default_factory=dict)
    description: str = ""


@dataclass(frozen=True)
class Suite:
    name: str
    version: int
    path: Path
    sha256: str
    description: str
    seed: int
    episodes: int
    duration_s: float
    l2_gain: bool
    cells: tuple[Cell, ...]
    controllers: tuple[Entry, ...]

    def runnable(self) -> tuple[Cell, ...]:
        """The cells whose scenario exists."""
        return tuple(c for c in self.cells if c.missing is None)

    def entry(self, name: str) -> Entry | None:
        """The shipped controller called ``name`` (case-insensitive), or None."""
        for e in self.controllers:
            if e.name.lower() == name.lower():
                return e
        return None


def find(name_or_path: str | Path) -> Path:
    """A shipped suite by name (``v1``: ``suites/v1.toml``) or a suite file by path."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or "/" in str(name_or_path) or p.exists():
        if not p.is_file():
            raise InputError(str(p), None, "suite file not found")
        return p
    shipped = SUITES / f"{name_or_path}.toml"
    if not shipped.is_file():
        names = ", ".join(sorted(q.stem for q in SUITES.glob("*.toml"))) or "none"
        raise InputError("command line", "--suite",
                         f"unknown suite {str(name_or_path)!r} (shipped: {names})")
    return shipped


def load(name_or_path: str | Path = "v1") -> Suite:
    """Read and check a suite file; InputError (file and field named) on anything wrong."""
    path = find(name_or_path)
    root = Table(load_toml(path), str(path))
    head = root.table("suite", required=True)
    name = head.str("name", path.stem)
    version = head.int("version", minimum=1)
    suite = dict(description=head.str("description", ""), seed=head.int("seed", 1, minimum=0),
                 episodes=head.int("episodes", 8, minimum=1, maximum=10_000),
                 duration_s=head.float("duration_s", positive=True, max_abs=3600.0),
                 l2_gain=head.bool("l2_gain", True))
    head.done()
    cells = tuple(_cell(t) for t in root.tables("cells"))
    seen: set[str] = set()
    for i, c in enumerate(cells):
        if c.name in seen:
            raise InputError(str(path), f"cells[{i}].name", f"duplicate cell name {c.name!r}")
        seen.add(c.name)
    controllers = _controllers(root.table("controllers", required=True), path)
    root.done()
    return Suite(name, version, path, hashlib.sha256(path.read_bytes()).hexdigest(),
                 cells=cells, controllers=controllers, **suite)


def _safe_name(t: Table, key: str) -> str:
    v = t.str(key)
    if not v or len(v) > 60 or not all(ch.isalnum() or ch in "_-." for ch in v):
        raise t.error(key, f"must be 1-60 letters, digits, '_', '-' or '.', got {v[:60]!r}")
    return v


def _cell(t: Table) -> Cell:
    name = _safe_name(t, "name")
    task = t.str("task")
    scen = t.str("scenario")
    raw = t._raw("metrics", None)
    if not isinstance(raw, list) or not raw or not all(isinstance(m, str) for m in raw):
        raise t.error("metrics", "must be a non-empty list of metric names "
                      f"({', '.join(METRICS)})")
    for m in raw:
        if m not in METRICS:
            raise t.error("metrics", f"unknown metric {m!r} (known: {', '.join(METRICS)})")
    report = t._raw("report", [])
    if not isinstance(report, list) or not all(isinstance(m, str) for m in report):
        raise t.error("report", "must be a list of metric names "
                      f"({', '.join(METRICS)})")
    for m in report:
        if m not in METRICS:
            raise t.error("report", f"unknown metric {m!r} (known: {', '.join(METRICS)})")
        if m in raw or report.count(m) > 1:
            raise t.error("report", f"{m!r} is listed twice (a metric is ranked or reported)")
    description = t.str("description", "")
    reason = t.str("missing_reason", "")
    t.done()
    missing = None
    if not _scenario_exists(scen):
        missing = f"scenario {scen!r} does not exist yet" + (f": {reason}" if reason else "")
    return Cell(name, task, scen, tuple(raw), description, missing, tuple(report))


def _scenario_exists(scen: str) -> bool:
    p = Path(scen)
    if p.suffix == ".toml" or "/" in scen:
        return paths.resolve(p).is_file()
    return (paths.SCENARIOS / f"{scen}.toml").is_file()


def _controllers(t: Table, path: Path) -> tuple[Entry, ...]:
    out: list[Entry] = []
    if t.has("builtin"):
        for b in t.tables("builtin"):
            over = b.table("overrides")
            kind = over.str("kind", "composite", choices=("composite", "dobc", "nn",
                                                          "state_feedback"))
            over.done()
            out.append(Entry(_safe_name(b, "name"), None, {"kind": kind},
                             b.str("description", "")))
            b.done()
    folder = t.str("plugins", "")
    exclude = t._raw("exclude", [])
    if not isinstance(exclude, list) or not all(isinstance(x, str) for x in exclude):
        raise t.error("exclude", "must be a list of file names")
    t.done()
    if folder:
        from arm_testbed.control.plugin import is_plugin_toml

        d = paths.resolve(folder, path.parent)
        if not d.is_dir():
            raise t.error("plugins", f"not a folder: {d}")
        for f in sorted(d.glob("*.toml")):
            if f.name not in exclude and is_plugin_toml(f):
                out.append(Entry(f.stem, f, {}, f"plug-in {paths.portable(f)}"))
    names = [e.name.lower() for e in out]
    for n in names:
        if names.count(n) > 1:
            raise t.error("builtin", f"two controllers are called {n!r}")
    if not out:
        raise t.error(None, "lists no controller (builtin entries or a plugins folder)")
    return tuple(out)
