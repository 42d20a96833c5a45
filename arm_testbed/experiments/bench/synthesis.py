"""The synthesis row, ``synth_scaling``: Theorem 4 end to end (build + solve + numpy check),
Clarabel against SCS, on the arm and on random stabilisable systems (s modes × n states)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from arm_testbed.experiments.bench.common import SCENARIO, Context, log, ratio
from arm_testbed.experiments.bench.random_problems import SYNTH_ABSCISSA, random_system
from arm_testbed.experiments.bench.row import BenchRow

#: The γ prescribed to the random Theorem-4 problems.
SYNTH_GAMMA = 2.0
SOLVERS = ("clarabel", "scs")


def _solve_cell(system, solver: str, **kw) -> dict:
    from arm_testbed.synthesis import theorem4

    t0 = time.perf_counter()
    res = theorem4.synthesize(system, solver=solver, **kw)
    wall = time.perf_counter() - t0
    return {"seconds": wall, "solve_s": res.solve_s, "status": res.status, "certified": res.ok,
            "worst_margin": res.min_margin, "failing": res.failing[:3]}


def _arm_synthesis_kw() -> tuple[Any, dict]:
    """The arm (example2) with its scenario's [synthesis] settings, as `arm-testbed synth`."""
    import argparse

    from arm_testbed.commands import synth
    from arm_testbed.model import scenario

    sc = scenario.load(SCENARIO)
    args = argparse.Namespace(theorem=None, gamma=None, minimize_gamma=False, mu=None, lam=None,
                              q=None, epsilon=None, max_gain=None, max_observer_gain=None,
                              solver=None)
    st = synth.settings(args, sc)
    return sc.system, dict(gamma=st.gamma, mu_i=st.mu_i, eps=st.eps, max_gain=st.max_gain,
                           max_observer_gain=st.max_observer_gain)


def _cells(modes: tuple[int, ...], states: tuple[int, ...]) -> list[dict]:
    """Both solvers on the random problem of each (s, n), seeded by (7, s, n)."""
    cells = []
    for s in modes:
        for n in states:
            system = random_system(s, n, np.random.default_rng([7, s, n]))
            row: dict[str, Any] = {"s": s, "n": n}
            for sv in SOLVERS:
                row[sv] = _solve_cell(system, sv, gamma=SYNTH_GAMMA)
            row["time_ratio"] = ratio(row["clarabel"]["seconds"], row["scs"]["seconds"])
            cells.append(row)
            log(f"synthesis s={s} n={n}: clarabel {row['clarabel']['seconds']:.2f} s "
                f"({row['clarabel']['status']}), scs {row['scs']['seconds']:.2f} s "
                f"({row['scs']['status']})")
    return cells


def synth_scaling(ctx: Context) -> BenchRow:
    """Theorem 4 on the arm and on the random (s, n) grid of the sizes, Clarabel against SCS;
    the target: every 3-mode problem in 0.5 s with Clarabel."""
    import cvxpy  # noqa: F401  (import cost kept out of the timings)

    arm, arm_kw = _arm_synthesis_kw()
    log("synthesis: warm-up solve (cvxpy's first compile is not timed)")
    _solve_cell(random_system(2, 2, np.random.default_rng([7, 0, 0])), "clarabel",
                gamma=SYNTH_GAMMA)
    arm_row = {sv: _solve_cell(arm, sv, **arm_kw) for sv in SOLVERS}
    cells = _cells(ctx.sizes.synth_modes, ctx.sizes.synth_states)
    three = [arm_row["clarabel"]["seconds"]] + [c["clarabel"]["seconds"] for c in cells
                                                if c["s"] == 3]
    ratios = [c["time_ratio"] for c in cells] + \
        [ratio(arm_row["clarabel"]["seconds"], arm_row["scs"]["seconds"])]
    geo = float(np.exp(np.mean(np.log(ratios))))
    worst = {sv: min((c[sv]["worst_margin"] for c in cells if c[sv]["certified"]),
                     default=None) for sv in SOLVERS}
    certified = {sv: sum(c[sv]["certified"] for c in cells) for sv in SOLVERS}
    largest = max(cells, key=lambda c: (c["s"], c["n"])) if cells else None
    return BenchRow(
        "synth_scaling", value=geo, target=0.5, met=max(three) <= 0.5,
        measured=f"3 modes (arm + random s=3): max {max(three):.3g} s with Clarabel",
        baseline=f"SCS; Clarabel/SCS time ratio {geo:.2f} (geometric mean)"
                 + (f"; largest s={largest['s']} n={largest['n']}: "
                    f"{largest['clarabel']['seconds']:.2f} s vs {largest['scs']['seconds']:.2f} s"
                    if largest else ""),
        target_text="3 modes <= 0.5 s",
        note="seconds: build + solve + numpy re-check (theorem4.synthesize); worst_margin: "
             "the smallest LMI margin over the certified problems (-lambda_max of the "
             "'< 0' blocks, lambda_min of the '> 0' ones; epsilon = 1e-6 imposed); ratio: "
             "geometric mean of the Clarabel/SCS time ratios",
        details={
            "arm": arm_row, "arm_settings": {k: v for k, v in arm_kw.items() if k != "mu_i"},
            "random_gamma": SYNTH_GAMMA, "random_open_loop_abscissa": SYNTH_ABSCISSA,
            "cells": cells, "three_mode_max_s": max(three),
            "clarabel_total_s": sum(c["clarabel"]["seconds"] for c in cells),
            "scs_total_s": sum(c["scs"]["seconds"] for c in cells),
            "certified": certified, "problems": len(cells), "worst_margin": worst,
        })
