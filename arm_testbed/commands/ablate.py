"""`arm-testbed ablate`: which component buys what, on the same seeds for every row."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from tqdm import tqdm

from arm_testbed import interrupt
from arm_testbed.commands import runner
from arm_testbed.experiments.ablation import ROW_SETS, ablate, markdown, row_spec
from arm_testbed.sim.metrics import SETTLED_FROM_S


def register(sub) -> None:
    p = sub.add_parser(
        "ablate", help="ablation table: composite vs DOBC vs NN vs state feedback vs paper gains vs ADRC "
        "and sliding mode (and a plug-in)",
        description="Run every ablation row on the same seeds and print a markdown table.",
    )
    p.add_argument("--scenario", default="example2", help="scenario name or path")
    p.add_argument("--controller", type=runner._controller_arg, default=None,
                   metavar="FILE|SPEC",
                   help="the composite design to ablate (default: the scenario's), or a plug-in "
                   "(file.py:ClassName, package.module:ClassName, plug-in TOML): then a row of "
                   "its own beside the scenario's composite law, its parts and the baselines")
    p.add_argument("--controller-params", type=Path, default=None, metavar="FILE",
                   help="TOML whose [params] table gives the plug-in's constructor arguments")
    p.add_argument("--episodes", type=runner.positive_int, default=4, metavar="N",
                   help="seeds per row (default 4)")
    p.add_argument("--duration", type=runner._positive_float, default=None, metavar="S")
    p.add_argument("--seed", type=runner._seed, default=None, metavar="N")
    p.add_argument("--workers", type=runner.positive_int, default=None)
    p.add_argument("--settled-from", type=runner._positive_float, default=SETTLED_FROM_S,
                   metavar="S", help=f"start of the settled window, s (default {SETTLED_FROM_S:g})")
    p.add_argument("--rows", choices=tuple(ROW_SETS), default="components",
                   help="components: the design vs its parts and the printed gains (default); "
                   "adaptive-law: the designed gains with the law without leakage and the "
                   "sigma-law over mu and Q (the measurement in controllers/README.md); network: the "
                   "designed composite vs DOBC alone vs no leakage; network-layout: the scenario's "
                   "network vs DOBC, the Example-2 network, a cogging-shaped layout and the "
                   "sigma-leakage (scenario example2_cogging, controllers/README.md)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--force", action="store_true",
                   help="run even when the estimate says the work will not fit (memory, disk)")
    p.set_defaults(func=main)


def main(args) -> int:
    sc, given = runner.load_setup(args.scenario, args.controller, None,
                                  args.controller_params)  # validate before running
    plugin = given if given.kind == "plugin" else None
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
                       plugin=plugin, row_set=args.rows, settled_from_s=args.settled_from)
    wall = time.perf_counter() - t0
    if args.json:
        print(json.dumps({"scenario": sc.name, "seed": seed, "duration_s": duration,
                          "episodes": args.episodes, "row_set": args.rows,
                          "settled_from_s": args.settled_from, "rows": table,
                          "estimate": estimate.as_dict(), "wall_s": wall}))
    else:
        print(f"ablation: {sc.name}, {args.episodes} seeds per row from seed {seed}, "
              f"{duration:g} s each ({wall:.1f} s wall)\n")
        print(markdown(table))
    return 0


def _estimate(args, sc, given, seed: int, duration: float, n_jobs: int):
    """The ablation's needs (sim/budget.py): one episode per worker in flight and a job with
    its metrics per episode; refused (exit 2) when they cannot fit, unless --force."""
    import os

    from arm_testbed.sim import budget

    sized = given
    if given.kind == "plugin":
        from arm_testbed.control.plugin import settings_params

        sized = settings_params(sc, given.period_s)
    return budget.for_batch(sc, sized, seed, duration, episodes=n_jobs,
                            in_flight=args.workers or os.cpu_count() or 1,
                            per_episode_bytes=budget.JOB_BYTES_PER_EPISODE, force=args.force,
                            what="ablation")
