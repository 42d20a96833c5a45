"""Ablation: the composite controller against its parts, on the same seeds.

Rows (:func:`rows`, one line each: a label, the controller file, the parameter overrides): the
designed controller (the scenario's default: decay-region gains, observer fed sat(u),
σ-modified law) and its variants with the observer fed u and/or the Theorem-4 law without
leakage, DOBC without the network, the network without the observer, state feedback only, the
Theorem-4 feasibility gains (the paper's way of designing) and the paper's printed gains
(eq. 53) with the correct adaptive-law sign. Every row runs the same episode seeds; each metric
is reported as mean, standard deviation, min and max over the seeds. Then the field's standard
baselines as plug-ins (linear ADRC with and without the mode, boundary-layer sliding mode) and,
when one is given, the user's plug-in.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from arm_testbed import paths
from arm_testbed.experiments.episode_lines import describe, extremes, run_line
from arm_testbed.harness.setup import load_setup
from arm_testbed.sim.episode import run_episode
from arm_testbed.sim.episode_stats import LIMIT_KEYS
from arm_testbed.sim.metrics import SETTLED_FROM_S
from arm_testbed.sim.montecarlo import episode_seeds
from arm_testbed.sim.workers import in_order, process_pool

TABLE_KEYS = ("x_rms", "x_final", "dob_err_rms", "nn_err_rms", "saturation_fraction",
              "dob_err_rms_settled", "nn_err_rms_settled", "x_peak_settled", "settle_time_s")
#: Columns of the markdown table (the full statistics are in the JSON rows).
SHOWN_KEYS = ("x_final", "dob_err_rms_settled", "nn_err_rms_settled", "x_peak_settled",
              "settle_time_s", "saturation_fraction")

#: Overrides for the adaptive law without leakage (Theorem 4's) and with it (Theorem 2's μ is
#: the controller file's own).
NO_LEAKAGE = {"adaptive_law": "theorem4", "mu": 0.0}


# -- the field's standard baselines as plug-in rows -----------------------------------
#: (label, plug-in TOML): run on the same seeds as the rows above (controllers/README.md).
PLUGIN_ROWS: tuple[tuple[str, str], ...] = (
    ("linear ADRC, b0 = 1/J_i (mode used)", "adrc.toml"),
    ("linear ADRC, b0 = 1/J_nominal (mode unused)", "adrc_nominal.toml"),
    ("sliding mode, boundary layer", "smc.toml"),
    ("per-mode LQR", "lqr.toml"),
    ("PID, anti-windup, gravity feed-forward", "pid.toml"),
    ("linear MPC, input and angle constraints (OSQP)", "mpc.toml"),
    ("H∞ state feedback, mode-independent", "hinf.toml"),
)


def plugin_rows(plugin=None) -> list[tuple[str, object, dict]]:
    """The baseline rows, plus a row for the user's plug-in (a PluginSpec) when given."""
    out = [(label, paths.CONTROLLERS / f, {}) for label, f in PLUGIN_ROWS]
    if plugin is not None:
        out.append((f"plug-in {plugin.spec}", plugin, {}))
    return out
# -------------------------------------------------------------------------------------------------


def rows(controller: Path | None, plugin=None) -> list[tuple[str, object, dict]]:
    """The component rows and the plug-in baselines (and the user's plug-in, when given)."""
    return _builtin_rows(controller) + plugin_rows(plugin)


def _builtin_rows(controller: Path | None) -> list[tuple[str, Path | None, dict]]:
    """(label, controller file or None for the scenario's, overrides of its parameters).
    A row is added here in one line; ``overrides`` replace ControllerParams fields."""
    feas = paths.CONTROLLERS / "example2_thm4.toml"
    return [
        ("designed: composite, observer fed sat(u), sigma-law", controller,
         {"kind": "composite", "observer_input": "applied"}),
        ("composite, observer fed u, sigma-law", controller,
         {"kind": "composite", "observer_input": "command"}),
        ("composite, observer fed sat(u), no leakage", controller,
         {"kind": "composite", "observer_input": "applied", **NO_LEAKAGE}),
        ("composite, observer fed u, no leakage", controller,
         {"kind": "composite", "observer_input": "command", **NO_LEAKAGE}),
        ("DOBC, no network (observer fed sat(u))", controller,
         {"kind": "dobc", "observer_input": "applied"}),
        ("network, no observer (sigma-law)", controller, {"kind": "nn"}),
        ("state feedback only", controller, {"kind": "state_feedback"}),
        ("feasibility gains example2_thm4 (paper's design way)", feas, {"kind": "composite"}),
        ("paper gains eq. (53), correct sign", paths.CONTROLLERS / "paper_eq53.toml",
         {"kind": "composite"}),
    ]


def law_rows(controller: Path | None) -> list[tuple[str, Path | None, dict]]:
    """The measurement behind the designed file's adaptive law (controllers/README.md): its
    gains and observer input, the law without leakage and the σ-law over μ and Q (Q a scalar,
    Q·I)."""
    base = {"kind": "composite", "observer_input": "applied"}
    return [
        ("no leakage (Theorem-4 law), Q = 1", controller, {**base, **NO_LEAKAGE, "Q": 1.0}),
        *[(f"sigma-law mu = {mu:g}, Q = {q:g}", controller,
           {**base, "adaptive_law": "theorem2", "mu": mu, "Q": q})
          for mu, q in ((0.5, 1.0), (2.0, 1.0), (8.0, 1.0), (2.0, 0.3), (2.0, 3.0))],
    ]


def network_rows(controller: Path | None) -> list[tuple[str, Path | None, dict]]:
    """Does the network pay for itself? The designed composite against DOBC alone (same gains,
    observer fed sat(u)) and against the composite without leakage."""
    base = {"observer_input": "applied"}
    return [
        ("designed composite (sigma-law)", controller, {"kind": "composite", **base}),
        ("DOBC, no network", controller, {"kind": "dobc", **base}),
        ("composite, no leakage", controller, {"kind": "composite", **base, **NO_LEAKAGE}),
    ]


def network_layout_rows(controller: Path | None) -> list[tuple[str, Path | None, dict]]:
    """Which network pays for itself (scenario example2_cogging, controllers/README.md): the
    scenario's composite (for example2_cogging: one centre at the set point, leakage-free law)
    against DOBC alone, the Example-2 design's network (5 x 5 grid, sigma-law), a layout that
    represents the cogging's shape (example2_cogging_shaped.toml) and the scenario's network
    with the design's sigma-leakage. Same gains in every row, observer fed sat(u)."""
    base = {"observer_input": "applied"}
    return [
        ("scenario's composite (its own network)", controller, {"kind": "composite", **base}),
        ("DOBC, no network", controller, {"kind": "dobc", **base}),
        ("Example-2 network: 5 x 5 grid, sigma 0.5, sigma-law mu = 2",
         paths.CONTROLLERS / "example2_design.toml", {"kind": "composite", **base}),
        ("shape-matched network: 77 centres along x1, sigma-law mu = 2",
         paths.CONTROLLERS / "example2_cogging_shaped.toml", {"kind": "composite", **base}),
        ("scenario's network with sigma-leakage mu = 2", controller,
         {"kind": "composite", **base, "adaptive_law": "theorem2", "mu": 2.0}),
    ]


#: Row sets of `arm-testbed ablate --rows`.
ROW_SETS = {"components": rows, "adaptive-law": law_rows, "network": network_rows,
            "network-layout": network_layout_rows}


def row_spec(row_set: str, controller: Path | None, plugin=None) -> list[tuple[str, object, dict]]:
    """The rows of ``row_set``; the user's plug-in joins the component rows."""
    return rows(controller, plugin) if row_set == "components" else ROW_SETS[row_set](controller)


def _job(args: tuple) -> dict:
    scenario_arg, controller, overrides, seed, duration, settled_from, *rest = args
    randomize = rest[0] if rest else None  # a --randomize file (older callers give none)
    # rest[1]: a disturbance plug-in (DisturbanceSpec), a fresh instance per episode
    disturbance = rest[1] if len(rest) > 1 else None
    overrides = dict(overrides)
    q = overrides.pop("Q", None)
    sc, params = load_setup(scenario_arg, controller, overrides)
    if randomize is not None:  # --randomize: each episode's true plant drawn from its seed
        from arm_testbed.model import scenario
        from arm_testbed.model.randomize import load_file

        sc = scenario.with_randomize(sc, load_file(randomize))
    if q is not None:  # a scalar adaptation gain: Q·I
        params = dataclasses.replace(params, Q=float(q) * np.eye(params.Q.shape[0]))
    res = run_episode(sc, params, seed=seed, duration_s=duration, settled_from_s=settled_from,
                      disturbance=disturbance)
    m = res.metrics
    m["failed"] = res.stop_reason is not None
    m["stop_reason"] = res.stop_reason
    m["randomized"] = res.randomized  # a drawn plant's values (model/randomize.py), or None
    return m


def _with_randomize(line: str | None, randomize: str | None) -> str | None:
    """A run line with ``--randomize FILE`` where the study had one."""
    if line is None or randomize is None:
        return line
    import shlex

    return f"{line} --randomize {shlex.quote(randomize)}"


def ablate(scenario_arg: str, controller: Path | None, *, episodes: int, seed: int,
           duration_s: float, workers: int | None = None, progress=None, plugin=None,
           row_set: str = "components", settled_from_s: float = SETTLED_FROM_S,
           randomize: str | None = None, disturbance=None) -> list[dict]:
    """The rows of ``row_set`` on the same ``episodes`` seeds (JSON-ready). ``randomize``: a
    ``--randomize`` file; ``disturbance``: a disturbance plug-in (DisturbanceSpec) in every
    episode, a fresh instance each, ``reset`` with the episode's seed."""
    seeds = episode_seeds(seed, episodes)
    spec = row_spec(row_set, controller, plugin)
    rand = None if randomize is None else str(randomize)
    jobs = [(scenario_arg, c, o, s, duration_s, settled_from_s, rand, disturbance)
            for (_, c, o) in spec for s in seeds]
    workers = workers or os.cpu_count() or 1
    if workers == 1:
        results = []
        for j in jobs:
            results.append(_job(j))
            if progress:
                progress(1)
    else:  # a signal raises here (Interrupted) and the workers are killed, not waited for
        with process_pool(workers) as pool:
            futures = [pool.submit(_job, j) for j in jobs]
            results = []
            for f in in_order(futures):
                results.append(f.result())
                if progress:
                    progress(1)
    table = []
    for r, (label, c, o) in enumerate(spec):
        chunk = results[r * episodes : (r + 1) * episodes]
        ok = [m for m in chunk if not m["failed"]]
        lim = [k for k in LIMIT_KEYS if all(k in m for m in chunk)]  # a scenario with [limits]
        name = getattr(c, "spec", None) or (str(c) if c else None)
        row = {"row": label, "controller": name, "overrides": o,
               "episodes": episodes, "failures": len(chunk) - len(ok),
               # each episode: its seed (as `run --seed` takes it), metrics and run line
               "per_episode": [{"row": label, "seed": s, "failed": m["failed"],
                                **{k: m[k] for k in (*TABLE_KEYS, *lim)},
                                "run": _with_randomize(run_line(scenario_arg, c, o, s,
                                                                duration_s, settled_from_s),
                                                       rand),
                                **({"randomized": {k: v["drawn"] for k, v in
                                                   m["randomized"].items()}}
                                   if m.get("randomized") else {})}
                               for s, m in zip(seeds, chunk, strict=True)]}
        for k in (*TABLE_KEYS, *lim):  # the limits' over every episode (a stop's up to it)
            vals = np.array([np.nan if m[k] is None else m[k] for m in
                             (chunk if k in LIMIT_KEYS else ok)], dtype=float)
            vals = vals[np.isfinite(vals)]
            row[k] = float(np.mean(vals)) if vals.size else None  # the mean, as before
            row[f"{k}_std"] = float(np.std(vals)) if vals.size else None
            row[f"{k}_min"] = float(np.min(vals)) if vals.size else None
            row[f"{k}_max"] = float(np.max(vals)) if vals.size else None
        table.append(row)
    return table


def _cell(r: dict, k: str) -> str:
    if r[k] is None:
        return "—"
    if k == "saturation_fraction":
        return f"{100 * r[k]:.1f} % ({100 * r[k + '_min']:.1f}–{100 * r[k + '_max']:.1f})"
    return f"{r[k]:.2g} ± {r[k + '_std']:.1g} ({r[k + '_min']:.2g}–{r[k + '_max']:.2g})"


def rerun_notes(table: list[dict], seeds: list[int]) -> list[str]:
    """The lines under the table: the episodes' seeds, and how to rerun its worst and best
    episode (by x_final) with `arm-testbed run`."""
    out = ["episode seeds (`run --seed S`, the same in every row): "
           + ", ".join(str(s) for s in seeds)]
    ends = extremes([e for r in table for e in r["per_episode"]])
    if ends:
        out += [describe("worst episode", ends[0]), describe("best episode", ends[1])]
    return out


def short_run_note(duration_s: float, settled_from_s: float) -> str | None:
    """Why the settled columns are blank: the horizon ends before the settled window starts."""
    if duration_s > settled_from_s:
        return None
    return (f"— in the t ≥ {settled_from_s:g} s columns: the {duration_s:g} s horizon ends "
            f"before the settled window starts at {settled_from_s:g} s (run longer, or lower "
            "--settled-from)")


def markdown(table: list[dict], settled_from_s: float = SETTLED_FROM_S) -> str:
    """Mean ± std (min–max) over the seeds; errors and peaks over the settled window."""
    w = f"t ≥ {settled_from_s:g} s"
    head = (f"| controller | x_final | observer err RMS, {w} | network err RMS, {w} "
            f"| max ‖x‖, {w} | settle time ‖x‖ < 0.1 (s) | saturation | failures |")
    lim = bool(table) and all("limit_violations" in r for r in table)  # [limits] posed
    if lim:
        head += " limit violations | time at a limit (s) |"
    lines = [head, "|---|---|---|---|---|---|---|---|" + ("---|---|" if lim else "")]
    for r in table:
        cells = [r["row"], *(_cell(r, k) for k in SHOWN_KEYS), f"{r['failures']}/{r['episodes']}"]
        if lim:
            cells += [_cell(r, "limit_violations"), _cell(r, "time_at_limit_s")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
