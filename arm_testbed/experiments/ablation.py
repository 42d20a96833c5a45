"""Ablation: the composite controller against its parts, on the same seeds.

Rows: composite (observer fed u, the paper's), composite with the observer fed sat(u), DOBC
without the network, the network without the observer, state feedback only, the paper's
printed gains (eq. 53) with the correct adaptive-law sign; then the field's standard baselines
as plug-ins (linear ADRC with and without the mode, boundary-layer sliding mode) and, when one
is given, the user's plug-in.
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


# -- the field's standard baselines as plug-in rows (issue 14) -----------------------------------
#: (label, plug-in TOML): run on the same seeds as the rows above (controllers/README.md).
PLUGIN_ROWS: tuple[tuple[str, str], ...] = (
    ("linear ADRC, b0 = 1/J_i (mode used)", "adrc.toml"),
    ("linear ADRC, b0 = 1/J_nominal (mode unused)", "adrc_nominal.toml"),
    ("sliding mode, boundary layer", "smc.toml"),
)


def plugin_rows(plugin=None) -> list[tuple[str, object, dict]]:
    """The baseline rows, plus a row for the user's plug-in (a PluginSpec) when given."""
    out = [(label, paths.CONTROLLERS / f, {}) for label, f in PLUGIN_ROWS]
    if plugin is not None:
        out.append((f"plug-in {plugin.spec}", plugin, {}))
    return out
# -------------------------------------------------------------------------------------------------


def rows(controller: Path | None, plugin=None) -> list[tuple[str, Path | None, dict]]:
    """(label, controller file or None for the scenario's, overrides)."""
    return _builtin_rows(controller) + plugin_rows(plugin)


def _builtin_rows(controller: Path | None) -> list[tuple[str, Path | None, dict]]:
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
           duration_s: float, workers: int | None = None, progress=None, plugin=None
           ) -> list[dict]:
    seeds = episode_seeds(seed, episodes)
    spec = rows(controller, plugin)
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
        name = getattr(c, "spec", None) or (str(c) if c else None)
        row = {"row": label, "controller": name, "overrides": o,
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
