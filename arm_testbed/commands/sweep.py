"""`arm-testbed sweep`: Monte Carlo over independent mode paths, streamed statistics."""

from __future__ import annotations

import json
import shlex
import sys
import time
from pathlib import Path

from tqdm import tqdm

from arm_testbed import interrupt, paths
from arm_testbed.commands import runner
from arm_testbed.errors import ClusterError
from arm_testbed.harness.run import check_gains
from arm_testbed.harness.sweep import randomized_tables, sweep, sweep_summary
from arm_testbed.interrupt import stop_on_signals
from arm_testbed.telemetry.outputs import RunOutputs, check_writable


def main(args) -> int:
    setup = runner.setup_from_args(args)
    sc, params, seed = setup.scenario, setup.params, setup.seed
    out = runner.out_dir(args.out)
    estimate = _estimate(args, setup, out)  # exit 2 if it cannot fit
    check_writable(out)  # its figure (and any episode logs) go there: know before the sweep
    with interrupt.phase("gain check"):
        verdict = check_gains(setup, args.allow_unverified)
    name = args.name or f"sweep_{sc.name}_{params.path.stem}_seed{seed}_n{args.episodes}"
    paths.check_new(out / f"{name}.png", args.force, "pass --force to overwrite it, or --name")
    from arm_testbed.telemetry import log_rate

    stride = log_rate.parse_stride(args.log_rate, 1.0 / setup.period_s)  # exit 2 before running
    log = None
    claimed = [RunOutputs(out, name, mcap=False, rrd=False)]  # the figure's name
    if args.log_episodes:
        from arm_testbed.sim.montecarlo import episode_log_name

        for e in range(min(args.log_episodes, args.episodes)):  # fail before running
            o = RunOutputs(out, episode_log_name(name, e), mcap=True, rrd=False,
                           force=args.force)
            o.check()
            claimed.append(o)
        log = (out, name, args.log_episodes)
    try:  # another live sweep of these names: exit 2 before anything runs
        for o in claimed:
            o.claim()
        return _sweep(args, setup, out, name, verdict, log, estimate, stride)
    finally:
        for o in claimed:
            o.release()


def _sweep(args, setup, out, name, verdict, log, estimate, stride: int = 1) -> int:
    sc, params, seed, duration = setup.scenario, setup.params, setup.seed, setup.duration_s
    t0 = time.perf_counter()
    with stop_on_signals() as stop, interrupt.phase("sweep"), tqdm(
            total=args.episodes, unit="ep", file=sys.stderr, disable=None, desc="sweep") as bar:
        try:
            res = sweep(setup, episodes=args.episodes, verdict=verdict,
                        sample_rates=args.sample_rates, log_stride=stride,
                        workers=args.workers, progress=bar.update, stop=stop, log=log,
                        cluster=args.cluster, connect_timeout_s=args.connect_timeout,
                        jobs=args.jobs, unit_episodes=args.unit_episodes)
        except ClusterError as exc:
            bar.close()
            print(f"sweep: {exc}", file=sys.stderr)
            return exc.exit_code
    wall = time.perf_counter() - t0
    logs = _episode_logs(out, name, log)
    if res.episodes == 0 and res.summary()["ms_bound"] is None:
        return _no_statistics(args, sc.name, seed, logs, wall, stop)
    from arm_testbed import platform_fingerprint

    png = None  # an interrupted sweep draws no figure: it is gone within a second
    if not stop():
        with interrupt.phase("drawing the figure"):
            from arm_testbed.experiments import figures  # matplotlib: only when drawing

            png = figures.ms_band(res.t_grid, res.ms_mean, res.ms_lo, res.ms_hi,
                                  out / f"{name}.png",
                                  title=f"{sc.name}: E‖x(t)‖² over {args.episodes} mode paths")
    summary = sweep_summary(setup, res, verdict=verdict, episodes_requested=args.episodes,
                            sample_rates=args.sample_rates, extra={
                                "cluster": args.cluster, "episode_logs": logs,
                                "estimate": estimate.as_dict(), "wall_s": wall,
                                "png": str(png) if png else None,
                                # CPU, ISA features, OS, libc, BLAS, versions
                                # (arm_testbed/platform_fingerprint.py)
                                "platform": platform_fingerprint.fingerprint()})
    per_episode = _per_episode(args, res, setup)
    summary["episode_seeds"] = [e["seed"] for e in per_episode]
    summary["per_episode"] = per_episode
    if args.json:
        print(json.dumps(summary))
    else:
        where = f", on {args.cluster or 'DASK_SCHEDULER_ADDRESS'}" if args.cluster is not None else ""
        print(f"sweep: {res.episodes} episodes of {duration:g} s ({sc.name}, "
              f"{params.path.name}), seed {seed}, {wall:.1f} s wall{where}")
        sat = summary["saturation_fraction_mean"]
        sat = "n/a" if sat is None else f"{100 * sat:.1f} %"
        print(f"  sup_t E‖x‖² = {_fmt(summary['ms_bound'])} (t ≤ "
              f"{_fmt(summary['ms_covers_until_s'])} s)   x_final p95 = "
              f"{_fmt(summary['x_final_p95'])}   saturation {sat}")
        print(f"  empirical L2 gain p95 (estimate, zero initial state) = "
              f"{_fmt(summary['l2_gain_p95'])}   design γ = {_fmt(summary['design_gamma'])}")
        left = summary["left_certified_fraction"]
        if summary["certified_levels"] is None:
            print("  certified set: none (a plug-in controller has no certificate)")
        else:
            lv = ", ".join(_fmt(c) for c in summary["certified_levels"])
            left = "n/a" if left is None else f"{100 * left:.1f} %"
            print(f"  left the certified set x'P1i x <= c_i (c = [{lv}]) at some tick: {left} "
                  "of the episodes from x(0)")
        if "limit_violations_mean" in summary:  # a scenario with [limits]
            print(f"  joint limits: violations per episode mean "
                  f"{_fmt(summary['limit_violations_mean'])} (max "
                  f"{_fmt(summary['limit_violations_max'])})   max excess "
                  f"{_fmt(summary['limit_violation_max_rad_max'])} rad   time at a limit mean "
                  f"{_fmt(summary['time_at_limit_s_mean'])} s")
        print(f"  failures: {summary['failures']}   figure: "
              f"{png or 'none (interrupted: drawn only for a finished sweep)'}")
        for line in _rerun_notes(per_episode, args.sample_rates):
            print(f"  {line}")
    if stop():
        print(f"sweep: interrupted by signal {stop.signum}: {res.episodes} of {args.episodes} "
              f"episodes finished; E‖x‖² covers t ≤ {_fmt(summary['ms_covers_until_s'])} s "
              f"({summary['ms_episodes_at_start']} episodes at t = 0, "
              f"{summary['ms_episodes_at_end']} at its end; the others were stopped part-way)",
              file=sys.stderr)
        return stop.exit_code
    return 0


def _no_statistics(args, scenario: str, seed: int, logs: list, wall: float, stop) -> int:
    """A sweep stopped before any statistics came back: one JSON object saying so (with
    --json), one line on stderr, the signal's exit code."""
    if args.json:
        print(json.dumps({"scenario": scenario, "seed": seed, "episodes": 0,
                          "episodes_requested": args.episodes, "interrupted": True,
                          "cluster": args.cluster, "episode_logs": logs, "wall_s": wall}))
    kept = f"; episode logs kept: {', '.join(logs)}" if logs else ""
    print(f"sweep: interrupted by signal {stop.signum} before any statistics were gathered"
          f"{kept}", file=sys.stderr)
    return stop.exit_code


def _estimate(args, setup, out: Path):
    """The sweep's needs (sim/budget.py): its episodes in flight, per-episode scalars, E‖x‖²
    grid sums and episode logs; refused (exit 2) when they cannot fit, unless --force."""
    import os

    from arm_testbed.sim import budget
    from arm_testbed.sim.montecarlo import GRID_TICKS

    sc, sized, duration = setup.scenario, setup.settings(), setup.duration_s
    batched = sc.backend == "mujoco" and not setup.law.is_plugin and setup.disturbance is None
    workers = args.workers or os.cpu_count() or 1
    ticks = budget.ticks_of(duration, sized.period_s)
    return budget.for_batch(sc, sized, setup.seed, duration, episodes=args.episodes,
                            in_flight=2 * workers if batched else workers,
                            per_episode_bytes=budget.SWEEP_BYTES_PER_EPISODE,
                            grid_points=-(-ticks // GRID_TICKS), keep_columns=not batched,
                            log_episodes=args.log_episodes or 0, out_dir=out, force=args.force,
                            what="sweep")


def _episode_logs(out: Path, name: str, log: tuple | None) -> list[str]:
    """The episode logs the sweep wrote: complete ones, or the readable ``.part`` of one it
    was stopped in."""
    if log is None:
        return []
    from arm_testbed.sim.montecarlo import episode_log_name
    from arm_testbed.telemetry.outputs import part_path

    found = []
    for e in range(log[2]):
        p = out / f"{episode_log_name(name, e)}.mcap"
        found += [str(q) for q in (p, part_path(p)) if q.exists()]
    return found
#: Seeds listed in the text summary (all of them are in --json, episode_seeds).
SHOWN_SEEDS = 10


def _per_episode(args, res, setup) -> list[dict]:
    """Each finished episode: its seed (as `run --seed` takes it), x_final (mean ‖x‖ over the
    last 5 s; None for a failure), with a ``[reference]`` track_err_rms (RMS of x1 − r over the
    episode, rad; None for a failure), with ``[limits]`` limit_violations,
    limit_violation_max_rad (rad) and time_at_limit_s (s) (a failure's too, up to its stop), and
    the `run` line that reruns it alone."""
    from arm_testbed.experiments.episode_lines import disturbance_flags, run_line
    from arm_testbed.sim.montecarlo import episode_seeds

    failed = {f["episode"] for f in res.failures}
    seed, duration, overrides = setup.seed, setup.duration_s, setup.overrides
    controller = setup.params if setup.law.is_plugin else args.controller
    out = []
    drawn = randomized_tables(setup, res.episodes)
    for e, s in enumerate(episode_seeds(seed, args.episodes)[:res.episodes]):
        xf = float(res.x_final[e]) if e < len(res.x_final) else float("nan")
        line = None if args.sample_rates else run_line(
            args.scenario, controller, overrides, s, duration,
            controller_params=getattr(args, "controller_params", None))
        if line is not None and getattr(args, "randomize", None) is not None:
            line += f" --randomize {shlex.quote(str(args.randomize))}"
        line = disturbance_flags(line, getattr(args, "disturbance", None),
                                 getattr(args, "disturbance_params", None))
        out.append({"row": f"episode {e}", "seed": s, "failed": e in failed,
                    "x_final": xf if xf == xf else None, "run": line})
        if res.track_err_rms is not None:  # a tracking scenario only
            te = float(res.track_err_rms[e]) if e < len(res.track_err_rms) else float("nan")
            out[-1]["track_err_rms"] = te if te == te else None
        if res.limits is not None:  # a scenario with [limits] only
            for k, v in res.limits.items():
                lv = float(v[e]) if e < len(v) else float("nan")
                out[-1][k] = None if lv != lv else (int(lv) if k == "limit_violations" else lv)
        if drawn:  # the episode's drawn plant (model/randomize.py)
            out[-1]["randomized"] = {k: v["drawn"] for k, v in drawn[e].items()}
    return out


def _rerun_notes(per_episode: list[dict], sample_rates: bool) -> list[str]:
    from arm_testbed.experiments.episode_lines import describe, extremes

    seeds = [str(e["seed"]) for e in per_episode]
    more = f", … ({len(seeds)} in --json: episode_seeds)" if len(seeds) > SHOWN_SEEDS else ""
    out = ["episode seeds (`run --seed S`): " + ", ".join(seeds[:SHOWN_SEEDS]) + more]
    if sample_rates:
        out.append("with --sample-rates each episode draws its own rates: `run` has no flag "
                   "for that, so no run line")
        return out
    ends = extremes(per_episode)
    if ends:
        out += [describe("worst episode", ends[0]), describe("best episode", ends[1])]
    return out


def _fmt(v) -> str:
    return "n/a" if v is None else f"{v:.4g}"
