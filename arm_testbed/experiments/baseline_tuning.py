"""Tuning the baseline plug-ins (ADRC, sliding mode, LQR, PID, MPC, H∞) by measurement on a scenario.

Each candidate is the shipped parameter file with the tuned keys replaced; every candidate runs
on the same tuning seeds (spawned from ``--seed``, distinct from the ablation's seeds so that
the ablation is not evaluated on the seeds it was tuned on) and is ranked by the mean x_rms
(rad) over them, the transient; among candidates within 1 % of the best x_rms, by the mean
x_final (rad), the steady state. A candidate that fails (diverges, controller error) on any
seed is out.

    uv run python -m arm_testbed.experiments.baseline_tuning [--round coarse|refine|lqr|pid|...]

prints one markdown table per file (controllers/README.md quotes them). For H∞ the grid is over
the design's inputs and each candidate's gain is synthesised first (:data:`DERIVED`).
``--time-mpc`` instead times controllers/mpc.toml's OSQP solves over one episode.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np

from arm_testbed import paths
from arm_testbed.control.plugin import load_plugin_toml
from arm_testbed.model import scenario
from arm_testbed.sim.episode import run_episode
from arm_testbed.sim.montecarlo import episode_seeds

#: Search grids, (file, {key: candidate values}) — our choice, not the paper's numbers. "coarse"
#: first; "refine" extends it where the coarse optimum sat on the grid's edge.
GRIDS: dict[str, tuple[tuple[str, dict[str, tuple[float, ...]]], ...]] = {
    "coarse": (
        ("adrc.toml", {"omega_o": (5.0, 10.0, 20.0, 40.0), "omega_c": (1.0, 2.0, 3.0)}),
        ("adrc_nominal.toml", {"omega_o": (5.0, 10.0, 20.0, 40.0), "omega_c": (1.0, 2.0, 3.0)}),
        ("smc.toml", {"lambda_per_s": (0.5, 1.0, 2.0), "gain_Nm": (0.5, 1.0, 2.0),
                      "boundary_layer": (0.05, 0.2)}),
    ),
    "refine": (
        ("adrc.toml", {"omega_o": (40.0, 80.0, 160.0), "omega_c": (2.0,)}),
        ("adrc_nominal.toml", {"omega_o": (40.0, 80.0, 160.0), "omega_c": (2.0,)}),
        ("smc.toml", {"lambda_per_s": (0.25, 0.5, 1.0), "gain_Nm": (2.0, 3.0, 4.0),
                      "boundary_layer": (0.05,)}),
    ),
    # only Q/R matters (scaling both leaves K unchanged): R = 1, Q swept over decades
    "lqr": (
        ("lqr.toml", {"q_x1": (1.0, 10.0, 100.0, 1000.0), "q_x2": (0.1, 1.0, 10.0, 100.0)}),
    ),
    "lqr-refine": (
        ("lqr.toml", {"q_x1": (1e3, 1e4, 1e5), "q_x2": (100.0, 1000.0, 10000.0)}),
    ),
    "lqr-refine2": (
        ("lqr.toml", {"q_x1": (3e3, 1e4, 3e4), "q_x2": (1e4, 3e4, 1e5)}),
    ),
    "pid": (
        ("pid.toml", {"kp": (4.0, 8.0, 16.0), "ki": (0.5, 2.0, 8.0), "kd": (4.0, 8.0, 16.0)}),
    ),
    "pid-refine": (
        ("pid.toml", {"kp": (16.0, 32.0, 64.0), "ki": (1.0, 2.0, 4.0), "kd": (16.0, 32.0)}),
    ),
    # the MPC's rate and reach first, at LQR's tuned Q/R; then Q at the chosen (period, N)
    "mpc": (
        ("mpc.toml", {"period_s": (0.02, 0.05), "horizon": (20, 50, 100)}),
    ),
    "mpc-q": (
        ("mpc.toml", {"q_x1": (1e4, 3e4, 1e5), "q_x2": (1e4, 3e4)}),
    ),
    # the design's inputs (the gain is synthesised per candidate): output weights and κ
    "hinf": (
        ("hinf.toml", {"q_x1": (1.0, 100.0, 1e4), "q_x2": (1.0, 100.0, 1e4),
                       "max_gain": (30.0, 100.0, 300.0)}),
    ),
    "hinf-refine": (
        ("hinf.toml", {"q_x1": (1e4, 1e5, 1e6), "q_x2": (1.0,), "max_gain": (300.0, 1000.0)}),
    ),
}
#: Candidates whose mean x_rms is within this fraction of the best are ranked by x_final.
TIE = 0.01


def _hinf_gain(kwargs: dict) -> dict:
    """The H∞ file's arguments with K and γ synthesised from its design inputs."""
    from arm_testbed.synthesis.hinf_design import design

    d = design(kwargs["q_x1"], kwargs["q_x2"], kwargs["r"], kwargs["max_gain"], kwargs["model"],
               kwargs.get("linearize_gravity", False))
    return {**kwargs, "K": [float(d.K[0]), float(d.K[1])], "gamma": d.gamma}


#: Files whose tuned keys are design inputs: the candidate's arguments are derived from them.
DERIVED = {"hinf.toml": _hinf_gain}


def measure(sc, spec, seeds: list[int], duration_s: float) -> dict:
    rows = []
    for s in seeds:
        r = run_episode(sc, spec, seed=s, duration_s=duration_s)
        m = r.metrics
        rows.append((m["x_rms"], m["x_final"], m["saturation_fraction"], r.stop_reason))
    a = np.array([r[:3] for r in rows], dtype=float)
    return {"x_rms": float(a[:, 0].mean()), "x_rms_sd": float(a[:, 0].std(ddof=1)) if len(a) > 1
            else 0.0, "x_final": float(a[:, 1].mean()), "saturation": float(a[:, 2].mean()),
            "failures": sum(r[3] is not None for r in rows)}


def tune(file: str, grid: dict, sc, seeds: list[int], duration_s: float, out=sys.stdout) -> dict:
    base = load_plugin_toml(paths.CONTROLLERS / file, physics_dt_s=sc.physics_dt_s)
    keys = list(grid)
    results = []
    for values in itertools.product(*(grid[k] for k in keys)):
        from arm_testbed.control.plugin import load_plugin

        kwargs = {**base.kwargs, **dict(zip(keys, values, strict=True))}
        if file in DERIVED:
            kwargs = DERIVED[file](kwargs)
        spec = load_plugin(base.spec, physics_dt_s=sc.physics_dt_s, kwargs=kwargs)
        m = measure(sc, spec, seeds, duration_s)
        results.append((values, m))
        print(f"  {file} {dict(zip(keys, values, strict=True))}: x_rms {m['x_rms']:.4f}", file=sys.stderr)
    ok = [r for r in results if r[1]["failures"] == 0]
    best = None
    if ok:  # the transient (x_rms) first; among near-ties, the steady state (x_final)
        lead = min(r[1]["x_rms"] for r in ok)
        best = min((r for r in ok if r[1]["x_rms"] <= lead * (1 + TIE)),
                   key=lambda r: r[1]["x_final"])
    print(f"\n{file} ({len(seeds)} seeds, {duration_s:g} s; ranked by mean x_rms; within "
          f"{100 * TIE:g} % of the best, by x_final):\n", file=out)
    print("| " + " | ".join(keys) + " | x_rms (mean ± sd) | x_final | saturation | failures |",
          file=out)
    print("|" + "---|" * (len(keys) + 4), file=out)
    for values, m in sorted(results, key=lambda r: (r[1]["failures"], r[1]["x_rms"])):
        mark = " **best**" if best is not None and values == best[0] else ""
        print("| " + " | ".join(f"{v:g}" for v in values) + f" | {m['x_rms']:.4f} ± "
              f"{m['x_rms_sd']:.4f}{mark} | {m['x_final']:.4g} | {100 * m['saturation']:.1f} % | "
              f"{m['failures']}/{len(seeds)} |", file=out)
    return dict(zip(keys, best[0], strict=True)) if best else {}


def time_mpc(sc, seeds: list[int], duration_s: float) -> str:
    """Median and p99 wall time of one OSQP solve of controllers/mpc.toml, over the episodes."""
    base = load_plugin_toml(paths.CONTROLLERS / "mpc.toml", physics_dt_s=sc.physics_dt_s)
    times, fallbacks = [], 0
    for s in seeds:
        ctrl = base.make()  # this object runs the episode, so its timings can be read
        run_episode(sc, ctrl, seed=s, duration_s=duration_s)
        times += ctrl.solve_times_s
        fallbacks += ctrl.fallbacks
    t = np.array(times) * 1e6
    return (f"mpc.toml: {len(t)} solves over {len(seeds)} episodes of {duration_s:g} s; per solve "
            f"median {np.median(t):.0f} µs, p99 {np.percentile(t, 99):.0f} µs, max {t.max():.0f} µs;"
            f" fallbacks {fallbacks}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="example2")
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--seed", type=int, default=1000, help="tuning seeds spawned from this")
    p.add_argument("--only", default=None, help="tune only this file (e.g. smc.toml)")
    p.add_argument("--round", choices=tuple(GRIDS), default="coarse")
    p.add_argument("--time-mpc", action="store_true",
                   help="time controllers/mpc.toml's solves over one episode per tuning seed")
    args = p.parse_args(argv)
    sc = scenario.load(args.scenario)
    seeds = episode_seeds(args.seed, args.seeds)
    if args.time_mpc:
        print(time_mpc(sc, seeds, args.duration))
        return 0
    for file, grid in GRIDS[args.round]:
        if args.only and Path(args.only).name != file:
            continue
        best = tune(file, grid, sc, seeds, args.duration)
        print(f"\nbest for {file}: {best}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
