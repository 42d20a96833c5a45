"""`arm-testbed sweep`: Monte Carlo over independent mode paths, streamed statistics."""

from __future__ import annotations

import json
import sys
import time

from tqdm import tqdm

from arm_testbed import interrupt, paths
from arm_testbed.commands import runner
from arm_testbed.errors import ClusterError
from arm_testbed.interrupt import stop_on_signals
from arm_testbed.sim.montecarlo import sweep
from arm_testbed.synthesis import gainguard
from arm_testbed.telemetry.outputs import check_writable


def main(args) -> int:
    sc, params, seed, duration, overrides = runner.setup_from_args(args)
    out = runner.out_dir(args.out)
    check_writable(out)  # its figure (and any episode logs) go there: know before the sweep
    with interrupt.phase("gain check"):
        verdict = gainguard.require_verified(sc, params, args.allow_unverified)
    name = args.name or f"sweep_{sc.name}_{params.path.stem}_seed{seed}_n{args.episodes}"
    paths.check_new(out / f"{name}.png", args.force, "pass --force to overwrite it, or --name")
    log = None
    if args.log_episodes:
        from arm_testbed.sim.montecarlo import episode_log_name
        from arm_testbed.telemetry.outputs import RunOutputs

        for e in range(min(args.log_episodes, args.episodes)):  # fail before running
            RunOutputs(out, episode_log_name(name, e), mcap=True, rrd=False,
                       force=args.force).check()
        log = (out, name, args.log_episodes)
    t0 = time.perf_counter()
    with stop_on_signals() as stop, interrupt.phase("sweep"), tqdm(
            total=args.episodes, unit="ep", file=sys.stderr, disable=None, desc="sweep") as bar:
        try:
            controller = params if params.kind == "plugin" else args.controller
            res = sweep(args.scenario, controller, overrides, episodes=args.episodes,
                        seed=seed, duration_s=duration, sample_rates=args.sample_rates,
                        workers=args.workers, progress=bar.update, stop=stop, log=log,
                        cluster=args.cluster, connect_timeout_s=args.connect_timeout,
                        jobs=args.jobs, unit_episodes=args.unit_episodes)
        except ClusterError as exc:
            bar.close()
            print(f"sweep: {exc}", file=sys.stderr)
            return exc.exit_code
    wall = time.perf_counter() - t0
    if res.episodes == 0 and res.summary()["ms_bound"] is None:
        print("sweep: interrupted before any statistics were gathered", file=sys.stderr)
        return stop.exit_code
    from arm_testbed.experiments import figures  # matplotlib: only when drawing

    png = figures.ms_band(res.t_grid, res.ms_mean, res.ms_lo, res.ms_hi, out / f"{name}.png",
                          title=f"{sc.name}: E‖x(t)‖² over {args.episodes} mode paths")
    summary = {"scenario": sc.name, "controller": str(params.path), "seed": seed,
               "episode_seeds_from": "numpy SeedSequence(seed).spawn(episodes)",
               "episodes_requested": args.episodes, "gain_verdict": verdict["verdict"],
               "duration_s": duration, "sample_rates": args.sample_rates, **res.summary(),
               "cluster": args.cluster,
               "wall_s": wall, "png": str(png)}
    if params.kind == "plugin":  # additive: which code ran (issue 14)
        summary["plugin"] = {"spec": params.spec, "sha256": params.sha256}
    per_episode = _per_episode(args, res, seed, duration, params, overrides)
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
        print(f"  failures: {summary['failures']}   figure: {png}")
        for line in _rerun_notes(per_episode, args.sample_rates):
            print(f"  {line}")
    if stop():
        print(f"sweep: interrupted by signal {stop.signum}: {res.episodes} of {args.episodes} "
              f"episodes finished; E‖x‖² covers t ≤ {_fmt(summary['ms_covers_until_s'])} s",
              file=sys.stderr)
        return stop.exit_code
    return 0


#: Seeds listed in the text summary (all of them are in --json, episode_seeds).
SHOWN_SEEDS = 10


def _per_episode(args, res, seed: int, duration: float, params, overrides: dict) -> list[dict]:
    """Each finished episode: its seed (as `run --seed` takes it), x_final (mean ‖x‖ over the
    last 5 s; None for a failure) and the `run` line that reruns it alone."""
    from arm_testbed.experiments.episode_lines import run_line
    from arm_testbed.sim.montecarlo import episode_seeds

    failed = {f["episode"] for f in res.failures}
    controller = params if params.kind == "plugin" else args.controller
    out = []
    for e, s in enumerate(episode_seeds(seed, args.episodes)[:res.episodes]):
        xf = float(res.x_final[e]) if e < len(res.x_final) else float("nan")
        out.append({"row": f"episode {e}", "seed": s, "failed": e in failed,
                    "x_final": xf if xf == xf else None,
                    "run": None if args.sample_rates else
                    run_line(args.scenario, controller, overrides, s, duration,
                             controller_params=getattr(args, "controller_params", None))})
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
