"""Runs the bench rows: :data:`ROWS` maps each key of the table to the function that measures
it; :func:`run` runs some or all of them and returns a :class:`BenchResult`.

A new row is one function ``row(ctx: Context) -> BenchRow`` in the module of its subject (or a
new one), one entry in :data:`ROWS`, and its key in ``arm_testbed.flags.bench.KEYS`` (the
table's order, which the help text lists without importing this package).
"""

from __future__ import annotations

import dataclasses
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from pathlib import Path

from arm_testbed.experiments.bench import (
    episodes,
    floor,
    gymnasium_envs,
    log_size,
    memory,
    plugins,
    redraw,
    replay,
    startup,
    sweeps,
    synthesis,
)
from arm_testbed.experiments.bench.common import (
    FULL,
    QUICK,
    Context,
    log,
    machine_info,
    warm_bytecode,
)
from arm_testbed.experiments.bench.row import BenchResult, BenchRow, RowFailure
from arm_testbed.flags.bench import KEYS

#: Each row's key and the function that measures it (run in the order of KEYS).
ROWS: dict[str, Callable[[Context], BenchRow]] = {
    "episode_vs_physics": episodes.episode_vs_physics,
    "episode_vs_ode": episodes.episode_vs_ode,
    "telemetry_overhead": episodes.telemetry_overhead,
    "log_bytes_per_sim_s": log_size.log_bytes_per_sim_s,
    "montecarlo_vs_rollout": sweeps.montecarlo_vs_rollout,
    "montecarlo_vs_serial": sweeps.montecarlo_vs_serial,
    "sweep_thread_scaling": sweeps.sweep_thread_scaling,
    "sweep_physics_floor": floor.sweep_physics_floor,
    "physics_thread_scaling": floor.physics_thread_scaling,
    "synth_scaling": synthesis.synth_scaling,
    "memory": sweeps.memory,
    "memory_long_run": memory.memory_long_run,
    "memory_replay": memory.memory_replay,
    "replay_vs_run": replay.replay_vs_run,
    "cluster_vs_local": sweeps.cluster_vs_local,
    "cli_help_s": startup.cli_help_s,
    "startup_s": startup.startup_s,
    "main_job_vs_episode": startup.main_job_vs_episode,
    "figures_vs_run_figure": redraw.figures_vs_run_figure,
    "plugin_tick_overhead_us": plugins.plugin_tick_overhead_us,
    "gym_vs_inverted_pendulum": gymnasium_envs.gym_vs_inverted_pendulum,
    "gym_vector_steps_per_s": gymnasium_envs.gym_vector_steps_per_s,
}


def _measure(key: str, ctx: Context) -> BenchRow | RowFailure:
    """One row; a row that raises is reported as failed, the others still run."""
    k0 = time.perf_counter()
    try:
        row = ROWS[key](ctx)
    except Exception as exc:
        traceback.print_exc(file=sys.stderr)
        row = RowFailure(key, f"{type(exc).__name__}: {exc}")
    log(f"{key}: done in {time.perf_counter() - k0:.1f} s")
    return row


def run(keys: list[str] | None = None, quick: bool = False) -> BenchResult:
    """Measure the rows in ``keys`` (default: all), in the table's order, at the full sizes or
    (``quick``) the smoke test's."""
    from arm_testbed.platform_fingerprint import fingerprint

    wanted = set(keys or KEYS)
    sizes = QUICK if quick else FULL
    result = BenchResult(machine=machine_info(), platform=fingerprint(), quick=quick,
                         sizes=dataclasses.asdict(sizes))
    t0 = time.perf_counter()
    stale = warm_bytecode()  # the start-up rows time what a user's second start does
    if stale:
        log(f"wrote the bytecode of {stale} module(s) first")
    with tempfile.TemporaryDirectory(prefix="arm-bench-") as tmp:
        ctx = Context(sizes, quick, Path(tmp))
        for key in KEYS:
            if key in wanted:
                result.rows[key] = _measure(key, ctx)
    result.wall_s = time.perf_counter() - t0
    return result
