"""A sweep's work units: unit b of a spec run by one of two engines, the batched one (MuJoCo
episodes in lockstep, :mod:`arm_testbed.sim.batch_episodes`) or one episode at a time (the ODE
backend, a plug-in), each returning its mergeable :class:`~arm_testbed.sim.sweep_stats.UnitStats`."""

from __future__ import annotations

import dataclasses

import numpy as np

from arm_testbed.interrupt import worker_should_stop
from arm_testbed.model import randomize
from arm_testbed.sim.episode import draw_exogenous, run_episode
from arm_testbed.sim.sweep_spec import GRID_TICKS, SweepSpec, built_from_spec, episode_seed
from arm_testbed.sim.sweep_stats import UnitStats


def run_unit(spec: SweepSpec, batch_index: int, should_stop=worker_should_stop, *,
             nthread: int = 1) -> UnitStats:
    """Work unit ``batch_index`` of the sweep, rebuilt from the spec's content: a pure function
    of (spec, batch_index) unless ``should_stop`` ends it early (then ``interrupted``).
    ``nthread``: mujoco.rollout threads (speed only; the numbers do not depend on it)."""
    with built_from_spec(spec) as (sc, params, disturbance):
        return run_unit_on(sc, params, spec, batch_index, should_stop, nthread=nthread,
                           disturbance=disturbance)


def run_unit_on(sc, params, spec: SweepSpec, batch_index: int, should_stop=None, *,
                nthread: int = 1, disturbance=None) -> UnitStats:
    """Work unit ``batch_index`` with the scenario and controller already loaded;
    ``disturbance``: the sweep's disturbance plug-in (a DisturbanceSpec), loaded here too."""
    stop = should_stop or (lambda: False)
    if spec.engine == "batched":
        if disturbance is not None:
            raise ValueError("the batched engine cannot call a disturbance plug-in per tick; "
                             "it runs per episode (engine='episodes')")
        return _batched_unit(sc, params, spec, batch_index, stop, nthread)
    return _episodes_unit(sc, params, spec, batch_index, stop, disturbance)


def _episodes_unit(sc, params, spec: SweepSpec, b: int, should_stop,
                   disturbance=None) -> UnitStats:
    """One episode at a time; the L2 run of each episode from the zero initial state. A
    disturbance plug-in: a fresh instance for each of the two runs, ``reset`` with the
    episode's seed and the run's x(0)."""
    duration, n_grid = spec.duration_s, spec.n_grid
    rho = sc.system.torque_limit
    from arm_testbed.synthesis import ellipsoid

    cert = ellipsoid.certificate(params, rho)
    st = UnitStats.empty(n_grid, batch=b, track=sc.reference.posed, limits=sc.limits.posed)
    for e in spec.unit_range(b):
        seed = episode_seed(spec.seed, e)
        true = randomize.episode_plant(sc, seed)  # sc itself unless randomised
        zero = dataclasses.replace(
            true, system=dataclasses.replace(true.system, x0=np.zeros(true.system.n),
                                             omega0=np.zeros(true.system.r)))
        exo = draw_exogenous(true, seed, duration, sample_rates=spec.sample_rates)
        res = run_episode(true, params, seed=seed, duration_s=duration, exogenous=exo,
                          should_stop=should_stop, keep_columns=True, disturbance=disturbance)
        z = run_episode(zero, params, seed=seed, duration_s=duration, exogenous=exo,
                        should_stop=should_stop, keep_columns=True, disturbance=disturbance)
        if "interrupted" in (res.stop_reason, z.stop_reason):
            st.interrupted = True
            break  # an interrupted episode is not counted at all
        st.add_episode(e, seed, res, z, rho, cert, true.limits)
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
    track = None if r.track_err_rms is None else r.track_err_rms[:m][fin].tolist()
    lim = None if r.limits is None else {k: v[:m][fin].tolist() for k, v in r.limits.items()}
    return UnitStats(r.sum_x2, r.sum_x4, r.count, r.x_final[:m][fin].tolist(),
                     r.saturation[:m][fin].tolist(), [v for v, ok in zip(l2, fin, strict=True)
                                                      if ok], fails,
                     done=int(fin.sum()), interrupted=r.interrupted, arm_steps=r.arm_steps,
                     batch=b, left_certified=r.left_certified[:m][fin].tolist(),
                     track_err_rms=track, limits=lim)


