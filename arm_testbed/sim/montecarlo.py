"""Monte Carlo over mode paths (and, optionally, over completions of the unknown rates).

The work unit is explicit: a sweep is a :class:`SweepSpec` (everything it depends on, as
content: the scenario, mode table, MJCF and controller files' bytes, the overrides, the horizon,
the seed, the options) cut into fixed batches of episodes. :func:`run_unit` runs one batch and
returns its mergeable :class:`UnitStats`; :func:`merge` reduces them in batch order into a
:class:`SweepResult`. The partition and the reduction order are fixed by the spec alone, so the
numbers do not depend on where the units ran: in this process (the default), on a process pool
(the ODE backend) or on a Dask cluster (:mod:`arm_testbed.sim.cluster`, ``--cluster``).

Two engines, one set of statistics:
- **batched** (the MuJoCo arm): a unit of ``UNIT_EPISODES`` episodes through
  :func:`arm_testbed.sim.batch_episodes.run_batch`, whole episodes on ``workers`` threads
  (the compiled kernel and the block's statistics without the GIL);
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
  controller, which has no certificate;
- with a ``[reference]``, track_err_rms per episode; with ``[limits]``, limit_violations,
  limit_violation_max_rad and time_at_limit_s per episode (a failed one's too), from the same
  per-episode accumulator as a single run's (sim/episode_stats.py).
"""

from __future__ import annotations

import multiprocessing
import os

from arm_testbed import interrupt
from arm_testbed.errors import InputError
from arm_testbed.sim.episode import draw_exogenous
from arm_testbed.sim.sweep_spec import (  # noqa: F401  (the sweep's names, in one place)
    CHUNK,
    GRID_TICKS,
    KEEP_SETUPS,
    L2_EPISODES,
    UNIT_EPISODES,
    SweepSpec,
    check_portable,
    code_fingerprint,
    episode_log_name,
    episode_seed,
    episode_seeds,
    make_spec,
    result_platform,
    same_content,
    setup_from_spec,
)
from arm_testbed.sim.sweep_stats import Merger, SweepResult, UnitStats, merge  # noqa: F401
from arm_testbed.sim.sweep_units import run_unit, run_unit_on  # noqa: F401


def sweep(scenario_arg, controller, overrides: dict, **kw) -> SweepResult:
    """:func:`run_sweep` of a scenario name or path and a controller argument (as
    :func:`arm_testbed.control.resolve.resolve_controller` takes it)."""
    from arm_testbed.control.resolve import resolve_controller
    from arm_testbed.model import scenario

    sc = scenario.load(scenario_arg)
    return run_sweep(sc, resolve_controller(sc, controller, overrides), overrides, **kw)


def run_sweep(sc, params, overrides: dict, *, episodes: int, seed: int,
              duration_s: float, sample_rates: bool = False, workers: int | None = None,
              progress=None, stop=None, log_episodes: int = 0, log_episode=None,
              l2_episodes: int = L2_EPISODES, engine: str = "auto", cluster: str | None = None,
              client=None, connect_timeout_s: float = 10.0, jobs: int | None = None,
              unit_episodes: int | None = None, disturbance=None) -> SweepResult:
    """Run the sweep of the loaded scenario ``sc`` with ``params`` (ControllerParams or a
    PluginSpec); ``stop`` (a StopFlag) ends it early with the episodes finished so far.

    ``log_episode(e, seed, exogenous, stop)`` runs episode e of the first ``log_episodes``
    with its log (the harness writes it as `run` would), before the sweep's units.
    ``engine``: "batched" (MuJoCo episodes on threads through the compiled kernel; the default
    on the MuJoCo backend), "episodes" (one episode at a time per worker process; the ODE
    backend's), or "auto".
    ``cluster`` (``local:N``, ``tcp://HOST:PORT``, ``slurm``, ``pbs``) or ``client`` (a
    ``distributed.Client``) runs the work units on Dask (arm_testbed.sim.cluster); without
    either, Dask is not imported. ``unit_episodes``: see make_spec.
    ``disturbance``: a disturbance plug-in (plant/disturbance_plugin.py: a DisturbanceSpec, or an
    object with ``reset``/``torque``), a fresh instance per episode: it runs on the episodes
    engine (the batched one cannot call Python per tick); its code travels in the spec.
    """
    if disturbance is not None:
        from arm_testbed.plant.disturbance_plugin import DisturbanceSpec, from_instance

        if not isinstance(disturbance, DisturbanceSpec):
            disturbance = from_instance(disturbance)
    if disturbance is not None and disturbance.instance is not None:
        workers = 1  # the API's ready object lives in this process only
        if cluster is not None or client is not None:
            raise InputError("--cluster", None, "a ready disturbance object cannot run on a "
                             "cluster; name it as a plug-in (--disturbance file.py:ClassName)")
    plugin = params.is_plugin  # a Python controller: episode by episode
    if plugin and params.instance is not None:
        workers = 1  # the API's ready object lives in this process only
        if cluster is not None or client is not None:
            raise InputError("--cluster", None, "a ready controller object cannot run on a "
                             "cluster; name it as a plug-in (file.py:ClassName)")
    randomized = getattr(sc, "randomize", None) is not None  # a plant per episode
    disturbed = disturbance is not None  # a Python call per tick: episode by episode
    if disturbed and sc.backend != "mujoco":  # before any unit leaves this process
        raise InputError(str(sc.path), "backend", "a Python controller or disturbance needs "
                         "the MuJoCo arm")
    if engine == "auto":
        engine = ("batched" if sc.backend == "mujoco" and not plugin and not randomized
                  and not disturbed else "episodes")
    if engine == "batched" and disturbed:
        raise ValueError("the batched engine cannot call a disturbance plug-in per tick; it "
                         "runs per episode (engine='episodes')")
    if engine == "batched" and randomized:
        raise ValueError("the batched engine steps one plant for all episodes; a randomised "
                         "plant (randomize) runs per episode (engine='episodes')")
    if engine == "batched" and sc.backend != "mujoco":
        raise ValueError("the batched engine needs the MuJoCo backend")
    if engine == "batched" and plugin:
        raise ValueError("the batched engine runs the built-in law; a plug-in runs per episode")
    spec = make_spec(sc, params, overrides, episodes=episodes, seed=seed, duration_s=duration_s,
                     sample_rates=sample_rates, l2_episodes=l2_episodes, engine=engine,
                     unit_episodes=unit_episodes,
                     disturbance=disturbance)
    workers = workers or os.cpu_count() or 1
    if cluster is not None or client is not None or (
            engine == "episodes" and workers > 1 and spec.n_units > 1):
        _require_rebuildable(sc, spec)  # the units leave this process: they rebuild from text
    stop = stop or (lambda: False)
    if log_episode is not None:  # logged episodes first (the single-episode path, as `run`):
        with interrupt.phase("episode logs"):  # a stopped sweep keeps the logs it began
            for e in range(min(log_episodes, episodes)):
                if stop():
                    break
                s = episode_seed(seed, e)
                exo = draw_exogenous(sc, s, duration_s, sample_rates=sample_rates)
                log_episode(e, s, exo, stop)
    if stop():
        return Merger(spec).result(interrupted=True)
    with interrupt.phase("sweep episodes"):
        merger = _run_units(sc, params, spec, workers, stop, progress, cluster, client,
                            connect_timeout_s, jobs, disturbance)
    return merger.result(interrupted=stop())


def _require_rebuildable(sc, spec: SweepSpec) -> None:
    """Raise InputError when the scenario was changed in memory: units on other processes
    rebuild it from its text (``Scenario.text``) and would silently run the file's."""
    with setup_from_spec(spec) as (built, _):
        if not same_content(sc, built):
            raise InputError(str(sc.path), None, "the scenario was changed in memory, not in "
                             "its text: work units on other processes rebuild it from the "
                             "text; run in this process (workers=1) or write the change to "
                             "the file")


def _run_units(sc, params, spec: SweepSpec, workers: int, stop, progress, cluster, client,
               connect_timeout_s: float, jobs: int | None, disturbance=None) -> Merger:
    """The sweep's work units: on Dask, in this process, or on worker processes."""
    if cluster is not None or client is not None:
        from arm_testbed.sim import cluster as dask_cluster

        merger = dask_cluster.run_units(spec, address=cluster, client=client, progress=progress,
                                        stop=stop, connect_timeout_s=connect_timeout_s, jobs=jobs)
    elif spec.engine == "batched" or workers == 1 or spec.n_units == 1:
        merger = Merger(spec)
        for b in range(spec.n_units):
            u = run_unit_on(sc, params, spec, b, stop, nthread=workers,
                            disturbance=disturbance)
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
