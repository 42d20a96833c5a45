"""The baselines the sweep rows are compared with: ``mujoco.rollout`` of the same arm-steps
open loop on all cores, and the single-episode path (``run_episode``) timed serially."""

from __future__ import annotations

import math
import os
import time

import numpy as np

from arm_testbed.experiments.bench.common import SCENARIO, SEED, arm_models, log


def rollout_baseline(arm_steps: int, budget_s: float, nstep_block: int = 1000,
                     batch: int = 1000) -> dict:
    """``mujoco.rollout`` of ``arm_steps`` arm-steps on all cores, in blocks of
    ``batch`` arms × ``nstep_block`` steps (bounded memory), each block continuing from the
    last; past ``budget_s`` the remaining blocks are extrapolated per arm-step."""
    import mujoco
    from mujoco import rollout

    from arm_testbed.model import scenario

    sc = scenario.load(SCENARIO)
    models = arm_models()
    threads = os.cpu_count() or 1
    batch = max(1, min(batch, arm_steps // nstep_block or 1))
    nstep = min(nstep_block, max(1, arm_steps // batch))
    mlist = [models[i % len(models)] for i in range(batch)]  # all modes, same size signature
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    cspec = mujoco.mjtState.mjSTATE_CTRL | mujoco.mjtState.mjSTATE_QFRC_APPLIED
    m0 = models[0]
    nstate, nctrl = mujoco.mj_stateSize(m0, spec), mujoco.mj_stateSize(m0, cspec)
    d = mujoco.MjData(m0)
    d.qpos[0], d.qvel[0] = sc.system.x0
    s0 = np.empty(nstate)
    mujoco.mj_getState(m0, d, s0, spec)
    state0 = np.tile(s0, (batch, 1))
    rng = np.random.default_rng(0)
    rho = sc.system.torque_limit
    control = np.empty((batch, nstep, nctrl))
    control[..., 0] = rng.uniform(-1.2 * rho, 1.2 * rho, (batch, 1))  # held, saturating sometimes
    control[..., 1] = 0.1 * np.sin(np.linspace(0, 2 * np.pi, nstep))[None, :]
    out = np.empty((batch, nstep, nstate))
    sens = np.empty((batch, nstep, m0.nsensordata))
    blocks = max(1, math.ceil(arm_steps / (batch * nstep)))
    datas = [mujoco.MjData(m0) for _ in range(threads)]
    log(f"rollout baseline: {blocks} block(s) of {batch} arms x {nstep} steps on "
         f"{threads} threads")
    done = 0
    elapsed = 0.0
    with rollout.Rollout(nthread=threads) as r:
        for _ in range(blocks):
            t0 = time.perf_counter()
            r.rollout(mlist, datas, state0, control, control_spec=cspec, skip_checks=True,
                      nstep=nstep, state=out, sensordata=sens)
            elapsed += time.perf_counter() - t0
            done += batch * nstep
            state0 = np.ascontiguousarray(out[:, -1, :])
            if elapsed > budget_s:
                break
    per = elapsed / done
    return {"seconds": per * arm_steps, "us_per_step": 1e6 * per, "threads": threads,
            "steps_run": done, "extrapolated": done < arm_steps}


def serial_baseline(episodes: int, duration_s: float, budget_s: float) -> dict:
    """Time ``episodes`` single episodes through ``run_episode`` (the sweep's seeds); when the
    first shows that all of them would overrun ``budget_s``, the others run a shorter horizon
    (the time per arm-step is what is extrapolated)."""
    from arm_testbed.harness import setup as runner
    from arm_testbed.sim.episode import run_episode
    from arm_testbed.sim.montecarlo import episode_seeds

    sc, params = runner.load_setup(SCENARIO, None)
    seeds = episode_seeds(SEED, episodes)
    dt = sc.physics_dt_s
    durations, times = [], []
    dur = duration_s
    log(f"serial baseline: {episodes} episodes through run_episode (budget {budget_s:g} s)")
    for k, seed in enumerate(seeds):
        t0 = time.perf_counter()
        run_episode(sc, params, seed=seed, duration_s=dur)
        times.append(time.perf_counter() - t0)
        durations.append(dur)
        if k == 0 and episodes > 1:
            left = budget_s - times[0]
            per_s = times[0] / dur
            if per_s * dur * (episodes - 1) > left:
                dur = max(params.period_s * 10, left / (episodes - 1) / per_s)
                dur = math.floor(dur / params.period_s) * params.period_s
    steps = sum(round(d / dt) for d in durations)
    total = sum(times)
    return {"episodes": episodes, "durations_s": durations, "seconds": total,
            "s_per_arm_step": total / steps, "dt": dt}


def durations_text(sb: dict) -> str:
    """The serial baseline's horizons in words."""
    d = sb["durations_s"]
    if len(set(d)) == 1:
        return f"{d[0]:g} s each"
    return f"{d[0]:g} s, then {len(d) - 1} x {d[-1]:g} s"
