"""Monte Carlo over mode paths (and, optionally, over completions of the unknown rates).

Two engines, one set of statistics:
- **batched** (the MuJoCo arm): batches of up to 1000 episodes in lockstep — the compiled
  controller and plant inputs over arrays (E, ·), the arms stepped by mujoco.rollout on
  ``workers`` threads (arm_testbed.sim.batch_episodes);
- **episodes** (the ODE backend): one episode at a time in ``workers`` processes, in fixed
  chunks of 4.

Statistics are streamed: running sums on a decimated time grid and a few scalars per episode,
never per-episode traces. Batches and chunks are fixed-size and reduced in order, so the same
seed gives the same numbers whatever the number of threads or processes.

Estimates:
- E‖x(t)‖² with a 95 % normal confidence band (mean-square boundedness of the paper);
- x_final (mean ‖x‖ over the last 5 s) per episode: its distribution and 95th percentile;
- saturation fraction (ticks with |u| > ρ);
- an *empirical* L2 gain sqrt(∫zᵀz dt / ∫(d1² + d2² + d3²) dt) per episode, from the zero
  initial state (x = 0, ω = 0) on the same mode path: an estimate, not a certificate — compare
  it with the design γ, which bounds it only when the H∞ assumptions hold.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from arm_testbed.commands.runner import load_setup
from arm_testbed.interrupt import ignore_signals_in_worker, worker_should_stop
from arm_testbed.sim.episode import draw_exogenous, run_episode
from arm_testbed.sim.metrics import FINAL_WINDOW_S

#: Episodes per work unit; fixed so that results do not depend on the number of workers.
CHUNK = 4
#: E‖x‖² is kept every GRID_TICKS control ticks (10 ms at T_c = 1 ms).
GRID_TICKS = 10


def episode_seeds(seed: int, n: int) -> list[int]:
    """Independent per-episode seeds spawned from the sweep's seed."""
    return [int(c.generate_state(1)[0]) for c in np.random.SeedSequence(seed).spawn(n)]


@dataclass
class ChunkStats:
    sum_x2: np.ndarray  # Σ‖x(t_g)‖² over episodes alive at t_g
    sum_x4: np.ndarray
    count: np.ndarray  # episodes alive at t_g
    x_final: list[float]
    saturation: list[float]
    l2_gain: list[float]
    failures: list[dict]
    done: int = 0
    interrupted: bool = False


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
                                                   "controller": str(params.path),
                                                   "kind": params.kind, "sweep_log": name})
    try:
        res = run_episode(sc, params, seed=seed, duration_s=duration, exogenous=exo,
                          on_block=tel.on_block, should_stop=should_stop, keep_columns=keep)
        metrics = res.metrics
        tel.close(res, {**metrics, "status": res.stop_reason or "ok",
                        "stop_time_s": res.stop_time_s})
    finally:
        tel.abort()
    return res


def _chunk(job: tuple, should_stop=worker_should_stop) -> ChunkStats:
    (scenario_arg, controller, overrides, seeds, indices, duration, sample_rates, n_grid,
     log) = job
    sc, params = load_setup(scenario_arg, controller, overrides)
    zero = dataclasses.replace(
        sc, system=dataclasses.replace(sc.system, x0=np.zeros(sc.system.n),
                                       omega0=np.zeros(sc.system.r)))
    rho = sc.system.torque_limit
    st = ChunkStats(np.zeros(n_grid), np.zeros(n_grid), np.zeros(n_grid, dtype=np.int64),
                    [], [], [], [])
    for e, seed in zip(indices, seeds, strict=True):
        exo = draw_exogenous(sc, seed, duration, sample_rates=sample_rates)
        if log is not None and e < log[2]:
            res = _logged_episode(sc, params, overrides, seed, duration, exo, should_stop,
                                  (log[0], episode_log_name(log[1], e)), keep=True)
        else:
            res = run_episode(sc, params, seed=seed, duration_s=duration, exogenous=exo,
                              should_stop=should_stop, keep_columns=True)
        z = run_episode(zero, params, seed=seed, duration_s=duration, exogenous=exo,
                        should_stop=should_stop, keep_columns=True)
        if "interrupted" in (res.stop_reason, z.stop_reason):
            st.interrupted = True
            break  # an interrupted episode is not counted at all
        st.done += 1
        c = res.columns
        x2 = np.einsum("ki,ki->k", c["x"], c["x"])[::GRID_TICKS]
        m = min(len(x2), n_grid)
        st.sum_x2[:m] += x2[:m]
        st.sum_x4[:m] += x2[:m] ** 2
        st.count[:m] += 1
        if res.stop_reason is not None:
            st.failures.append({"episode": e, "seed": seed, "reason": res.stop_reason,
                                "t": res.stop_time_s})
            st.x_final.append(float("nan"))
        else:
            xn = np.linalg.norm(c["x"], axis=1)
            final = c["t"] >= c["t"][-1] - FINAL_WINDOW_S + 1e-12
            st.x_final.append(float(xn[final].mean()))
        st.saturation.append(float(np.mean(np.abs(c["u"]) > rho)) if len(c["u"]) else 0.0)
        zc = z.columns
        num = float(np.sum(zc["z"] ** 2))
        den = float(np.sum(zc["d1"] ** 2 + zc["d2"] ** 2 + zc["d3"] ** 2))
        st.l2_gain.append(float(np.sqrt(num / den)) if den > 0 and z.stop_reason is None
                          else float("nan"))
    return st


#: Episodes stepped in lockstep per batch on the MuJoCo backend (fixed, so that results do
#: not depend on the number of threads).
BATCH = 1000
#: Zero-initial-state episodes run for the empirical L2 gain (the first ones of the sweep).
L2_EPISODES = 100


def _batched(sc, params, seeds, duration, sample_rates, n_grid, threads, stop, progress,
             l2_episodes):
    """The MuJoCo backend: batches of episodes through mujoco.rollout (arm_testbed.sim.batch_episodes).

    The zero-initial-state runs of the L2-gain estimate (on the first ``l2_episodes`` paths)
    ride in the same batches as extra rows, so they cost physics, not per-tick overhead."""
    from arm_testbed.sim.batch_episodes import run_batch

    results: list[ChunkStats] = []
    arm_steps = 0
    for a in range(0, len(seeds), BATCH):
        idx = list(range(a, min(a + BATCH, len(seeds))))
        exos = [draw_exogenous(sc, seeds[i], duration, sample_rates=sample_rates) for i in idx]
        n_l2 = max(0, min(len(idx), l2_episodes - a))
        zero = np.r_[np.zeros(len(idx), dtype=bool), np.ones(n_l2, dtype=bool)]
        b = run_batch(sc, params, exos + exos[:n_l2], duration, n_grid, GRID_TICKS,
                      nthread=threads, should_stop=stop, zero_start=zero)
        arm_steps += b.arm_steps
        m = len(idx)
        l2 = [float("nan")] * m
        with np.errstate(invalid="ignore", divide="ignore"):
            g = np.sqrt(b.l2_num[m:] / b.l2_den[m:])
        l2[:n_l2] = [float("nan") if f else float(v) for v, f in zip(g, b.failed[m:], strict=True)]
        fails = [{"episode": i, "seed": seeds[i], "reason": b.stop_reason[j],
                  "t": float(b.stop_time[j])} for j, i in enumerate(idx) if b.failed[j]]
        done = 0 if b.interrupted else m
        results.append(ChunkStats(b.sum_x2, b.sum_x4, b.count,
                                  [] if b.interrupted else b.x_final[:m].tolist(),
                                  [] if b.interrupted else b.saturation[:m].tolist(),
                                  [] if b.interrupted else l2, fails, done=done,
                                  interrupted=b.interrupted))
        if progress:
            progress(done)
        if b.interrupted:
            break
    return results, arm_steps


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

    def summary(self) -> dict:
        def p95(a: np.ndarray) -> float | None:
            a = a[np.isfinite(a)]
            return float(np.percentile(a, 95)) if a.size else None

        xf = self.x_final[np.isfinite(self.x_final)]
        return {
            "episodes": self.episodes,
            "ms_bound": (float(np.nanmax(self.ms_mean)) if np.isfinite(self.ms_mean).any()
                         else None),
            # the batched engine stops all episodes together: E‖x‖² then covers t ≤ this
            "ms_covers_until_s": (float(self.t_grid[np.isfinite(self.ms_mean)][-1])
                                  if np.isfinite(self.ms_mean).any() else None),
            "x_final_p95": p95(self.x_final),
            "x_final_median": float(np.median(xf)) if xf.size else None,
            "x_final_quantiles": ({f"p{q}": float(np.percentile(xf, q)) for q in (5, 25, 50, 75, 95)}
                                  if xf.size else None),
            "saturation_fraction_mean": float(np.mean(self.saturation)),
            "l2_gain_p95": p95(self.l2_gain),
            "l2_gain_is_estimate": True,
            "design_gamma": self.design_gamma,
            "failures": len(self.failures),
            "interrupted": self.interrupted,
            "arm_steps": self.arm_steps,
            "engine": self.path,
            "failure_list": self.failures[:20],
        }


def sweep(scenario_arg: str, controller, overrides: dict, *, episodes: int, seed: int,
          duration_s: float, sample_rates: bool = False, workers: int | None = None,
          progress=None, stop=None, log: tuple | None = None,
          l2_episodes: int = L2_EPISODES, engine: str = "auto") -> SweepResult:
    """Run the sweep; ``stop`` (a StopFlag) ends it early with the episodes finished so far.

    ``log = (folder, prefix, k)`` writes the MCAP of the first k episodes (as `run` would).
    ``engine``: "batched" (MuJoCo episodes in lockstep through mujoco.rollout; the default on
    the MuJoCo backend), "episodes" (one episode at a time per worker process; the ODE
    backend's), or "auto".
    """
    sc, params = load_setup(scenario_arg, controller, overrides)
    n_ticks = int(np.floor(duration_s / params.period_s + 1e-9))
    n_grid = (n_ticks + GRID_TICKS - 1) // GRID_TICKS
    seeds = episode_seeds(seed, episodes)
    jobs = []
    for a in range(0, episodes, CHUNK):
        idx = list(range(a, min(a + CHUNK, episodes)))
        jobs.append((scenario_arg, controller, overrides, [seeds[i] for i in idx], idx,
                     duration_s, sample_rates, n_grid, log))
    workers = workers or os.cpu_count() or 1
    stop = stop or (lambda: False)
    results: list[ChunkStats] = []
    arm_steps = 0
    if engine == "auto":
        engine = "batched" if sc.backend == "mujoco" else "episodes"
    if engine == "batched" and sc.backend != "mujoco":
        raise ValueError("the batched engine needs the MuJoCo backend")
    if engine == "batched":
        results, arm_steps = _batched(sc, params, seeds, duration_s, sample_rates, n_grid,
                                      workers, stop, progress, l2_episodes)
        if log is not None:  # logged episodes: the single-episode path, exactly as `run`
            for e in range(min(log[2], episodes)):
                exo = draw_exogenous(sc, seeds[e], duration_s, sample_rates=sample_rates)
                _logged_episode(sc, params, overrides, seeds[e], duration_s, exo, stop,
                                (log[0], episode_log_name(log[1], e)))
    elif workers == 1 or len(jobs) == 1:
        for j in jobs:
            results.append(_chunk(j, should_stop=stop))
            if progress:
                progress(results[-1].done)
            if stop():
                break
    else:
        event = multiprocessing.get_context().Event()
        if hasattr(stop, "attach"):
            stop.attach(event)
        with ProcessPoolExecutor(max_workers=min(workers, len(jobs)),
                                 initializer=ignore_signals_in_worker, initargs=(event,)) as pool:
            futures = [pool.submit(_chunk, j) for j in jobs]
            for f in futures:  # in order: deterministic reduction
                if stop():
                    event.set()
                results.append(f.result())
                if progress:
                    progress(results[-1].done)
            pool.shutdown(cancel_futures=True)
    sum_x2 = np.zeros(n_grid)
    sum_x4 = np.zeros(n_grid)
    count = np.zeros(n_grid, dtype=np.int64)
    xf, sat, l2, fails = [], [], [], []
    for r in results:
        sum_x2 += r.sum_x2
        sum_x4 += r.sum_x4
        count += r.count
        xf += r.x_final
        sat += r.saturation
        l2 += r.l2_gain
        fails += r.failures
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = sum_x2 / count
        var = np.maximum(sum_x4 / count - mean**2, 0.0) * count / np.maximum(count - 1, 1)
        half = 1.96 * np.sqrt(var / count)
    t_grid = np.arange(n_grid) * GRID_TICKS * params.period_s
    done = sum(r.done for r in results)
    return SweepResult(done, t_grid, mean, mean - half, mean + half, np.array(xf),
                       np.array(sat), np.array(l2), fails, params.gamma,
                       interrupted=any(r.interrupted for r in results) or stop(),
                       arm_steps=arm_steps, path=engine)
