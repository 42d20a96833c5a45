"""`arm-testbed robustness`: every physical imperfection alone at three levels from ideal to
harsh, the composite law, DOBC, linear ADRC and sliding mode on the same seeds; a table, a JSON
object and a PNG of the degradation curves."""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import replace

from tqdm import tqdm

from arm_testbed import interrupt, paths
from arm_testbed.commands import runner
from arm_testbed.control.params import ControllerParams
from arm_testbed.errors import InputError
from arm_testbed.experiments import uncertainty_study
from arm_testbed.experiments.robustness import (
    BY_NAME,
    IMPERFECTIONS,
    Imperfection,
    cells,
    controllers_for,
    figure,
    markdown,
    rerun_notes,
    study,
)
from arm_testbed.harness.setup import command_disturbance
from arm_testbed.interrupt import stop_on_signals
from arm_testbed.sim.metrics import SETTLED_FROM_S

#: Default horizon (s): x_final averages the last 5 s; the whole default study (100 cells × 4
#: seeds of 30 s; the plug-ins' episodes run their Python step every tick) takes ≈ 10 min on 2
#: busy cores.
DEFAULT_DURATION_S = 30.0


def _duration(args, period_s: float) -> float:
    """The episodes' horizon (s): ``--duration`` or the study's default, at least one control
    period (InputError otherwise)."""
    duration = DEFAULT_DURATION_S if args.duration is None else args.duration
    if math.floor(duration / period_s + 1e-9) < 1:  # the episodes' tick count
        raise InputError("command line", "--duration", f"horizon {duration:g} s is shorter than "
                         f"one control period ({period_s:g} s): no episode would tick")
    return duration


def main(args) -> int:
    sc, params = runner.load_setup(args.scenario, args.controller)  # validate before running
    dist = command_disturbance(sc, args)  # imported: the user named it (or its scenario)
    if args.randomize is not None:  # a bad file: exit 2 before any episode
        from arm_testbed.model import randomize, scenario

        sc = scenario.with_randomize(sc, randomize.load_file(args.randomize))
    if not isinstance(params, ControllerParams):
        raise InputError(str(args.controller), None, "--controller names the composite design "
                         "(a gain TOML); the plug-in baselines are already in the study")
    labels = _labels([c[0] for c in controllers_for(args.scenario, args.controller)],
                     getattr(args, "controllers", None))
    chosen = _imperfections(getattr(args, "only", None), getattr(args, "levels", None))
    out = runner.out_dir(args.out)
    seed = sc.seed if args.seed is None else args.seed
    duration = _duration(args, params.period_s)
    name = args.name or f"robustness_{sc.name}_seed{seed}_n{args.episodes}"
    paths.check_new(out / f"{name}.png", args.force, "pass --force to overwrite it, or --name")
    n_jobs = len(cells(labels, chosen)) * args.episodes
    from arm_testbed.sim import budget

    estimate = budget.for_batch(sc, params, seed, duration, episodes=n_jobs,
                                in_flight=args.workers or os.cpu_count() or 1,
                                per_episode_bytes=budget.JOB_BYTES_PER_EPISODE,
                                force=args.force, what="study")  # exit 2 if it cannot fit
    short = duration <= SETTLED_FROM_S
    if short:  # one line, once the study is accepted, before it runs
        print(f"arm-testbed robustness: warning: the {duration:g} s horizon ends before the "
              f"settled window (t ≥ {SETTLED_FROM_S:g} s): the observer and network error "
              "columns are left out; use --duration > 10 for them", file=sys.stderr)
    t0 = time.perf_counter()
    with stop_on_signals() as stop, interrupt.phase("episodes"), tqdm(
            total=n_jobs, unit="ep", file=sys.stderr, disable=None, desc="robustness") as bar:
        res = study(args.scenario, args.controller, episodes=args.episodes, seed=seed,
                    duration_s=duration, workers=args.workers, progress=bar.update, stop=stop,
                    randomize=args.randomize, imperfections=chosen, labels=labels,
                    disturbance=dist)
    wall = time.perf_counter() - t0
    png = None  # an interrupted study draws no figure: it is gone within a second
    if res["cells"] and not stop():
        draw = figure if args.only is None else uncertainty_study.figure
        png = draw(res, out / f"{name}.png",
                   title=f"{sc.name}: degradation over {args.episodes} seeds, {duration:g} s")
    summary = {"scenario": sc.name, "controller": str(params.path), "seed": seed,
               "duration_s": duration, "episodes": args.episodes,
               "episode_seeds_from": "numpy SeedSequence(seed).spawn(episodes)",
               "episode_seeds": res["seeds"], "settled_window_too_short": short, **res,
               "png": str(png) if png else None, "wall_s": wall, "interrupted": stop(),
               "estimate": estimate.as_dict()}
    if dist is not None:  # additive: the disturbance plug-in's code
        summary["disturbance"] = dist.record()
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"robustness: {sc.name}, {args.episodes} seeds per cell from seed {seed}, "
              f"{duration:g} s each ({wall:.1f} s wall)\n")
        print(markdown(res) if args.only is None else uncertainty_study.markdown(res))
        if short:
            print(f"(no observer/network error columns: the {duration:g} s horizon ends before "
                  f"the settled window starts at {SETTLED_FROM_S:g} s)")
        for line in rerun_notes(res, args.scenario, args.controller, duration, args.randomize,
                                (args.disturbance, args.disturbance_params)):
            print(line)
        if args.only is not None and args.randomize is None and args.disturbance is None:
            spec = {lb: (c, o) for lb, c, o in controllers_for(args.scenario, args.controller)}
            for line in uncertainty_study.rerun_notes(res, args.scenario, spec, duration, out,
                                                      name):
                print(line)
        print("\nfirst degraded level (x_final > 2x ideal, or a failure):")
        for ctrl, per in res["breaks_first"].items():
            print(f"  {ctrl}: " + ", ".join(f"{k} {'—' if v is None else f'{v:g}'}"
                                             for k, v in per.items()))
        print(f"figure: {png}")
    if stop():
        print(f"robustness: interrupted by signal {stop.signum}: {len(res['cells'])} of "
              f"{len(cells(labels, chosen))} cells complete", file=sys.stderr)
        return stop.exit_code
    return 0


def _names(given: str, known, flag: str, what: str, where: str = "") -> list[str]:
    """The comma-separated names of ``given``, each one of ``known`` (InputError naming
    ``flag`` otherwise: "unknown {what} 'x'{where} (one of …)")."""
    names = [n.strip() for n in given.split(",")]
    for n in names:
        if n not in known:
            raise InputError("command line", flag, f"unknown {what} {n!r}{where} (one of "
                             f"{', '.join(known)})")
    return names


def _labels(known: list[str], given: str | None) -> list[str]:
    """The controllers ``--controllers`` names (default: all ``known``), in the study's order."""
    if given is None:
        return known
    names = _names(given, known, "--controllers", "controller", " on this scenario")
    return [k for k in known if k in names]


def _imperfections(only: str | None, levels: str | None) -> tuple[Imperfection, ...]:
    """The imperfections ``--only`` names (default: the physical ones), with ``--levels``."""
    if only is None:
        if levels is not None:
            raise InputError("command line", "--levels", "needs --only naming one uncertainty "
                             f"({', '.join(uncertainty_study.NAMES)})")
        return IMPERFECTIONS
    names = _names(only, BY_NAME, "--only", "imperfection")
    if len(set(names)) != len(names):
        raise InputError("command line", "--only", f"names an imperfection twice: {only!r}")
    chosen = tuple(BY_NAME[n] for n in names)
    if levels is not None:
        if len(names) != 1 or names[0] not in uncertainty_study.NAMES:
            raise InputError("command line", "--levels", "applies to one uncertainty: --only "
                             f"{' or '.join(uncertainty_study.NAMES)}")
        chosen = (replace(chosen[0], levels=uncertainty_study.parse_levels(levels, names[0])),)
    return chosen
