"""One episode with its telemetry: the run flow that ``arm-testbed run``, ``simulate()``, a
sweep's episode logs and the Gymnasium env's recording share.

Gain check (:func:`check_gains`) → run info (:class:`~arm_testbed.harness.run_info.RunInfo`)
→ :func:`run_one`: the telemetry (:class:`arm_testbed.telemetry.outputs.Telemetry`) opened on
the caller's :class:`~arm_testbed.telemetry.outputs.RunOutputs`, the episode
(:func:`arm_testbed.sim.episode.run_episode`), the summary, the files closed (or kept as
readable ``.part`` files when anything fails). Claiming the outputs' names and checking the
size estimate stay with the caller, which knows when it may refuse.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass

from arm_testbed import interrupt
from arm_testbed.harness.run_info import RunInfo
from arm_testbed.harness.setup import Setup
from arm_testbed.sim.metrics import SETTLED_FROM_S


@dataclass(frozen=True)
class RunOptions:
    """How one episode runs (not what it computes, except ``settled_from_s``).

    Attributes
    ----------
    should_stop : callable, optional
        Returns True to stop at the next block (status ``interrupted``).
    keep_columns : bool
        Keep every row in ``result.columns`` (memory grows with the horizon).
    settled_from_s : float
        Start of the settled window of the ``*_settled`` metrics (s).
    spawn : bool
        Stream to a spawned Rerun viewer.
    exogenous : Exogenous, optional
        The episode's drawn mode path and rates (default: drawn from the setup's seed).
    open_at_start : bool
        Open the log files before the episode's clock starts (``run``); False opens them with
        the first block (``simulate()``).
    estimate : dict, optional
        The size estimate, the summary's ``estimate`` key.
    phases : bool
        Name the closing phase (``closing the logs``) for the interrupted message (a command).
    log_stride : int
        Control ticks per logged tick (telemetry/log_rate.py; 1: every tick).
    """

    should_stop: Callable[[], bool] | None = None
    keep_columns: bool = False
    settled_from_s: float = SETTLED_FROM_S
    spawn: bool = False
    exogenous: object | None = None
    open_at_start: bool = True
    estimate: dict | None = None
    phases: bool = False
    log_stride: int = 1


@dataclass
class RunReport:
    """One episode's outcome.

    Attributes
    ----------
    info : RunInfo
    result : EpisodeResult
        The episode (metrics, recorder, stop).
    summary : dict
        ``run --json`` (without ``png``): the run info, metrics, status, timing, stages, the
        estimate and the files written (``mcap``, ``rrd``: None where off).
    """

    info: RunInfo
    result: object
    summary: dict


def check_gains(setup: Setup, allow_unverified: bool) -> dict:
    """The gain checker's verdict (:func:`arm_testbed.synthesis.gainguard.require_verified`).

    Parameters
    ----------
    setup : Setup
    allow_unverified : bool
        Run gains the checker rejects (recorded in the log).
    """
    from arm_testbed.synthesis import gainguard

    return gainguard.require_verified(setup.scenario, setup.params, allow_unverified)


def episode_summary(info: RunInfo | dict, result, sc) -> dict:
    """`run --json` without the file paths and the size estimate: the run's keys, its metrics,
    status, timing and the scenario's physical stages.

    Parameters
    ----------
    info : RunInfo or dict
    result : EpisodeResult
    sc : Scenario
    """
    metrics = result.metrics  # streamed over the blocks (sim/metrics.py)
    simulated = result.recorder.rows * result.control_dt_s
    return {
        **(info.as_dict() if isinstance(info, RunInfo) else info),
        **metrics,
        "status": result.stop_reason or "ok",
        "stop_time_s": result.stop_time_s,
        "wall_s": result.wall_s,
        "realtime_factor": simulated / result.wall_s if result.wall_s > 0 else None,
        # the scenario's physical stages ([sensing], [actuation], [mode_observation])
        "stages": {"sensing": dataclasses.asdict(sc.sensing),
                   "actuation": dataclasses.asdict(sc.actuation),
                   "mode_observation": dataclasses.asdict(sc.mode_observation)},
    }


def open_telemetry(setup: Setup, outputs, info: RunInfo, *, params=None, spawn: bool = False,
                   log_stride: int = 1):
    """The run's :class:`~arm_testbed.telemetry.outputs.Telemetry` on ``outputs``.

    Parameters
    ----------
    setup : Setup
    outputs : RunOutputs
        The files to write (checked and claimed by the caller).
    info : RunInfo
        Written into the log's ``arm_testbed.run`` metadata.
    params : optional
        What the log records as the controller, instead of the setup's (a Gymnasium agent).
    spawn : bool
        Stream to a spawned Rerun viewer.
    log_stride : int
        Control ticks per logged tick (telemetry/log_rate.py; 1: every tick).
    """
    from arm_testbed.startup_gc import paused
    from arm_testbed.telemetry.outputs import Telemetry

    with paused():  # the writers' imports (Rerun's: ~10^5 long-lived objects)
        return Telemetry(outputs, sc=setup.scenario, params=setup.params if params is None else params,
                         seed=setup.seed, duration_s=setup.duration_s,
                         overrides=setup.overrides, run_info=info.as_dict(), spawn=spawn,
                         log_stride=log_stride)


def close_telemetry(telemetry, info: RunInfo, result, sc, estimate: dict | None = None) -> dict:
    """The run's summary, with the files finished (``telemetry.close``) and their paths added;
    the telemetry is aborted in any case (readable ``.part`` files when closing failed).

    Parameters
    ----------
    telemetry : Telemetry or None
        None: no files (``mcap`` and ``rrd`` None).
    info : RunInfo
    result : EpisodeResult
    sc : Scenario
    estimate : dict, optional
        The size estimate (the summary's ``estimate`` key).
    """
    try:
        summary = episode_summary(info, result, sc)
        if estimate is not None:
            summary["estimate"] = estimate
        summary.update(telemetry.close(result, summary) if telemetry is not None
                       else {"mcap": None, "rrd": None})
    finally:
        if telemetry is not None:
            telemetry.abort()  # no-op after close; otherwise keeps readable .part files
    return summary


def run_one(setup: Setup, outputs, options: RunOptions, info: RunInfo) -> RunReport:
    """Run one episode of ``setup``, logged to ``outputs``.

    Parameters
    ----------
    setup : Setup
        Scenario, law, seed, horizon (s), overrides.
    outputs : RunOutputs or None
        The files to write, checked and claimed by the caller (None: no files).
    options : RunOptions
    info : RunInfo
        The run's description (:meth:`RunInfo.of`), written into the log.

    Returns
    -------
    RunReport
    """
    from arm_testbed.sim.episode import draw_exogenous, run_episode

    telemetry = None
    try:
        if outputs is not None:
            telemetry = open_telemetry(setup, outputs, info, spawn=options.spawn,
                                       log_stride=options.log_stride)
        sc = setup.scenario
        seed = sc.seed if setup.seed is None else setup.seed
        duration = sc.duration_s if setup.duration_s is None else setup.duration_s
        exo = options.exogenous
        if exo is None:  # a huge path is sampled in chunks: a signal acts between them
            with interrupt.chunk_checks("sampling the mode path") as between_chunks:
                exo = draw_exogenous(sc, seed, duration, between_chunks=between_chunks)
        result = run_episode(
            sc, setup.params, seed=seed, duration_s=duration, exogenous=exo,
            on_block=telemetry.on_block if telemetry is not None else None,
            on_start=telemetry.start if telemetry is not None and options.open_at_start
            else None,
            should_stop=options.should_stop, keep_columns=options.keep_columns,
            settled_from_s=options.settled_from_s, disturbance=setup.disturbance)
        with interrupt.phase("closing the logs") if options.phases else nullcontext():
            summary = close_telemetry(telemetry, info, result, setup.scenario, options.estimate)
    finally:
        if telemetry is not None:
            telemetry.abort()
    return RunReport(info, result, summary)


def size_estimate(setup: Setup, *, mcap: bool, rrd: bool, out_dir, force: bool,
                  keep_columns: bool, source: str = "simulate()", key: str = "duration_s"):
    """The run's size estimate (disk, memory; :mod:`arm_testbed.sim.budget`), refused
    (InputError naming ``source`` and ``key``) when it cannot fit, unless ``force``.

    Parameters
    ----------
    setup : Setup
    mcap, rrd : bool
        Which files are written.
    out_dir : Path or None
        Their folder (its free space).
    force : bool
    keep_columns : bool
        Every row kept in memory.
    """
    import numpy as np

    from arm_testbed.model import markov
    from arm_testbed.sim import budget

    sc, sized = setup.scenario, setup.settings()
    system = sc.system
    generator = system.true_rates if system.true_rates is not None else markov.complete(
        system.rates, np.random.default_rng(setup.seed))
    e = budget.estimate(sc, sized, setup.duration_s, generator, mcap=mcap, rrd=rrd,
                        out_dir=out_dir, keep_columns=keep_columns)
    budget.require_feasible(e, sized.period_s, force=force, source=source, key=key)
    return e
