"""Rows of the single episode: ``episode_vs_physics`` (against bare ``mj_step``),
``telemetry_overhead`` (with against without recording) and ``episode_vs_ode`` (against the
scipy ODE reference plant)."""

from __future__ import annotations

import os
import time

from arm_testbed.experiments.bench.common import (
    SCENARIO,
    Context,
    arm_models,
    file_size,
    log,
    ratio,
    run_cli,
)
from arm_testbed.experiments.bench.row import BenchRow


def bare_physics_s(nstep: int, repeats: int) -> tuple[float, list[float]]:
    """Best time (s) of ``mj_step(model, data, nstep)`` on the arm's model (mode 1) from x0,
    and every sample."""
    import mujoco

    from arm_testbed.model import scenario

    sc = scenario.load(SCENARIO)
    model = arm_models()[0]
    samples = []
    for _ in range(repeats):
        data = mujoco.MjData(model)
        data.qpos[0], data.qvel[0] = sc.system.x0
        mujoco.mj_forward(model, data)
        t0 = time.perf_counter()
        mujoco.mj_step(model, data, nstep)
        samples.append(time.perf_counter() - t0)
    return min(samples), samples


def episode_samples(ctx: Context) -> dict:
    """The timed `run` episodes (with MCAP + RRD, with the writers in the episode's thread,
    without recording) and bare physics, interleaved, ``sizes.repeats`` times; made once."""
    return ctx.cached("episodes", lambda: _episodes(ctx))


def _episodes(ctx: Context) -> dict:
    z = ctx.sizes
    from arm_testbed.model import scenario
    sc = scenario.load(SCENARIO)
    nstep = int(round(z.episode_s / sc.physics_dt_s))
    base = ["run", "--scenario", SCENARIO, "--duration", f"{z.episode_s:g}", "--out",
            str(ctx.tmp / "episodes"), "--json", "--force", "--no-figure"]
    log("warm-up episode (imports and first calls are not timed)")
    run_cli(["run", "--scenario", SCENARIO, "--duration", "0.2", "--out",
             str(ctx.tmp / "episodes"), "--json", "--force", "--no-figure", "--name", "warm"])
    tel, bare, plain, sync = [], [], [], []
    for k in range(z.repeats):  # interleaved, so that slow phases of the machine hit all
        log(f"episode {k + 1}/{z.repeats}: {z.episode_s:g} s with MCAP + RRD")
        js, total = run_cli([*base, "--name", f"tel{k}"])
        tel.append({"wall_s": js["wall_s"], "total_s": total,
                    "realtime_factor": js["realtime_factor"],
                    "mcap_bytes": file_size(js.get("mcap")), "rrd_bytes": file_size(js.get("rrd"))})
        log(f"episode {k + 1}/{z.repeats}: {z.episode_s:g} s with MCAP + RRD written in "
            "the episode's thread (no overlap)")
        os.environ["ARM_TESTBED_WRITER_THREADS"] = "0"  # the Telemetry's overlap option
        try:
            js, total = run_cli([*base, "--name", f"sync{k}"])
        finally:
            os.environ.pop("ARM_TESTBED_WRITER_THREADS")
        sync.append({"wall_s": js["wall_s"], "total_s": total})
        log(f"episode {k + 1}/{z.repeats}: {z.episode_s:g} s without recording")
        js, total = run_cli([*base, "--name", f"plain{k}", "--no-mcap", "--no-rrd"])
        plain.append({"wall_s": js["wall_s"], "total_s": total})
        bare.append(bare_physics_s(nstep, 1)[0])
    return {"nstep": nstep, "telemetry": tel, "plain": plain, "bare": bare, "sync": sync}


def episode_vs_physics(ctx: Context) -> BenchRow:
    """One Example-2 episode as `run` runs it, against bare ``mj_step`` of as many steps."""
    e = episode_samples(ctx)
    episode_s = ctx.sizes.episode_s
    wall = min(s["wall_s"] for s in e["telemetry"])
    total = min(s["total_s"] for s in e["telemetry"])
    bare = min(e["bare"])
    rtf = episode_s / wall
    r = ratio(wall, bare)
    plain = min(s["wall_s"] for s in e["plain"])
    r_plain = ratio(plain, bare)
    rtf_plain = episode_s / plain
    sync = min(s["wall_s"] for s in e["sync"])
    return BenchRow(
        "episode_vs_physics", value=r, target=3.0, met=r <= 3.0 and r_plain <= 1.5,
        measured=f"episode {plain:.3g} s without telemetry ({rtf_plain:.0f}x real time, "
                 f"ratio {r_plain:.3g}), {wall:.3g} s with MCAP + RRD ({rtf:.0f}x; "
                 f"{sync:.3g} s with the writers in the episode's thread)",
        baseline=f"mj_step x {e['nstep']} {bare:.3g} s ({1e6 * bare / e['nstep']:.2f} us/step)",
        target_text="<= 1.5 without telemetry, <= 3 with MCAP + RRD (ratio)",
        note="episode_wall_s is run_episode with telemetry streaming (the `run` JSON's "
             "wall_s); episode_total_s is all of `arm-testbed run --no-figure` in process "
             "(setup, gain verdict, closing the logs); the no-telemetry episode is `run "
             "--no-mcap --no-rrd` (metrics and the figure's envelope still streamed); "
             "the no-overlap episode writes MCAP + RRD from the episode's thread "
             "(ARM_TESTBED_WRITER_THREADS=0), for the gain of the writer threads",
        details={
            "episode_s": episode_s, "physics_steps": e["nstep"],
            "episode_wall_s": wall, "episode_total_s": total,
            "bare_physics_s": bare, "bare_us_per_step": 1e6 * bare / e["nstep"],
            "episode_us_per_step": 1e6 * wall / e["nstep"],
            "realtime_factor": rtf, "realtime_factor_target": 100.0,
            "realtime_factor_met": rtf >= 100.0,
            "ratio_total": ratio(total, bare),
            "ratio_no_telemetry": r_plain, "target_no_telemetry": 1.5,
            "episode_no_telemetry_wall_s": plain,
            "realtime_factor_no_telemetry": rtf_plain,
            "episode_telemetry_no_overlap_wall_s": sync,
            "ratio_telemetry_no_overlap": ratio(sync, bare),
            "samples": {"episode_wall_s": [s["wall_s"] for s in e["telemetry"]],
                        "episode_total_s": [s["total_s"] for s in e["telemetry"]],
                        "episode_no_telemetry_wall_s": [s["wall_s"] for s in e["plain"]],
                        "episode_telemetry_no_overlap_wall_s": [s["wall_s"] for s in e["sync"]],
                        "bare_physics_s": e["bare"]},
        })


def telemetry_overhead(ctx: Context) -> BenchRow:
    """The whole `run` with MCAP + RRD against the same run without recording."""
    e = episode_samples(ctx)
    with_w = min(s["wall_s"] for s in e["telemetry"])
    without_w = min(s["wall_s"] for s in e["plain"])
    with_t = min(s["total_s"] for s in e["telemetry"])
    without_t = min(s["total_s"] for s in e["plain"])
    r = ratio(with_t, without_t)
    over = r - 1.0
    return BenchRow(
        "telemetry_overhead", value=r, target=1.15, met=over <= 0.15,
        measured=f"with MCAP + RRD {with_t:.3g} s (+{100 * over:.1f} %)",
        baseline=f"no recording {without_t:.3g} s",
        target_text="overhead <= 15 % (ratio <= 1.15)",
        note="end to end (`run` in process, logs closed); overhead_loop compares the "
             "episode loops only",
        details={
            "episode_s": ctx.sizes.episode_s,
            "with_total_s": with_t, "without_total_s": without_t,
            "with_wall_s": with_w, "without_wall_s": without_w,
            "overhead": over, "overhead_loop": ratio(with_w, without_w) - 1.0,
            "mcap_bytes": e["telemetry"][0]["mcap_bytes"],
            "rrd_bytes": e["telemetry"][0]["rrd_bytes"],
            "samples": {"with_total_s": [s["total_s"] for s in e["telemetry"]],
                        "without_total_s": [s["total_s"] for s in e["plain"]]},
        })


def episode_vs_ode(ctx: Context) -> BenchRow:
    """The episode with full telemetry against the scipy ODE reference plant's episode."""
    from arm_testbed.harness import setup as runner
    from arm_testbed.plant.ode import OdePlant
    from arm_testbed.sim.episode import run_episode

    z = ctx.sizes
    sc, params = runner.load_setup(SCENARIO, None)
    log(f"ODE reference episode: {z.ode_s:g} s (scipy DOP853)")
    ode = run_episode(sc, params, duration_s=z.ode_s, plant=OdePlant(sc))
    log(f"MuJoCo episode without recording: {z.ode_s:g} s")
    mj = run_episode(sc, params, duration_s=z.ode_s)
    e = episode_samples(ctx)
    tel = min(s["wall_s"] for s in e["telemetry"]) * z.ode_s / z.episode_s
    r = ratio(tel, ode.wall_s)
    return BenchRow(
        "episode_vs_ode", value=r, target=1.0, met=r <= 1.0,
        measured=f"MuJoCo + telemetry {tel:.3g} s (no telemetry {mj.wall_s:.3g} s)",
        baseline=f"scipy ODE {ode.wall_s:.3g} s",
        target_text="<= 1",
        note="ratio: the episode with full telemetry (scaled to the ODE horizon when they "
             "differ) over the ODE episode; ratio_no_telemetry: run_episode alone",
        details={
            "episode_s": z.ode_s, "ode_wall_s": ode.wall_s, "ode_status": ode.stop_reason or "ok",
            "mujoco_wall_s": mj.wall_s, "mujoco_telemetry_wall_s": tel,
            "ratio_no_telemetry": ratio(mj.wall_s, ode.wall_s),
        })
