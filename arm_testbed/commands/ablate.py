"""`arm-testbed ablate`: which component buys what, on the same seeds for every row."""

from __future__ import annotations

import json
import sys
import time

from tqdm import tqdm

from arm_testbed import interrupt
from arm_testbed.commands import runner
from arm_testbed.experiments.ablation import (
    ablate,
    markdown,
    rerun_notes,
    row_spec,
    short_run_note,
)
from arm_testbed.experiments.episode_lines import disturbance_flags
from arm_testbed.harness.setup import command_disturbance
from arm_testbed.sim.montecarlo import episode_seeds


def main(args) -> int:
    sc, given = runner.load_setup(args.scenario, args.controller, None,
                                  args.controller_params)  # validate before running
    dist = command_disturbance(sc, args)  # imported: the user named it (or its scenario)
    if args.randomize is not None:  # a bad file: exit 2 before any episode
        from arm_testbed.model import randomize, scenario

        sc = scenario.with_randomize(sc, randomize.load_file(args.randomize))
    plugin = given if given.is_plugin else None
    composite = None if plugin is not None else args.controller
    seed = sc.seed if args.seed is None else args.seed
    duration = sc.duration_s if args.duration is None else args.duration
    n_jobs = len(row_spec(args.rows, composite, plugin)) * args.episodes
    estimate = _estimate(args, sc, given, seed, duration, n_jobs)  # exit 2 if it cannot fit
    t0 = time.perf_counter()
    with interrupt.phase("episodes"), tqdm(total=n_jobs, unit="ep", file=sys.stderr,
                                           disable=None, desc="ablate") as bar:
        table = ablate(args.scenario, composite, episodes=args.episodes, seed=seed,
                       duration_s=duration, workers=args.workers, progress=bar.update,
                       plugin=plugin, row_set=args.rows, settled_from_s=args.settled_from,
                       randomize=args.randomize, disturbance=dist)
    wall = time.perf_counter() - t0
    for row in table:  # the run lines take the study's --disturbance
        for e in row["per_episode"]:
            e["run"] = disturbance_flags(e["run"], args.disturbance, args.disturbance_params)
    seeds = episode_seeds(seed, args.episodes)
    short = short_run_note(duration, args.settled_from)
    if args.json:
        print(json.dumps({"scenario": sc.name, "seed": seed, "duration_s": duration,
                          "episodes": args.episodes, "row_set": args.rows,
                          "settled_from_s": args.settled_from, "episode_seeds": seeds,
                          "episode_seeds_from": "numpy SeedSequence(seed).spawn(episodes)",
                          "settled_window_too_short": short is not None, "rows": table,
                          "estimate": estimate.as_dict(), "wall_s": wall,
                          **({"disturbance": dist.record()} if dist is not None else {})}))
    else:
        print(f"ablation: {sc.name}, {args.episodes} episodes per row on the same seeds, drawn "
              f"from --seed {seed}; {duration:g} s each ({wall:.1f} s wall)\n")
        print(markdown(table, args.settled_from))
        print()
        for line in ([short] if short else []) + rerun_notes(table, seeds):
            print(line)
    return 0


def _estimate(args, sc, given, seed: int, duration: float, n_jobs: int):
    """The ablation's needs (sim/budget.py): one episode per worker in flight and a job with
    its metrics per episode; refused (exit 2) when they cannot fit, unless --force."""
    import os

    from arm_testbed.sim import budget

    sized = given
    if given.is_plugin:
        from arm_testbed.control.plugin import settings_params

        sized = settings_params(sc, given.period_s)
    return budget.for_batch(sc, sized, seed, duration, episodes=n_jobs,
                            in_flight=args.workers or os.cpu_count() or 1,
                            per_episode_bytes=budget.JOB_BYTES_PER_EPISODE, force=args.force,
                            what="ablation")
