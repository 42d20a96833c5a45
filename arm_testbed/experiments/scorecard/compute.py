"""Compute a scorecard: every runnable cell of a suite for the scored controller and the
shipped ones, each (cell, controller) a sweep of the harness (:func:`arm_testbed.harness.sweep.
sweep`) over the suite's episode seeds (the same seeds for every controller), reduced per
metric to mean, std, min and max, then ranked per cell and ranked metric (higher is worse); a
cell's reported metrics (``report``) get the same statistics and no rank."""

from __future__ import annotations

import hashlib
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from arm_testbed import interrupt, paths
from arm_testbed.errors import InputError
from arm_testbed.experiments.scorecard import store
from arm_testbed.experiments.scorecard.suite import Cell, Entry, Suite
from arm_testbed.harness import setup as harness_setup
from arm_testbed.harness.sweep import sweep
from arm_testbed.sim.episode_stats import LIMIT_KEYS
from arm_testbed.sim.montecarlo import episode_seeds

#: Two means rank as a tie when they agree to this relative tolerance.
TIE_RTOL = 1e-9


@dataclass
class Options:
    """How the sweeps run: episodes (seeds) per cell, threads/processes, a Dask cluster (each
    pair's sweep connects to it as `sweep --cluster` does; a local:N cluster is started per
    pair) and its batch jobs, the
    ``--resume`` folder, a progress callback (episodes done) and the stop flag."""

    episodes: int
    workers: int | None = None
    cluster: str | None = None
    connect_timeout_s: float = 10.0
    jobs: int | None = None
    resume: Path | None = None
    progress: object = None
    stop: object = None


@dataclass
class PairResult:
    """One (cell, controller): ``status`` done | interrupted; per metric its statistics over
    the seeds that finished (mean, std, min, max, n) and the per-seed values."""

    cell: str
    controller: str
    status: str
    stats: dict = field(default_factory=dict)
    per_episode: dict = field(default_factory=dict)
    identity: dict = field(default_factory=dict)
    wall_s: float = 0.0
    resumed: bool = False

    def as_dict(self) -> dict:
        return {"cell": self.cell, "controller": self.controller, "status": self.status,
                "stats": self.stats, "per_episode": self.per_episode, "identity": self.identity,
                "wall_s": self.wall_s, "resumed": self.resumed}


@dataclass
class Scorecard:
    """The typed result: the suite, the scored controller (None: every shipped one, ``--all``),
    the ranked controllers, each pair's result, the ranks, and whether a signal cut it short."""

    suite: Suite
    scored: str | None
    controllers: list[Entry]
    seeds: list[int]
    episodes: int
    pairs: dict[tuple[str, str], PairResult]
    ranks: dict
    partial: bool
    signal: int | None
    wall_s: float


def scored_entry(suite: Suite, spec) -> tuple[Entry, bool]:
    """(the entry scored for ``--controller SPEC``, whether it is a shipped one): a shipped
    controller's name, a file the suite ships, or any controller ``run --controller`` takes."""
    from arm_testbed.control.plugin import is_plugin_spec

    text = str(spec)
    found = suite.entry(text)
    if found is not None:
        return found, True
    p = Path(text)
    if p.is_file():
        for e in suite.controllers:
            if e.controller is not None and e.controller.resolve() == p.resolve():
                return e, True
        return Entry(p.stem, p, {}, f"file {paths.portable(p)}"), False
    if is_plugin_spec(text):
        return Entry(text.rsplit(":", 1)[-1], text, {}, f"plug-in {text}"), False  # type: ignore[arg-type]
    names = ", ".join(e.name for e in suite.controllers)
    raise InputError("command line", "--controller",
                     f"unknown controller {text!r}: not a file, not file.py:Class or "
                     f"module:Class, and not one of the suite's ({names})")


def _sha(path: Path | None) -> str | None:
    if path is None:
        return None
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


def _identity(suite: Suite, cell: Cell, entry: Entry, setup, episodes: int) -> dict:
    """What a stored pair measured: compared field by field on ``--resume``."""
    law = setup.law
    ctrl_file = law.params.params_path if law.is_plugin else law.params.path
    return {"suite": suite.name, "suite_version": suite.version, "cell": cell.name,
            "scenario": cell.scenario, "scenario_sha256": _sha(setup.scenario.path),
            "controller": entry.name, "controller_file": paths.portable(ctrl_file) or None,
            "controller_sha256": _sha(ctrl_file),
            "code_sha256": law.params.sha256 if law.is_plugin else None,
            "overrides": dict(entry.overrides), "seed": suite.seed, "episodes": episodes,
            "duration_s": suite.duration_s, "l2_gain": suite.l2_gain,
            # a cell that reports metrics beside its ranked ones: a stored pair without them
            # is not resumed (the key is absent for the other cells: their pairs resume)
            **({"reported": list(cell.report)} if cell.report else {})}


def _stats(values: list[float | None]) -> dict:
    a = np.array([np.nan if v is None else v for v in values], dtype=float)
    a = a[np.isfinite(a)]
    if not a.size:
        return {"mean": None, "std": None, "min": None, "max": None, "n": 0}
    return {"mean": float(np.mean(a)), "std": float(np.std(a)), "min": float(np.min(a)),
            "max": float(np.max(a)), "n": int(a.size)}


def _per_episode(res, episodes: int, l2: bool) -> dict:
    """Per metric, one value per seed in seed order (None: failed or not measured;
    ``track_err_rms`` None throughout where the cell's scenario poses no reference, the limit
    metrics where it poses no [limits]; they are a failed episode's too, up to its stop)."""
    failed = {f["episode"] for f in res.failures}

    def col(arr, e):
        v = float(arr[e]) if e < len(arr) else math.nan
        return v if math.isfinite(v) else None

    n = res.episodes
    track = getattr(res, "track_err_rms", None)
    limits = getattr(res, "limits", None) or {}
    lim = {k: [col(limits[k], e) if k in limits else None for e in range(n)]
           for k in LIMIT_KEYS}
    return {**lim, "x_final": [col(res.x_final, e) for e in range(n)],
            "track_err_rms": [col(track, e) if track is not None else None for e in range(n)],
            "saturation_fraction": [col(res.saturation, e) for e in range(n)],
            "l2_gain": [col(res.l2_gain, e) if l2 else None for e in range(n)],
            "failed": [1.0 if e in failed else 0.0 for e in range(n)]}


def run_pair(suite: Suite, cell: Cell, entry: Entry, opts: Options) -> PairResult:
    """One (cell, controller): from ``--resume`` when stored and unchanged, else its sweep
    (written to ``--resume`` when it finished)."""
    with interrupt.phase(f"score {cell.name} / {entry.name}"):
        setup = harness_setup.resolve(cell.scenario, entry.controller,
                                      overrides=dict(entry.overrides), seed=suite.seed,
                                      duration_s=suite.duration_s)
        harness_setup.require_ticks(setup, False)
        ident = _identity(suite, cell, entry, setup, opts.episodes)
        where = store.cell_path(opts.resume, cell.name, entry.name) if opts.resume else None
        if where is not None:
            old = store.load(where, ident)
            if old is not None:
                if opts.progress:
                    opts.progress(opts.episodes)
                return PairResult(cell.name, entry.name, "done", old["stats"],
                                  old["per_episode"], ident, old.get("wall_s", 0.0), True)
    t0 = time.perf_counter()
    res = sweep(setup, episodes=opts.episodes, workers=opts.workers, progress=opts.progress,
                stop=opts.stop, cluster=opts.cluster, connect_timeout_s=opts.connect_timeout_s,
                jobs=opts.jobs, l2_episodes=opts.episodes if suite.l2_gain else 0)
    wall = time.perf_counter() - t0
    per = _per_episode(res, opts.episodes, suite.l2_gain)
    done = not res.interrupted and res.episodes == opts.episodes
    stats = {m: _stats(per[m]) for m in cell.columns}
    out = PairResult(cell.name, entry.name, "done" if done else "interrupted", stats,
                     {m: per[m] for m in cell.columns}, ident, wall)
    if done and where is not None:
        with interrupt.deferred():  # a whole file or none
            store.save(where, out.as_dict())
    return out


def rank(means: dict[str, float | None]) -> list[dict]:
    """Competition ranks (1, 2, 2, 4), smaller mean first (higher is worse); a controller
    without a finite mean ranks last. Each row names the ones it ties with."""
    key = {c: (math.inf if m is None or not math.isfinite(m) else m) for c, m in means.items()}
    order = sorted(key, key=lambda c: key[c])

    def tie(a: float, b: float) -> bool:
        if math.isinf(a) or math.isinf(b):
            return a == b
        return abs(a - b) <= TIE_RTOL * max(abs(a), abs(b))

    rows = []
    for i, c in enumerate(order):
        first = next(j for j in range(i + 1) if tie(key[order[j]], key[c]))
        rows.append({"controller": c, "rank": first + 1, "mean": means[c],
                     "tied_with": [d for d in order if d != c and tie(key[d], key[c])]})
    return rows


def ranks_of(suite: Suite, pairs: dict, controllers: list[Entry], scored: str | None) -> dict:
    """Per cell and metric: the ranking of the controllers whose pair finished, and the scored
    controller's place in it."""
    out: dict = {}
    for cell in suite.runnable():
        per_metric = {}
        for m in cell.metrics:
            means = {e.name: pairs[(cell.name, e.name)].stats[m]["mean"] for e in controllers
                     if (cell.name, e.name) in pairs
                     and pairs[(cell.name, e.name)].status == "done"}
            if not means:
                continue
            order = rank(means)
            row = {"order": order, "of": len(order)}
            if scored is not None:
                row["scored"] = next((r for r in order if r["controller"] == scored), None)
            per_metric[m] = row
        if per_metric:
            out[cell.name] = per_metric
    return out


def compute(suite: Suite, scored: Entry | None, scored_is_shipped: bool, opts: Options
            ) -> Scorecard:
    """Run the suite: for each runnable cell, the scored controller first, then the shipped
    ones; a signal (``opts.stop``) ends it with the pairs finished so far (``partial``)."""
    controllers = list(suite.controllers)
    if scored is not None and not scored_is_shipped:
        controllers = [scored, *controllers]
    elif scored is not None:  # scored first: its numbers come back first
        controllers = [scored, *[e for e in controllers if e.name != scored.name]]
    pairs: dict[tuple[str, str], PairResult] = {}
    t0 = time.perf_counter()
    stop = opts.stop or (lambda: False)
    signum = None
    try:
        for cell in suite.runnable():
            for entry in controllers:
                if stop():
                    raise interrupt.Interrupted(stop.signum, "score")
                pr = run_pair(suite, cell, entry, opts)
                pairs[(cell.name, entry.name)] = pr
                if pr.status != "done":
                    raise interrupt.Interrupted(getattr(stop, "signum", None) or 2, "score")
    except interrupt.Interrupted as exc:
        signum = exc.signum
        stop()  # acknowledged: the loop has stopped
    name = scored.name if scored is not None else None
    return Scorecard(suite, name, controllers, episode_seeds(suite.seed, opts.episodes),
                     opts.episodes, pairs, ranks_of(suite, pairs, controllers, name),
                     signum is not None, signum, time.perf_counter() - t0)
