"""Rows of the physics floor under the sweep: ``sweep_physics_floor`` (the batched engine's
time per control tick against bare ``mj_step`` per tick of the same model through the same
compiled ctypes path, and ``mujoco.rollout`` per tick) and ``physics_thread_scaling`` (bare
``mj_step`` on 1 and on 2 threads at once: the ceiling of ``sweep_thread_scaling``).

Times are per control tick of Example 2 (1 kHz control, 2 kHz physics: a tick is
``steps_per_tick`` = 2 arm-steps), on one thread unless a row says otherwise; best of
``sizes.repeats`` interleaved samples, every sample in the JSON. The one-thread times are CPU
seconds of the process (``time.process_time``: nothing else runs in it meanwhile), which a
shared machine's other load disturbs far less than wall time; the two-thread row is wall time."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
from numba import njit

from arm_testbed.experiments.bench.common import SCENARIO, SEED, Context, log, ratio
from arm_testbed.experiments.bench.row import BenchRow
from arm_testbed.plant.mj_ctypes import mj_step

#: The clock of the one-thread samples: CPU seconds of this process.
CLOCK = time.process_time


@njit(nogil=True, cache=True)
def bare_ticks(m: int, d: int, ticks: int, steps_per_tick: int) -> None:
    """``mj_step(m, d)`` × ``ticks`` × ``steps_per_tick`` from compiled code (the kernel's own
    path into libmujoco, sim/kernel.py), without the GIL; ``m``/``d`` are the ``mjModel*`` /
    ``mjData*`` addresses."""
    for _ in range(ticks * steps_per_tick):
        mj_step(m, d)


def _setup():
    from arm_testbed.harness import setup as runner
    from arm_testbed.sim.episode import control_ticks

    sc, params = runner.load_setup(SCENARIO, None)
    return sc, params, control_ticks


def _bare_data(physics, sc):
    """A fresh MjData at x0 in mode 1, and its (model, data) addresses."""
    d = physics.fresh_data()
    physics.reset(np.asarray(sc.system.x0, dtype=float), 0, d)
    dptr, mptr = physics.addresses(d)
    return d, int(mptr[0]), int(dptr)


def _bare_s(physics, sc, ticks: int, spt: int) -> float:
    """CPU seconds of :func:`bare_ticks` over ``ticks`` ticks on this thread."""
    d, m, dp = _bare_data(physics, sc)
    t0 = CLOCK()
    bare_ticks(m, dp, ticks, spt)
    s = CLOCK() - t0
    del d
    return s


def _kernel_s(sc, params, physics, exo, n_ticks: int, law, inputs) -> tuple[float, float]:
    """One episode of the batched engine's kernel on this thread: (CPU seconds inside the compiled
    block calls alone, CPU seconds of the whole episode as the engine runs it: blocks, exogenous
    draws, statistics, bookkeeping)."""
    from arm_testbed.sim.batch_episodes import _run_one
    from arm_testbed.sim.episode import BLOCK_S, KernelEpisode
    from arm_testbed.sim.episode_stats import EpisodeStats
    from arm_testbed.sim.metrics import SETTLED_FROM_S
    from arm_testbed.sim.montecarlo import GRID_TICKS
    from arm_testbed.synthesis import ellipsoid

    B = max(1, int(round(BLOCK_S / params.period_s)))
    rho = sc.system.torque_limit
    d = physics.fresh_data()
    # the kernel alone: only the compiled block calls are timed
    ep = KernelEpisode(sc, params, physics, exo, n_ticks, B, data=d, law=law, inputs=inputs)
    ep.warmup()
    inside = 0.0
    for k in range(0, n_ticks, B):
        k1 = min(k + B, n_ticks)
        ep.prepare_block(k, k1)
        t0 = CLOCK()
        ep.run_block(k, k1)
        inside += CLOCK() - t0
    # the same episode as the engine runs it (sim/batch_episodes.py), set-up included
    t0 = CLOCK()
    ep = KernelEpisode(sc, params, physics, exo, n_ticks, B, data=d, law=law, inputs=inputs)
    n_grid = (n_ticks + GRID_TICKS - 1) // GRID_TICKS
    stats = EpisodeStats(rho, SETTLED_FROM_S, n_grid=n_grid, grid_ticks=GRID_TICKS, l2=True,
                         track=sc.reference.posed)
    _run_one(ep, n_ticks, B, stats, lambda: False, False, ellipsoid.certificate(params, rho))
    whole = CLOCK() - t0
    return inside, whole


def _rollout_s(physics, sc, ticks: int, spt: int) -> float:
    """CPU seconds of ``mujoco.rollout`` of one arm over ``ticks * spt`` steps on one thread
    (held control, the state and sensors returned each step, as the rollout baseline of
    ``montecarlo_vs_rollout`` runs it)."""
    import mujoco
    from mujoco import rollout

    m = physics.arm.models[0]
    d = physics.fresh_data()
    physics.reset(np.asarray(sc.system.x0, dtype=float), 0, d)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    cspec = mujoco.mjtState.mjSTATE_CTRL | mujoco.mjtState.mjSTATE_QFRC_APPLIED
    s0 = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, s0, spec)
    nstep = ticks * spt
    control = np.zeros((1, nstep, mujoco.mj_stateSize(m, cspec)))
    control[..., 0] = 0.5 * sc.system.torque_limit
    out = np.empty((1, nstep, s0.size))
    sens = np.empty((1, nstep, m.nsensordata))
    with rollout.Rollout(nthread=1) as r:
        r.rollout([m], [d], s0[None, :], control[:, :10], control_spec=cspec,
                  skip_checks=True, nstep=10, state=out[:, :10], sensordata=sens[:, :10])
        t0 = CLOCK()
        r.rollout([m], [d], s0[None, :], control, control_spec=cspec, skip_checks=True,
                  nstep=nstep, state=out, sensordata=sens)
        return CLOCK() - t0


def floor_samples(ctx: Context) -> dict:
    """Interleaved samples of the kernel, the whole engine, bare mj_step and mujoco.rollout
    per tick on one thread, and of bare mj_step on 1 and 2 threads at once; made once."""
    return ctx.cached("floor", lambda: _floor(ctx))


def _floor(ctx: Context) -> dict:
    from arm_testbed.control.law import CompositeController
    from arm_testbed.plant.matched import MatchedInputs
    from arm_testbed.plant.mujoco_arm import ArmPhysics
    from arm_testbed.sim.episode import draw_exogenous
    from arm_testbed.sim.montecarlo import episode_seeds

    z = ctx.sizes
    sc, params, control_ticks = _setup()
    spt, n_ticks = control_ticks(sc, params, z.scaling_s)
    physics = ArmPhysics(sc)
    law = CompositeController(params, sc.system)
    inputs = MatchedInputs(sc, params.period_s)
    exo = draw_exogenous(sc, episode_seeds(SEED, 1)[0], z.scaling_s)
    _bare_s(physics, sc, 10, spt)  # compile / load
    _kernel_s(sc, params, physics, exo, 10, law, inputs)
    s: dict[str, list[float]] = {k: [] for k in ("kernel", "engine", "bare", "rollout",
                                                 "bare_1", "bare_2")}
    for k in range(z.repeats):
        log(f"physics floor {k + 1}/{z.repeats}: {n_ticks} ticks of the kernel, bare mj_step "
            "and mujoco.rollout on one thread; bare mj_step on 1 and 2 threads")
        inside, whole = _kernel_s(sc, params, physics, exo, n_ticks, law, inputs)
        s["kernel"].append(inside)
        s["engine"].append(whole)
        s["bare"].append(_bare_s(physics, sc, n_ticks, spt))
        s["rollout"].append(_rollout_s(physics, sc, n_ticks, spt))
        # bare physics on 1 thread, then the same work on 2 threads at once (half each)
        s["bare_1"].append(_bare_wall_s(physics, sc, 2 * n_ticks, spt))
        s["bare_2"].append(_two_threads_s(physics, sc, n_ticks, spt))
    return {"ticks": n_ticks, "steps_per_tick": spt, "samples": s,
            "best": {k: min(v) for k, v in s.items()}}


def _bare_wall_s(physics, sc, ticks: int, spt: int) -> float:
    """Wall seconds of :func:`bare_ticks` over ``ticks`` ticks on this thread."""
    d, m, dp = _bare_data(physics, sc)
    t0 = time.perf_counter()
    bare_ticks(m, dp, ticks, spt)
    s = time.perf_counter() - t0
    del d
    return s


def _two_threads_s(physics, sc, ticks: int, spt: int) -> float:
    """Wall seconds of :func:`bare_ticks` over ``ticks`` ticks on each of 2 threads at once."""
    a, b = _bare_data(physics, sc), _bare_data(physics, sc)
    go = threading.Barrier(3)

    def work(md):
        go.wait()
        bare_ticks(md[1], md[2], ticks, spt)

    ts = [threading.Thread(target=work, args=(md,)) for md in (a, b)]
    for t in ts:
        t.start()
    go.wait()
    t0 = time.perf_counter()
    for t in ts:
        t.join()
    return time.perf_counter() - t0


def sweep_physics_floor(ctx: Context) -> BenchRow:
    """The batched engine's time per tick on one thread against bare mj_step per tick."""
    f = floor_samples(ctx)
    b, n, spt = f["best"], f["ticks"], f["steps_per_tick"]
    us = {k: 1e6 * v / n for k, v in b.items() if k in ("kernel", "engine", "bare", "rollout")}
    r = ratio(us["engine"], us["bare"])
    return BenchRow(
        "sweep_physics_floor", value=r, target=1.0, met=r <= 1.0,
        measured=f"the sweep's engine {us['engine']:.3g} us/tick (its compiled kernel "
                 f"{us['kernel']:.3g} us/tick)",
        baseline=f"bare mj_step x {spt} per tick {us['bare']:.3g} us/tick (mujoco.rollout "
                 f"{us['rollout']:.3g} us/tick)",
        target_text="reported (the floor of montecarlo_vs_rollout: 1.0 is physics alone)",
        note="one thread, one Example-2 episode, CPU time; left_us_per_tick: what is not physics, "
             "split into the kernel's law, inputs, sensing and row (kernel - bare) and the "
             "engine's exogenous draws, statistics and bookkeeping (engine - kernel)",
        details={
            "ticks": n, "steps_per_tick": spt,
            "engine_us_per_tick": us["engine"], "kernel_us_per_tick": us["kernel"],
            "bare_mj_step_us_per_tick": us["bare"], "rollout_us_per_tick": us["rollout"],
            "left_us_per_tick": {"total": us["engine"] - us["bare"],
                                 "law_inputs_row": us["kernel"] - us["bare"],
                                 "draws_stats_bookkeeping": us["engine"] - us["kernel"]},
            "samples_s": {k: v for k, v in f["samples"].items()
                          if k in ("kernel", "engine", "bare", "rollout")},
        })


def physics_thread_scaling(ctx: Context) -> BenchRow:
    """Bare mj_step on 1 thread against the same steps split over 2 threads at once."""
    f = floor_samples(ctx)
    b = f["best"]
    r = ratio(b["bare_1"], b["bare_2"])
    return BenchRow(
        "physics_thread_scaling", value=r, target=1.8, met=r >= 1.8,
        measured=f"2 threads {b['bare_2']:.3g} s", baseline=f"1 thread {b['bare_1']:.3g} s",
        target_text="reported (the ceiling of sweep_thread_scaling: physics alone)",
        note="bare mj_step from compiled code without the GIL, 2 x ticks on one thread "
             "against ticks on each of 2 threads; on a shared machine the second core may be "
             "busy with other work",
        details={"ticks_per_thread": f["ticks"], "one_thread_s": b["bare_1"],
                 "two_threads_s": b["bare_2"], "cores_usable": len(os.sched_getaffinity(0)),
                 "samples": {"one_thread_s": f["samples"]["bare_1"],
                             "two_threads_s": f["samples"]["bare_2"]}})

