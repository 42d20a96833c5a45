"""Monte Carlo over mode paths (and, optionally, over completions of the unknown rates).

The work unit is explicit: a sweep is a :class:`SweepSpec` (everything it depends on, as
content: the scenario, mode table, MJCF and controller files' bytes, the overrides, the horizon,
the seed, the options) cut into fixed batches of episodes. :func:`run_unit` runs one batch and
returns its mergeable :class:`UnitStats`; :func:`merge` reduces them in batch order into a
:class:`SweepResult`. The partition and the reduction order are fixed by the spec alone, so the
numbers do not depend on where the units ran: in this process (the default), on a process pool
(the ODE backend) or on a Dask cluster (:mod:`arm_testbed.sim.cluster`, ``--cluster``).

Two engines, one set of statistics:
- **batched** (the MuJoCo arm): a unit of ``UNIT_EPISODES`` episodes in lockstep through
  :func:`arm_testbed.sim.batch_episodes.run_batch` (``workers`` threads);
- **episodes** (the ODE backend): one episode at a time, units of ``CHUNK`` episodes on
  ``workers`` processes.

Statistics are streamed: running sums on a decimated time grid and a few scalars per episode,
never per-episode traces.

Estimates:
- E‖x(t)‖² with a 95 % normal confidence band (mean-square boundedness of the paper);
- x_final (mean ‖x‖ over the last 5 s) per episode: its distribution and 95th percentile;
- saturation fraction (ticks with |u| > ρ);
- an *empirical* L2 gain sqrt(∫zᵀz dt / ∫(d1² + d2² + d3²) dt) per episode, from the zero
  initial state (x = 0, ω = 0) on the same mode path: an estimate, not a certificate — compare
  it with the design γ, which bounds it only when the H∞ assumptions hold;
- the fraction of episodes (from the scenario's x(0); the zero-start L2 runs excluded) that
  ever left the certified invariant ellipsoid ε(P1i, c_i), c_i = ρ² / (K_i X1i K_iᵀ)
  (arm_testbed.synthesis.ellipsoid), at any control tick they ran; None for a plug-in
  controller, which has no certificate.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import multiprocessing
import os
import tempfile
import threading
import tomllib
from collections import OrderedDict
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from arm_testbed import interrupt, paths
from arm_testbed.commands.runner import load_setup
from arm_testbed.errors import InputError
from arm_testbed.interrupt import worker_should_stop
from arm_testbed.model.portable_linalg import row_norms, row_squared_norms
from arm_testbed.sim.episode import draw_exogenous, run_episode
from arm_testbed.sim.metrics import FINAL_WINDOW_S

#: Episodes per work unit of the episodes engine (ODE backend).
CHUNK = 4
#: Episodes per work unit of the batched engine (MuJoCo backend), stepped in lockstep: small
#: enough that 1000 episodes make 20 tasks for a cluster, large enough that the per-tick cost
#: of the lockstep loop is shared. Local and cluster sweeps use the same partition.
UNIT_EPISODES = 50
#: E‖x‖² is kept every GRID_TICKS control ticks (10 ms at T_c = 1 ms).
GRID_TICKS = 10
#: Zero-initial-state episodes run for the empirical L2 gain (the first ones of the sweep).
L2_EPISODES = 100


def episode_seed(seed: int, e: int) -> int:
    """Episode e's seed: SeedSequence(seed).spawn(n)[e], computed without spawning the others."""
    return int(np.random.SeedSequence(seed, spawn_key=(e,)).generate_state(1)[0])


def episode_seeds(seed: int, n: int) -> list[int]:
    """Independent per-episode seeds spawned from the sweep's seed."""
    return [int(c.generate_state(1)[0]) for c in np.random.SeedSequence(seed).spawn(n)]


@functools.lru_cache(maxsize=1)
def code_fingerprint() -> dict:
    """What the numbers depend on besides the spec: this package's source and the numerical
    libraries' versions. Workers of a cluster sweep must match the client's exactly."""
    import platform

    import mujoco
    import numba

    from arm_testbed import __version__

    pkg = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for f in sorted(pkg.rglob("*.py")):
        h.update(f.relative_to(pkg).as_posix().encode())
        h.update(f.read_bytes())
    return {"arm_testbed": __version__, "source_sha256": h.hexdigest()[:16],
            "mujoco": mujoco.__version__, "numpy": np.__version__, "numba": numba.__version__,
            "python": platform.python_version()}


@dataclass(frozen=True)
class SweepSpec:
    """A sweep as content: a worker needs nothing else (no shared filesystem)."""

    scenario_file: str  # the scenario's path on the client (messages only)
    scenario_bytes: bytes
    refs: tuple[tuple[str, str, bytes], ...]  # (key, path as the scenario writes it, bytes)
    controller_name: str
    controller_bytes: bytes
    overrides: tuple[tuple[str, object], ...]
    episodes: int
    seed: int
    duration_s: float
    sample_rates: bool
    l2_episodes: int
    engine: str  # "batched" | "episodes"
    unit_episodes: int
    n_grid: int
    period_s: float  # control period T_c (s)
    design_gamma: float | None
    code: tuple[tuple[str, str], ...]  # code_fingerprint() of the client
    # a plug-in controller (issue 14): its spec, arguments and file's bytes and SHA-256 as JSON
    # (arm_testbed.control.plugin.to_blob); controller_* then hold the scenario's controller
    # file, which gives the episode's settings
    plugin: bytes = b""
    # c_i of the certified ellipsoids ε(P1i, c_i) per mode (synthesis.ellipsoid.levels); None
    # without a certificate (a plug-in). inf: K_i = 0, the feedback never saturates
    certified_levels: tuple[float, ...] | None = None
    # the client's platform fields that can change a result (platform_fingerprint.RESULT_FIELDS:
    # machine, libc, python, numpy, numba, llvmlite, mujoco); a worker must match them
    platform: tuple[tuple[str, str], ...] = ()

    @functools.cached_property
    def sha256(self) -> str:
        """The sweep's identity: equal specs give equal statistics (names the cluster tasks)."""
        h = hashlib.sha256()
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            h.update(f.name.encode())
            if f.name == "refs":
                for key, ref, data in v:
                    h.update(f"{key}={ref}:{len(data)}".encode())
                    h.update(data)
            elif isinstance(v, bytes):
                h.update(len(v).to_bytes(8, "little"))
                h.update(v)
            else:
                h.update(json.dumps(v, sort_keys=True, default=repr).encode())
        return h.hexdigest()

    @property
    def n_units(self) -> int:
        return -(-self.episodes // self.unit_episodes)

    def unit_range(self, b: int) -> range:
        """Episode indices of work unit b."""
        a = b * self.unit_episodes
        return range(a, min(a + self.unit_episodes, self.episodes))


def make_spec(sc, params, overrides: dict, *, episodes: int, seed: int, duration_s: float,
              sample_rates: bool = False, l2_episodes: int = L2_EPISODES,
              engine: str = "batched", unit_episodes: int | None = None) -> SweepSpec:
    """The content spec of a sweep of ``sc`` with ``params`` (as loaded by load_setup).
    ``unit_episodes``: episodes per work unit (default: UNIT_EPISODES batched, CHUNK episodes);
    part of the sweep's identity, since the grid sums are added unit by unit."""
    if unit_episodes is None:
        unit_episodes = UNIT_EPISODES if engine == "batched" else CHUNK
    refs = []
    if sc.backend == "mujoco":
        written = tomllib.loads(sc.path.read_text(encoding="utf-8"))["scenario"]
        for key, path in (("model", sc.model_path), ("mode_table", sc.mode_table_path)):
            refs.append((key, str(written[key]), Path(path).read_bytes()))
    n_ticks = int(np.floor(duration_s / params.period_s + 1e-9))
    ctrl_file, blob = Path(params.path), b""
    if params.kind == "plugin":  # the plug-in travels as content; the settings file beside it
        from arm_testbed.control.plugin import settings_params, to_blob

        blob = to_blob(params)
        ctrl_file = Path(settings_params(sc).path)
    from arm_testbed.synthesis.ellipsoid import certificate

    cert = certificate(params, sc.system.torque_limit)
    return SweepSpec(
        scenario_file=str(sc.path), scenario_bytes=sc.path.read_bytes(), refs=tuple(refs),
        controller_name=ctrl_file.name, controller_bytes=ctrl_file.read_bytes(),
        plugin=blob,
        overrides=tuple(sorted(overrides.items())), episodes=episodes, seed=seed,
        duration_s=float(duration_s), sample_rates=bool(sample_rates), l2_episodes=l2_episodes,
        engine=engine, unit_episodes=int(unit_episodes),
        n_grid=(n_ticks + GRID_TICKS - 1) // GRID_TICKS, period_s=params.period_s,
        design_gamma=params.gamma, code=tuple(sorted(code_fingerprint().items())),
        certified_levels=None if cert is None else tuple(float(c) for c in cert[1]),
        platform=tuple(sorted(result_platform().items())))


def result_platform() -> dict[str, str]:
    """This process's platform fields that can change a result (platform_fingerprint)."""
    from arm_testbed import platform_fingerprint as pf

    return pf.result_fields(pf.fingerprint())


def _literal(text: str, ref: str, src: str, key: str) -> str:
    """The TOML string literal that writes ``ref`` in the scenario text (it must be unique)."""
    hits = [lit for lit in (json.dumps(ref), f"'{ref}'") if text.count(lit) == 1]
    if len(hits) != 1 or sum(text.count(lit) for lit in (json.dumps(ref), f"'{ref}'")) != 1:
        raise InputError(src, f"scenario.{key}", f"the absolute path {ref!r} must appear exactly "
                         "once, as a plain string, for the file to be shipped to a worker")
    return hits[0]


def check_portable(spec: SweepSpec) -> None:
    """Raise InputError unless the spec can be rebuilt from its content alone on a worker."""
    text = spec.scenario_bytes.decode("utf-8", errors="replace")
    for key, ref, data in spec.refs:
        if Path(ref).is_absolute():
            _literal(text, ref, spec.scenario_file, key)
        if key == "model" and b"file=" in data:
            raise InputError(ref, "file", "the MJCF references other files (include, mesh, "
                             "texture): a cluster sweep ships only the MJCF itself")


#: Setups rebuilt from specs' content in this process: sha256 -> [temp dir, sc, params, users].
_BUILT: OrderedDict[str, list] = OrderedDict()
_BUILT_LOCK = threading.Lock()
#: Setups kept for later units (a worker may serve several sweeps); in-use ones are never removed.
KEEP_SETUPS = 4


@contextmanager
def setup_from_spec(spec: SweepSpec):
    """``with setup_from_spec(spec) as (sc, params)``: the scenario and controller rebuilt from
    the spec's bytes in a temporary folder (the plant reads the MJCF from it), shared by the
    units of the same sweep that run in this process, on any thread."""
    key = spec.sha256
    with _BUILT_LOCK:
        entry = _BUILT.get(key)
        if entry is None:
            entry = _BUILT[key] = [*_build(spec), 0]
        _BUILT.move_to_end(key)
        entry[3] += 1
        for old in [k for k, e in _BUILT.items() if e[3] == 0][:max(0, len(_BUILT) - KEEP_SETUPS)]:
            _BUILT.pop(old)[0].cleanup()
    try:
        yield entry[1], entry[2]
    finally:
        with _BUILT_LOCK:
            entry[3] -= 1


def _build(spec: SweepSpec):
    tmp = tempfile.TemporaryDirectory(prefix="arm-testbed-unit-")
    root = Path(tmp.name)
    text = spec.scenario_bytes.decode("utf-8", errors="replace")
    # relative paths keep their place next to the scenario (deep enough for any "../")
    rel = [os.path.normpath(ref) for _, ref, _ in spec.refs if not Path(ref).is_absolute()]
    scen_dir = root.joinpath("s", *(["s"] * max([0] + [Path(r).parts.count("..") for r in rel])))
    for i, (key, ref, data) in enumerate(spec.refs):
        if Path(ref).is_absolute():
            target = root / "abs" / f"{i}_{Path(ref).name}"
            text = text.replace(_literal(text, ref, spec.scenario_file, key), json.dumps(str(target)))
        else:
            target = Path(os.path.normpath(scen_dir / ref))
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
    scen = scen_dir / Path(spec.scenario_file).name
    if not scen.suffix:
        scen = scen.with_suffix(".toml")
    scen.parent.mkdir(parents=True, exist_ok=True)
    original = spec.scenario_bytes.decode("utf-8", errors="replace")
    scen.write_bytes(spec.scenario_bytes if text == original else text.encode())
    ctrl = root / "controller" / spec.controller_name
    ctrl.parent.mkdir(parents=True, exist_ok=True)
    ctrl.write_bytes(spec.controller_bytes)
    try:
        sc, params = load_setup(str(scen), ctrl, dict(spec.overrides))
        if spec.plugin:  # issue 14: the plug-in rebuilt from its bytes, settings from ctrl
            from arm_testbed.control.plugin import from_blob

            sc = dataclasses.replace(sc, controller_path=ctrl)
            params = from_blob(spec.plugin, root / "plugin", sc.physics_dt_s)
    except BaseException:
        tmp.cleanup()
        raise
    return tmp, dataclasses.replace(sc, text=original), params


@dataclass
class UnitStats:
    """Mergeable statistics of one work unit (grid sums, per-episode scalars in order)."""

    sum_x2: np.ndarray  # Σ‖x(t_g)‖² over episodes alive at t_g
    sum_x4: np.ndarray
    count: np.ndarray  # episodes alive at t_g
    x_final: list[float]
    saturation: list[float]
    l2_gain: list[float]
    failures: list[dict]
    done: int = 0
    interrupted: bool = False
    arm_steps: int = 0
    batch: int = 0
    # per finished episode: left the certified set ε(P1i, c_i) at some tick (empty without a
    # certificate)
    left_certified: list[bool] = field(default_factory=list)


ChunkStats = UnitStats  # the name before the work unit was explicit


def episode_log_name(prefix: str, e: int) -> str:
    return f"{prefix}_ep{e:04d}"


def _logged_episode(sc, params, overrides, seed, duration, exo, should_stop, log,
                    keep: bool = False):
    """run_episode with its MCAP written exactly as `run` writes it (same telemetry path)."""
    from arm_testbed.telemetry.outputs import RunOutputs, Telemetry

    log_dir, name = log
    outputs = RunOutputs(log_dir, name, mcap=True, rrd=False)
    tel = Telemetry(outputs, sc=sc, params=params, seed=seed, duration_s=duration,
                    overrides=overrides, run_info={"scenario": sc.name, "seed": seed,
                                                   "controller": paths.portable(params.path),
                                                   "kind": params.kind, "sweep_log": name})
    try:
        res = run_episode(sc, params, seed=seed, duration_s=duration, exogenous=exo,
                          on_block=tel.on_block, on_start=tel.start, should_stop=should_stop,
                          keep_columns=keep)
        metrics = res.metrics
        tel.close(res, {**metrics, "status": res.stop_reason or "ok",
                        "stop_time_s": res.stop_time_s})
    finally:
        tel.abort()
    return res


def run_unit(spec: SweepSpec, batch_index: int, should_stop=worker_should_stop, *,
             nthread: int = 1) -> UnitStats:
    """Work unit ``batch_index`` of the sweep, rebuilt from the spec's content: a pure function
    of (spec, batch_index) unless ``should_stop`` ends it early (then ``interrupted``).
    ``nthread``: mujoco.rollout threads (speed only; the numbers do not depend on it)."""
    with setup_from_spec(spec) as (sc, params):
        return run_unit_on(sc, params, spec, batch_index, should_stop, nthread=nthread)


def run_unit_on(sc, params, spec: SweepSpec, batch_index: int, should_stop=None, *,
                nthread: int = 1) -> UnitStats:
    """Work unit ``batch_index`` with the scenario and controller already loaded."""
    stop = should_stop or (lambda: False)
    if spec.engine == "batched":
        return _batched_unit(sc, params, spec, batch_index, stop, nthread)
    return _episodes_unit(sc, params, spec, batch_index, stop)


def _episodes_unit(sc, params, spec: SweepSpec, b: int, should_stop) -> UnitStats:
    """One episode at a time; the L2 run of each episode from the zero initial state."""
    duration, n_grid = spec.duration_s, spec.n_grid
    zero = dataclasses.replace(
        sc, system=dataclasses.replace(sc.system, x0=np.zeros(sc.system.n),
                                       omega0=np.zeros(sc.system.r)))
    rho = sc.system.torque_limit
    from arm_testbed.synthesis import ellipsoid

    cert = ellipsoid.certificate(params, rho)
    st = UnitStats(np.zeros(n_grid), np.zeros(n_grid), np.zeros(n_grid, dtype=np.int64),
                   [], [], [], [], batch=b)
    for e in spec.unit_range(b):
        seed = episode_seed(spec.seed, e)
        exo = draw_exogenous(sc, seed, duration, sample_rates=spec.sample_rates)
        res = run_episode(sc, params, seed=seed, duration_s=duration, exogenous=exo,
                          should_stop=should_stop, keep_columns=True)
        z = run_episode(zero, params, seed=seed, duration_s=duration, exogenous=exo,
                        should_stop=should_stop, keep_columns=True)
        if "interrupted" in (res.stop_reason, z.stop_reason):
            st.interrupted = True
            break  # an interrupted episode is not counted at all
        st.done += 1
        c = res.columns
        x2 = row_squared_norms(c["x"])[::GRID_TICKS]
        m = min(len(x2), n_grid)
        st.sum_x2[:m] += x2[:m]
        st.sum_x4[:m] += x2[:m] ** 2
        st.count[:m] += 1
        if res.stop_reason is not None:
            st.failures.append({"episode": e, "seed": seed, "reason": res.stop_reason,
                                "t": res.stop_time_s})
            st.x_final.append(float("nan"))
        else:
            xn = row_norms(c["x"])
            final = c["t"] >= c["t"][-1] - FINAL_WINDOW_S + 1e-12
            st.x_final.append(float(xn[final].mean()))
        st.saturation.append(float(np.mean(np.abs(c["u"]) > rho)) if len(c["u"]) else 0.0)
        if cert is not None:
            st.left_certified.append(bool(len(c["x"])) and
                                     ellipsoid.ever_left(c["x"], c["mode"] - 1, *cert))
        zc = z.columns
        num = float(np.sum(zc["z"] ** 2))
        den = float(np.sum(zc["d1"] ** 2 + zc["d2"] ** 2 + zc["d3"] ** 2))
        st.l2_gain.append(float(np.sqrt(num / den)) if den > 0 and z.stop_reason is None
                          else float("nan"))
    return st


def _batched_unit(sc, params, spec: SweepSpec, b: int, stop, nthread: int) -> UnitStats:
    """The MuJoCo backend: the unit's episodes in lockstep (arm_testbed.sim.batch_episodes).

    The zero-initial-state runs of the L2-gain estimate (on the first ``l2_episodes`` paths of
    the sweep) ride in the same unit as extra rows, so they cost physics, not per-tick overhead."""
    from arm_testbed.sim.batch_episodes import run_batch

    idx = spec.unit_range(b)
    seeds = [episode_seed(spec.seed, i) for i in idx]
    exos = [draw_exogenous(sc, s, spec.duration_s, sample_rates=spec.sample_rates) for s in seeds]
    n_l2 = max(0, min(len(idx), spec.l2_episodes - idx.start))
    zero = np.r_[np.zeros(len(idx), dtype=bool), np.ones(n_l2, dtype=bool)]
    r = run_batch(sc, params, exos + exos[:n_l2], spec.duration_s, spec.n_grid, GRID_TICKS,
                  nthread=nthread, should_stop=stop, zero_start=zero)
    m = len(idx)
    l2 = [float("nan")] * m
    with np.errstate(invalid="ignore", divide="ignore"):
        g = np.sqrt(r.l2_num[m:] / r.l2_den[m:])
    l2[:n_l2] = [float("nan") if f or not ok else float(v)
                 for v, f, ok in zip(g, r.failed[m:], r.finished[m:], strict=True)]
    fails = [{"episode": i, "seed": seeds[j], "reason": r.stop_reason[j],
              "t": float(r.stop_time[j])} for j, i in enumerate(idx) if r.failed[j]]
    # a stopped unit: the per-episode numbers of the episodes that finished (the E‖x‖² sums
    # hold every episode up to where it ran: the summary says how many at each end)
    fin = r.finished[:m]
    return UnitStats(r.sum_x2, r.sum_x4, r.count, r.x_final[:m][fin].tolist(),
                     r.saturation[:m][fin].tolist(), [v for v, ok in zip(l2, fin, strict=True)
                                                      if ok], fails,
                     done=int(fin.sum()), interrupted=r.interrupted, arm_steps=r.arm_steps,
                     batch=b, left_certified=r.left_certified[:m][fin].tolist())


@dataclass
class SweepResult:
    episodes: int
    t_grid: np.ndarray
    ms_mean: np.ndarray
    ms_lo: np.ndarray
    ms_hi: np.ndarray
    x_final: np.ndarray
    saturation: np.ndarray
    l2_gain: np.ndarray
    failures: list[dict]
    design_gamma: float | None
    interrupted: bool = False
    arm_steps: int = 0
    path: str = "episodes"
    units: int = 0  # work units the sweep was cut into
    unit_episodes: int = 0
    left_certified: np.ndarray | None = None  # (episodes,) bool; None without a certificate
    certified_levels: tuple[float, ...] | None = None
    ms_count: np.ndarray | None = None  # episodes in E‖x(t)‖² at each grid point

    def summary(self) -> dict:
        def p95(a: np.ndarray) -> float | None:
            a = a[np.isfinite(a)]
            return float(np.percentile(a, 95)) if a.size else None

        xf = self.x_final[np.isfinite(self.x_final)]
        covered = np.isfinite(self.ms_mean)
        counts = self.ms_count if self.ms_count is not None else np.zeros(0, dtype=np.int64)
        return {
            "episodes": self.episodes,
            # E‖x(t)‖² averages the episodes that ran through t: all of them at t = 0 (those
            # stopped part-way by a signal too), the ones that got there at its last point
            "ms_episodes_at_start": int(counts[0]) if counts.size else 0,
            "ms_episodes_at_end": (int(counts[covered][-1]) if counts.size and covered.any()
                                   else 0),
            "ms_bound": (float(np.nanmax(self.ms_mean)) if np.isfinite(self.ms_mean).any()
                         else None),
            # the batched engine stops all episodes together: E‖x‖² then covers t ≤ this
            "ms_covers_until_s": (float(self.t_grid[np.isfinite(self.ms_mean)][-1])
                                  if np.isfinite(self.ms_mean).any() else None),
            "x_final_p95": p95(self.x_final),
            "x_final_median": float(np.median(xf)) if xf.size else None,
            "x_final_quantiles": ({f"p{q}": float(np.percentile(xf, q)) for q in (5, 25, 50, 75, 95)}
                                  if xf.size else None),
            "saturation_fraction_mean": (float(np.mean(self.saturation)) if self.saturation.size
                                         else None),  # None: stopped before any episode ended
            "l2_gain_p95": p95(self.l2_gain),
            "l2_gain_is_estimate": True,
            "design_gamma": self.design_gamma,
            # episodes from x(0) that ever left ε(P1i, c_i); None: no certificate (plug-in)
            # or no episode finished
            "left_certified_fraction": (float(np.mean(self.left_certified))
                                        if self.left_certified is not None
                                        and self.left_certified.size else None),
            # c_i per mode (None where K_i = 0: no level bounds it)
            "certified_levels": (None if self.certified_levels is None else
                                 [float(c) if np.isfinite(c) else None
                                  for c in self.certified_levels]),
            "failures": len(self.failures),
            "interrupted": self.interrupted,
            "arm_steps": self.arm_steps,
            "engine": self.path,
            "work_units": self.units,
            "unit_episodes": self.unit_episodes,
            "failure_list": self.failures[:20],
        }



class Merger:
    """Folds work units into the sweep's statistics in batch order, as they arrive in any
    order: a unit waits only until the ones before it are in, so memory holds the in-flight
    spread, not the whole sweep (the per-episode scalars are kept: a few floats each)."""

    def __init__(self, spec: SweepSpec) -> None:
        self.spec = spec
        n = spec.n_grid
        self.sum_x2, self.sum_x4 = np.zeros(n), np.zeros(n)
        self.count = np.zeros(n, dtype=np.int64)
        self.x_final: list[float] = []
        self.saturation: list[float] = []
        self.l2_gain: list[float] = []
        self.failures: list[dict] = []
        self.left_certified: list[bool] = []
        self.done = self.arm_steps = 0
        self.interrupted = False
        self.next = 0  # the batch to fold next
        self.waiting: dict[int, UnitStats] = {}
        self.batches: set[int] = set()

    def add(self, u: UnitStats) -> None:
        if u.batch in self.batches:
            raise ValueError(f"work unit {u.batch} merged twice")
        self.batches.add(u.batch)
        self.waiting[u.batch] = u
        while self.next in self.waiting:
            self._fold(self.waiting.pop(self.next))
            self.next += 1

    def _fold(self, r: UnitStats) -> None:
        self.sum_x2 += r.sum_x2
        self.sum_x4 += r.sum_x4
        self.count += r.count
        self.x_final += r.x_final
        self.saturation += r.saturation
        self.l2_gain += r.l2_gain
        self.failures += r.failures
        self.left_certified += r.left_certified
        self.done += r.done
        self.arm_steps += r.arm_steps
        self.interrupted |= r.interrupted

    def result(self, interrupted: bool = False) -> SweepResult:
        """The statistics; units still waiting (a stopped sweep's gaps) are folded in order."""
        for b in sorted(self.waiting):
            self._fold(self.waiting.pop(b))
        spec, count = self.spec, self.count
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = self.sum_x2 / count
            var = np.maximum(self.sum_x4 / count - mean**2, 0.0) * count / np.maximum(count - 1, 1)
            half = 1.96 * np.sqrt(var / count)
        t_grid = np.arange(spec.n_grid) * GRID_TICKS * spec.period_s
        return SweepResult(self.done, t_grid, mean, mean - half, mean + half,
                           np.array(self.x_final), np.array(self.saturation),
                           np.array(self.l2_gain), list(self.failures), spec.design_gamma,
                           interrupted=interrupted or self.interrupted or
                           len(self.batches) < spec.n_units,
                           arm_steps=self.arm_steps, path=spec.engine, units=spec.n_units,
                           unit_episodes=spec.unit_episodes,
                           left_certified=(None if spec.certified_levels is None else
                                           np.array(self.left_certified, dtype=bool)),
                           certified_levels=spec.certified_levels, ms_count=count.copy())


def merge(spec: SweepSpec, units: list[UnitStats], interrupted: bool = False) -> SweepResult:
    """Reduce the units in batch order (the same order whatever ran them, so the same sums)."""
    m = Merger(spec)
    for u in sorted(units, key=lambda u: u.batch):
        m.add(u)
    return m.result(interrupted)


def sweep(scenario_arg: str, controller, overrides: dict, *, episodes: int, seed: int,
          duration_s: float, sample_rates: bool = False, workers: int | None = None,
          progress=None, stop=None, log: tuple | None = None,
          l2_episodes: int = L2_EPISODES, engine: str = "auto", cluster: str | None = None,
          client=None, connect_timeout_s: float = 10.0, jobs: int | None = None,
          unit_episodes: int | None = None) -> SweepResult:
    """Run the sweep; ``stop`` (a StopFlag) ends it early with the episodes finished so far.

    ``log = (folder, prefix, k)`` writes the MCAP of the first k episodes (as `run` would).
    ``engine``: "batched" (MuJoCo episodes in lockstep through mujoco.rollout; the default on
    the MuJoCo backend), "episodes" (one episode at a time per worker process; the ODE
    backend's), or "auto".
    ``cluster`` (``local:N``, ``tcp://HOST:PORT``, ``slurm``, ``pbs``) or ``client`` (a
    ``distributed.Client``) runs the work units on Dask (arm_testbed.sim.cluster); without
    either, Dask is not imported. ``unit_episodes``: see make_spec.
    """
    sc, params = load_setup(scenario_arg, controller, overrides)
    plugin = params.kind == "plugin"  # a Python controller: episode by episode (issue 14)
    if plugin and params.instance is not None:
        workers = 1  # the API's ready object lives in this process only
        if cluster is not None or client is not None:
            raise InputError("--cluster", None, "a ready controller object cannot run on a "
                             "cluster; name it as a plug-in (file.py:ClassName)")
    if engine == "auto":
        engine = "batched" if sc.backend == "mujoco" and not plugin else "episodes"
    if engine == "batched" and sc.backend != "mujoco":
        raise ValueError("the batched engine needs the MuJoCo backend")
    if engine == "batched" and plugin:
        raise ValueError("the batched engine runs the built-in law; a plug-in runs per episode")
    spec = make_spec(sc, params, overrides, episodes=episodes, seed=seed, duration_s=duration_s,
                     sample_rates=sample_rates, l2_episodes=l2_episodes, engine=engine,
                     unit_episodes=unit_episodes)
    workers = workers or os.cpu_count() or 1
    stop = stop or (lambda: False)
    if log is not None:  # logged episodes first (the single-episode path, exactly as `run`):
        with interrupt.phase("episode logs"):  # a stopped sweep keeps the logs it began
            for e in range(min(log[2], episodes)):
                if stop():
                    break
                s = episode_seed(seed, e)
                exo = draw_exogenous(sc, s, duration_s, sample_rates=sample_rates)
                _logged_episode(sc, params, overrides, s, duration_s, exo, stop,
                                (log[0], episode_log_name(log[1], e)))
    if stop():
        return Merger(spec).result(interrupted=True)
    with interrupt.phase("sweep episodes"):
        merger = _run_units(sc, params, spec, workers, stop, progress, cluster, client,
                            connect_timeout_s, jobs)
    return merger.result(interrupted=stop())


def _run_units(sc, params, spec: SweepSpec, workers: int, stop, progress, cluster, client,
               connect_timeout_s: float, jobs: int | None) -> Merger:
    """The sweep's work units: on Dask, in this process, or on worker processes."""
    if cluster is not None or client is not None:
        from arm_testbed.sim import cluster as dask_cluster

        merger = dask_cluster.run_units(spec, address=cluster, client=client, progress=progress,
                                        stop=stop, connect_timeout_s=connect_timeout_s, jobs=jobs)
    elif spec.engine == "batched" or workers == 1 or spec.n_units == 1:
        merger = Merger(spec)
        for b in range(spec.n_units):
            u = run_unit_on(sc, params, spec, b, stop, nthread=workers)
            merger.add(u)
            if progress:
                progress(u.done)
            if u.interrupted or stop():
                break
    else:
        merger = _process_pool(spec, workers, stop, progress)
    return merger


def _process_pool(spec: SweepSpec, workers: int, stop, progress) -> Merger:
    """The episodes engine's units on worker processes, collected in batch order. A stop keeps
    the units that had finished and kills the workers (the running units are not waited for)."""
    from arm_testbed.sim.workers import in_order, kill, process_pool

    event = multiprocessing.get_context().Event()
    if hasattr(stop, "attach"):
        stop.attach(event)
    units = Merger(spec)
    with process_pool(min(workers, spec.n_units), event) as pool:
        futures = [pool.submit(run_unit, spec, b) for b in range(spec.n_units)]
        for f in in_order(futures, stop):  # in order: deterministic reduction
            u = f.result()
            units.add(u)
            if progress:
                progress(u.done)
        if stop():
            event.set()
            for f in futures:  # finished after the one the stop found running: kept too
                if f.done() and not f.cancelled() and f.exception() is None \
                        and f.result().batch not in units.batches:
                    units.add(f.result())
            kill(pool)
    return units
