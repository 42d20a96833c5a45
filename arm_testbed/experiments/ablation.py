"""Ablation: the composite controller against its parts, on the same seeds.

Rows: composite (observer fed u, the paper's), composite with the observer fed sat(u), DOBC
without the network, the network without the observer, state feedback only, and the paper's
printed gains (eq. 53) with the correct adaptive-law sign.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from arm_testbed import paths
from arm_testbed.commands.runner import load_setup
from arm_testbed.sim.episode import run_episode
from arm_testbed.sim.montecarlo import episode_seeds

TABLE_KEYS = ("x_rms", "x_final", "dob_err_rms", "nn_err_rms", "saturation_fraction")


def rows(controller: Path | None) -> list[tuple[str, Path | None, dict]]:
    """(label, controller file or None for the scenario's, overrides)."""
    return [
        ("composite (observer fed u, paper)", controller, {"kind": "composite",
                                                           "observer_input": "command"}),
        ("composite (observer fed sat(u))", controller, {"kind": "composite",
                                                         "observer_input": "applied"}),
        ("DOBC, no network", controller, {"kind": "dobc"}),
        ("network, no observer", controller, {"kind": "nn"}),
        ("state feedback only", controller, {"kind": "state_feedback"}),
        ("paper gains eq. (53), correct sign", paths.CONTROLLERS / "paper_eq53.toml",
         {"kind": "composite"}),
    ]


def _job(args: tuple) -> dict:
    scenario_arg, controller, overrides, seed, duration = args
    sc, params = load_setup(scenario_arg, controller, overrides)
    res = run_episode(sc, params, seed=seed, duration_s=duration)
    m = res.metrics
    m["failed"] = res.stop_reason is not None
    m["stop_reason"] = res.stop_reason
    return m


def ablate(scenario_arg: str, controller: Path | None, *, episodes: int, seed: int,
           duration_s: float, workers: int | None = None, progress=None) -> list[dict]:
    seeds = episode_seeds(seed, episodes)
    spec = rows(controller)
    jobs = [(scenario_arg, c, o, s, duration_s) for (_, c, o) in spec for s in seeds]
    workers = workers or os.cpu_count() or 1
    if workers == 1:
        results = []
        for j in jobs:
            results.append(_job(j))
            if progress:
                progress(1)
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(_job, j) for j in jobs]
            results = []
            for f in futures:
                results.append(f.result())
                if progress:
                    progress(1)
    table = []
    for r, (label, c, o) in enumerate(spec):
        chunk = results[r * episodes : (r + 1) * episodes]
        ok = [m for m in chunk if not m["failed"]]
        row = {"row": label, "controller": str(c) if c else None, "overrides": o,
               "episodes": episodes, "failures": len(chunk) - len(ok)}
        for k in TABLE_KEYS:
            vals = np.array([m[k] for m in ok], dtype=float)
            row[k] = float(np.mean(vals)) if vals.size else None
        table.append(row)
    return table


def markdown(table: list[dict]) -> str:
    head = "| controller | x_rms | x_final | dob_err_rms | nn_err_rms | saturation | failures |"
    lines = [head, "|---|---|---|---|---|---|---|"]
    for r in table:
        cells = [r["row"]]
        for k in TABLE_KEYS:
            v = r[k]
            cells.append("—" if v is None else (f"{100 * v:.1f} %" if k == "saturation_fraction"
                                                else f"{v:.4g}"))
        cells.append(f"{r['failures']}/{r['episodes']}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
