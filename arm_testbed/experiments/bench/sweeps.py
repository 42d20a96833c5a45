"""Rows of the Monte Carlo sweep: ``montecarlo_vs_rollout``, ``montecarlo_vs_serial``,
``memory`` (peak RSS of the large sweep against a small one), ``sweep_thread_scaling`` and
``cluster_vs_local``."""

from __future__ import annotations

import math
import os
import time

from arm_testbed.experiments.bench.baselines import (
    durations_text,
    rollout_baseline,
    serial_baseline,
)
from arm_testbed.experiments.bench.common import (
    SCENARIO,
    SEED,
    Context,
    log,
    measured_child,
    ratio,
)
from arm_testbed.experiments.bench.row import BenchRow


def _sweep_argv(episodes: int, duration: float, out) -> list[str]:
    return ["sweep", "--scenario", SCENARIO, "--episodes", str(episodes), "--duration",
            f"{duration:g}", "--seed", str(SEED), "--json", "--out", str(out)]


def _sweep_child(ctx: Context, episodes: int, duration: float, tag: str) -> dict:
    out = ctx.tmp / f"sweep_{tag}"
    out.mkdir(parents=True, exist_ok=True)
    log(f"sweep of {episodes} episodes x {duration:g} s in a child process")
    child, wall, rc = measured_child(out / "child.json", _sweep_argv(episodes, duration, out))
    if rc != 0 or child["rc"] is None:
        raise RuntimeError(f"sweep child ({episodes} episodes) exited with {rc}")
    if child["rc"] != 0:
        raise RuntimeError(f"arm-testbed sweep exited with {child['rc']}")
    child["process_wall_s"] = wall
    return child


def sweeps(ctx: Context) -> dict:
    """The small and the large sweep, each in a measured child process; made once."""
    z = ctx.sizes
    return ctx.cached("sweeps", lambda: {
        "small": _sweep_child(ctx, z.memory_small, z.sweep_s, "small"),
        "big": _sweep_child(ctx, z.sweep_episodes, z.sweep_s, "big")})


def _arm_steps(summary: dict, episodes: int, duration: float) -> tuple[int, str]:
    from arm_testbed.model import scenario

    per = int(round(duration / scenario.load(SCENARIO).physics_dt_s))
    if summary.get("arm_steps") is not None:
        return int(summary["arm_steps"]), "sweep summary arm_steps"
    if summary.get("l2_episodes") is not None:
        return (episodes + int(summary["l2_episodes"])) * per, "episodes + l2_episodes"
    return 2 * episodes * per, "assumed: every episode plus its zero-initial-state L2 twin"


def sweep_work(ctx: Context) -> dict:
    """The large sweep's episodes, arm-steps and wall time."""
    big = sweeps(ctx)["big"]
    s = big["summary"]
    eps = int(s.get("episodes", ctx.sizes.sweep_episodes))
    steps, source = _arm_steps(s, eps, ctx.sizes.sweep_s)
    return {"episodes": eps, "arm_steps": steps, "arm_steps_source": source,
            "engine": s.get("engine"),
            "wall_s": float(s["wall_s"]), "process_wall_s": big["process_wall_s"]}


def montecarlo_vs_rollout(ctx: Context) -> BenchRow:
    """The sweep against ``mujoco.rollout`` of as many arm-steps on all cores."""
    z = ctx.sizes
    w = sweep_work(ctx)
    rb = ctx.cached("rollout", lambda: rollout_baseline(w["arm_steps"], z.rollout_budget_s))
    r = ratio(w["wall_s"], rb["seconds"])
    return BenchRow(
        "montecarlo_vs_rollout", value=r, target=1.0, met=r <= 1.0,
        measured=f"sweep {w['episodes']} x {z.sweep_s:g} s: {w['wall_s']:.3g} s",
        baseline=f"mujoco.rollout {w['arm_steps']:.3g} arm-steps on {rb['threads']} "
                 f"threads: {rb['seconds']:.3g} s" + (" (extrapolated)" if rb["extrapolated"]
                                                      else ""),
        target_text="<= 1.0",
        note="sweep_wall_s is the sweep command's wall_s (the sweep alone, without "
             "interpreter start and figure)",
        details={
            "episodes": w["episodes"], "episode_s": z.sweep_s, "arm_steps": w["arm_steps"],
            "arm_steps_source": w["arm_steps_source"], "engine": w["engine"],
            "sweep_wall_s": w["wall_s"], "sweep_process_wall_s": w["process_wall_s"],
            "sweep_us_per_arm_step": 1e6 * w["wall_s"] / w["arm_steps"],
            "rollout_s": rb["seconds"], "rollout_us_per_arm_step": rb["us_per_step"],
            "rollout_threads": rb["threads"], "rollout_extrapolated": rb["extrapolated"],
            "rollout_steps_run": rb["steps_run"],
        })


def montecarlo_vs_serial(ctx: Context) -> BenchRow:
    """The sweep against serial ``run_episode`` calls, extrapolated per arm-step."""
    z = ctx.sizes
    w = sweep_work(ctx)
    sb = ctx.cached("serial", lambda: serial_baseline(z.serial_episodes, z.sweep_s,
                                                      z.serial_budget_s))
    serial = sb["s_per_arm_step"] * w["arm_steps"]
    speedup = ratio(serial, w["wall_s"])
    per_episode = sb["s_per_arm_step"] * z.sweep_s / sb["dt"]
    return BenchRow(
        "montecarlo_vs_serial", value=speedup, target=10.0, met=speedup >= 10.0,
        measured=f"sweep {w['wall_s']:.3g} s",
        baseline=f"serial run_episode, {sb['episodes']} episodes ({durations_text(sb)}) timed, "
                 f"extrapolated to the sweep's arm-steps: {serial:.3g} s",
        target_text=">= 10x faster (ratio = serial / sweep)",
        note="serial_equivalent_s = serial time per arm-step x the sweep's arm-steps "
             "(its L2-gain episodes included); serial_episodes_only_s counts the episodes alone",
        details={
            "episodes": w["episodes"], "sweep_wall_s": w["wall_s"], "arm_steps": w["arm_steps"],
            "serial_equivalent_s": serial,
            "serial_episodes_timed": sb["episodes"], "serial_episode_s": sb["durations_s"][-1],
            "serial_durations_s": sb["durations_s"],
            "serial_timed_s": sb["seconds"], "serial_per_episode_s": per_episode,
            "serial_episodes_only_s": per_episode * w["episodes"], "speedup": speedup,
        })


def memory(ctx: Context) -> BenchRow:
    """Peak RSS of the large sweep against that of the small one."""
    z = ctx.sizes
    sw = sweeps(ctx)
    small, big = sw["small"], sw["big"]
    r = ratio(big["tree_peak_kb"], small["tree_peak_kb"])
    mb = 1.0 / 1024
    return BenchRow(
        "memory", value=r, target=1.5, met=r <= 1.5,
        measured=f"{z.sweep_episodes} episodes: {big['tree_peak_kb'] * mb:.0f} MB",
        baseline=f"{z.memory_small} episodes: {small['tree_peak_kb'] * mb:.0f} MB",
        target_text="<= 1.5",
        note="peak RSS: the larger of the sweep process's ru_maxrss and the summed RSS "
             "of it and its workers sampled every 20 ms (sampled_peak_mb); rss_at_start_mb: "
             "the child interpreter before the sweep command is imported; ru_maxrss "
             "values are per process (children: the largest)",
        details={
            "episodes_small": z.memory_small, "episodes_big": z.sweep_episodes,
            "episode_s": z.sweep_s,
            "peak_rss_small_mb": small["tree_peak_kb"] * mb,
            "peak_rss_big_mb": big["tree_peak_kb"] * mb,
            "rss_at_start_mb": {"small": small["rss_start_kb"] * mb,
                                "big": big["rss_start_kb"] * mb},
            "sampled_peak_mb": {"small": small["sampled_peak_kb"] * mb,
                                "big": big["sampled_peak_kb"] * mb},
            "ru_maxrss_small_mb": {"self": small["ru_self_kb"] * mb,
                                   "children": small["ru_children_kb"] * mb},
            "ru_maxrss_big_mb": {"self": big["ru_self_kb"] * mb,
                                 "children": big["ru_children_kb"] * mb},
        })


def sweep_thread_scaling(ctx: Context) -> BenchRow:
    """The same episodes through run_batch (the episode kernel on a thread pool) on 1 and on 2
    threads, in process, interleaved; results must be identical."""
    from arm_testbed.harness import setup as runner
    from arm_testbed.sim.batch_episodes import run_batch
    from arm_testbed.sim.episode import draw_exogenous
    from arm_testbed.sim.montecarlo import GRID_TICKS, episode_seeds

    z = ctx.sizes
    sc, params = runner.load_setup(SCENARIO, None)
    exos = [draw_exogenous(sc, s, z.scaling_s) for s in episode_seeds(SEED, z.scaling_episodes)]
    n_ticks = int(math.floor(z.scaling_s / params.period_s + 1e-9))
    n_grid = (n_ticks + GRID_TICKS - 1) // GRID_TICKS
    run_batch(sc, params, exos[:1], 0.1, 10, GRID_TICKS, nthread=2)  # compile / load
    times: dict[int, list[float]] = {1: [], 2: []}
    cpu: dict[int, list[float]] = {1: [], 2: []}  # CPU seconds of the process in each sample
    sums = {}
    for _ in range(z.repeats):
        for nthread in (1, 2):
            log(f"sweep_thread_scaling: {z.scaling_episodes} episodes x {z.scaling_s:g} s "
                f"on {nthread} thread(s)")
            t0, c0 = time.perf_counter(), time.process_time()
            b = run_batch(sc, params, exos, z.scaling_s, n_grid, GRID_TICKS, nthread=nthread)
            times[nthread].append(time.perf_counter() - t0)
            cpu[nthread].append(time.process_time() - c0)
            sums[nthread] = b.sum_x2.tobytes() + b.l2_num.tobytes()
    t1, t2 = min(times[1]), min(times[2])
    i2 = times[2].index(t2)
    r = ratio(t1, t2)
    return BenchRow(
        "sweep_thread_scaling", value=r, target=1.8, met=r >= 1.8,
        measured=f"2 threads {t2:.3g} s", baseline=f"1 thread {t1:.3g} s",
        target_text=">= 1.8 (ratio = 1 thread / 2 threads)",
        note="the sweep's engine (arm_testbed.sim.batch_episodes.run_batch): whole episodes "
             "per thread, one MjData and one nogil kernel call and one nogil statistics call "
             "per block; on a shared machine the second core may be busy with other work: "
             "two_threads_cpu_per_wall near 2 says both cores ran it (physics_thread_scaling "
             "is the same for bare mj_step)",
        details={
            "episodes": z.scaling_episodes, "episode_s": z.scaling_s,
            "one_thread_s": t1, "two_threads_s": t2, "cores_usable": len(os.sched_getaffinity(0)),
            "identical_results": sums[1] == sums[2],
            "two_threads_cpu_per_wall": ratio(cpu[2][i2], t2),
            "samples": {"one_thread_s": times[1], "two_threads_s": times[2],
                        "one_thread_cpu_s": cpu[1], "two_threads_cpu_s": cpu[2]},
        })


def cluster_vs_local(ctx: Context) -> BenchRow:
    """The large sweep on ``--cluster local:2`` against the local threaded one (the "big"
    sweep of the rows above: same episodes, same seed, same work units)."""
    z = ctx.sizes
    local = sweeps(ctx)["big"]
    out = ctx.tmp / "sweep_cluster"
    out.mkdir(parents=True, exist_ok=True)
    log(f"sweep of {z.sweep_episodes} episodes x {z.sweep_s:g} s on --cluster local:2 in a "
        "child process")
    argv = [*_sweep_argv(z.sweep_episodes, z.sweep_s, out), "--cluster", "local:2"]
    child, process_wall, rc = measured_child(out / "child.json", argv)
    if rc != 0 or child["rc"] != 0:
        raise RuntimeError(f"sweep --cluster local:2 exited with {child['rc'] or rc}")
    a, b = local["summary"], child["summary"]
    skip = {"wall_s", "png", "cluster", "estimate"}  # estimate: free memory and disk now
    differ = sorted(k for k in set(a) | set(b) if k not in skip and a.get(k) != b.get(k))
    r = ratio(b["wall_s"], a["wall_s"])
    return BenchRow(
        "cluster_vs_local", value=r, target=1.10, met=r <= 1.10 and not differ,
        measured=f"local:2 {b['wall_s']:.3g} s"
                 + ("" if not differ else f" (statistics differ: {', '.join(differ)})"),
        baseline=f"local threads {a['wall_s']:.3g} s",
        target_text="overhead <= 10 % (ratio <= 1.10), statistics bit for bit",
        note="wall_s of each sweep command: the cluster's includes starting the "
             "LocalCluster, checking the workers' code and closing it; both sweeps cut "
             "the episodes into the same work units",
        details={
            "episodes": z.sweep_episodes, "episode_s": z.sweep_s,
            "work_units": b.get("work_units"), "unit_episodes": b.get("unit_episodes"),
            "cluster_wall_s": b["wall_s"], "local_wall_s": a["wall_s"],
            "cluster_process_wall_s": process_wall,
            "local_process_wall_s": local["process_wall_s"],
            "cluster_peak_rss_mb": child["tree_peak_kb"] / 1024,
            "statistics_equal": not differ, "statistics_differ": differ,
            "overhead": r - 1.0,
        })
