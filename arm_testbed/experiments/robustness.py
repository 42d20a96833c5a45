"""Robustness study: how the composite law, DOBC, linear ADRC and sliding mode degrade under each physical
imperfection alone, from ideal to harsh, on the same seeds in every cell.

Each imperfection is applied on its own to the scenario's stages (everything else as the
scenario gives it — the ideal paper setting for ``example2``); level 0 is that unchanged
scenario, run once per controller and shared by every imperfection's curve. Per cell: the
episodes' metrics (sim/metrics.py) reduced to mean, standard deviation, min and max over the
seeds that ran to the end, and the failure rate (episodes that diverged, went non-finite or
tripped a MuJoCo warning); on a scenario with ``[limits]`` also the joint-limit metrics
(``limit_violations``, ``limit_violation_max_rad``, ``time_at_limit_s``) over every episode.
Results are reduced in job order, so they do not depend on the number of worker processes.

Levels (ideal → harsh) and why:
- encoder: counts per revolution; the velocity then comes from the encoder by a finite
  difference through a 20 ms low-pass (an encoder-only arm has no tachometer);
- sensor noise: Gaussian noise on angle (rad) and tachometer velocity (10× the angle's, rad/s);
- measurement delay, computation delay: control ticks (1 ms each at T_c = 1 ms), up to 1 s:
  the arm is slow (J_i = 5–15 kg·m², ‖K_i‖ ≤ 10, closed-loop bandwidth ≈ 1 rad/s), so its delay
  margin is of the order of a second and a few ticks change nothing;
- actuator lag: the motor's first-order time constant (s), MuJoCo's actuator filter;
- Coulomb friction: the joint's frictionloss (N·m; ρ = 2 N·m; the heaviest payload's gravity
  torque at 0.8 rad is 0.70 N·m, so 1 N·m holds the arm wherever the motor leaves it);
- mode-detection delay: a fixed delay (s) before σ follows each switch of r;
- mode-observation error: the probability e that the detector (reporting every 0.1 s) names a
  wrong mode, spread evenly: P(σ = j | r = i) = 1 − e if j = i, else e / (s − 1).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import lru_cache
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from arm_testbed.control.params import ControllerParams
from arm_testbed.experiments import uncertainty_study
from arm_testbed.harness.setup import load_setup, resolve_controller
from arm_testbed.interrupt import worker_should_stop
from arm_testbed.model import scenario
from arm_testbed.model.mode_observation import ModeObservationConfig
from arm_testbed.model.scenario import Scenario
from arm_testbed.sim import metrics
from arm_testbed.sim.episode import run_episode
from arm_testbed.sim.episode_stats import LIMIT_KEYS
from arm_testbed.sim.montecarlo import episode_seeds
from arm_testbed.sim.workers import in_order, kill, process_pool


def _enc(sc: Scenario, v: float) -> Scenario:
    return replace(sc, sensing=replace(sc.sensing, counts_per_rev=int(v),
                                       velocity_from_encoder=True, vel_filter_tau_s=0.02,
                                       vel_noise_std_rad_s=0.0))


def _noise(sc: Scenario, v: float) -> Scenario:
    return replace(sc, sensing=replace(sc.sensing, pos_noise_std_rad=v,
                                       vel_noise_std_rad_s=10.0 * v))


def _meas_delay(sc: Scenario, v: float) -> Scenario:
    return replace(sc, sensing=replace(sc.sensing, delay_ticks=int(v)))


def _comp_delay(sc: Scenario, v: float) -> Scenario:
    return replace(sc, actuation=replace(sc.actuation, computation_delay_ticks=int(v)))


def _lag(sc: Scenario, v: float) -> Scenario:
    return replace(sc, actuation=replace(sc.actuation, time_constant_s=v))


def _friction(sc: Scenario, v: float) -> Scenario:
    return replace(sc, actuation=replace(sc.actuation, coulomb_friction_Nm=v))


def _mode_delay(sc: Scenario, v: float) -> Scenario:
    return replace(sc, mode_observation=ModeObservationConfig(kind="delayed", delay_s=v))


def _mode_error(sc: Scenario, v: float) -> Scenario:
    s = sc.system.s
    P = tuple(tuple(1.0 - v if j == i else v / (s - 1) for j in range(s)) for i in range(s))
    return replace(sc, mode_observation=ModeObservationConfig(kind="hidden", confusion=P,
                                                              observation_period_s=0.1))


@dataclass(frozen=True)
class Imperfection:
    name: str  # JSON key
    label: str  # figure and table
    unit: str
    levels: tuple[float, ...]  # harsh levels (level 0, the scenario itself, is not listed)
    apply: Callable[[Scenario, float], Scenario]


#: Harsh levels reach where each imperfection breaks the loop (probed at 30 s, seed 1): delays
#: and lags of about a second put the saturated loop into a limit cycle.
IMPERFECTIONS: tuple[Imperfection, ...] = (
    Imperfection("encoder_counts_per_rev", "encoder resolution", "counts/rev",
                 (4096, 512, 128), _enc),
    Imperfection("sensor_noise_std_rad", "sensor noise (angle std; velocity 10x)", "rad",
                 (0.002, 0.01, 0.05), _noise),
    Imperfection("measurement_delay_ticks", "measurement delay", "ticks", (10, 200, 1000),
                 _meas_delay),
    Imperfection("computation_delay_ticks", "computation delay", "ticks", (10, 200, 1000),
                 _comp_delay),
    Imperfection("actuator_time_constant_s", "actuator lag", "s", (0.01, 0.2, 1.0), _lag),
    Imperfection("coulomb_friction_Nm", "Coulomb friction", "N·m", (0.05, 0.3, 1.0), _friction),
    Imperfection("mode_detection_delay_s", "mode-detection delay", "s", (0.2, 1.0, 5.0),
                 _mode_delay),
    Imperfection("mode_observation_error", "mode-observation error P(σ≠r)", "", (0.1, 0.3, 0.6),
                 _mode_error),
)
#: The world leaving the design model (experiments/uncertainty_study.py): not in the default
#: study; ``--only`` selects them.
UNCERTAINTIES: tuple[Imperfection, ...] = (
    Imperfection("load_std", "load torque (colored noise, τ = 0.5 s)", "N·m std",
                 (0.1, 0.2, 0.4), uncertainty_study.load_std),
    Imperfection("payload_mismatch", "payload mass mismatch (± fraction)", "fraction",
                 (0.1, 0.3, 0.5), uncertainty_study.payload_mismatch),
)
BY_NAME = {imp.name: imp for imp in IMPERFECTIONS + UNCERTAINTIES}

#: (label, controller file, overrides) of the controllers compared, on the same seeds per cell.
#: ``None``: the study's composite design (the scenario's default controller file, or the
#: ``--controller`` given), run as the composite law and as DOBC (the same file, so the same K_i,
#: L and observer input; kind "dobc" drops the network). The baselines are the plug-ins the
#: ablation runs (experiments/ablation.py PLUGIN_ROWS; controllers/README.md): linear ADRC with
#: b0 = 1/J of the believed mode, boundary-layer sliding mode, per-mode LQR, anti-windup PID,
#: linear MPC and mode-independent H∞ state feedback.
#: They read the same sensed y
#: and believed mode σ, and their torque goes through the same delay, motor and friction.
CONTROLLERS: tuple[tuple[str, str | None, dict], ...] = (
    ("composite", None, {"kind": "composite"}),
    ("DOBC", None, {"kind": "dobc"}),
    ("ADRC", "adrc.toml", {}),
    ("SMC", "smc.toml", {}),
    ("LQR", "lqr.toml", {}),
    ("PID", "pid.toml", {}),
    ("MPC", "mpc.toml", {}),
    ("Hinf", "hinf.toml", {}),
)
#: The plug-in baselines carry Example 2's arm in their data (J_i, m_i g L, or the mode table
#: they name): they join the study only on a MuJoCo-arm scenario with as many modes as their
#: files list (controllers_for).
#: Metrics reduced per cell (each: mean, std, min, max over the seeds that finished).
CELL_METRICS = ("x_final", "dob_err_rms", "nn_err_rms", "saturation_fraction", "x_rms")
#: A cell is "degraded" when its mean x_final exceeds this factor times the ideal cell's, or
#: any episode failed.
DEGRADED_FACTOR = 2.0
FAILURE_REASONS = ("diverged", "nonfinite", "mujoco_warning", "controller_error",
                   "disturbance_error")
#: The composite law's estimation errors (whole-run and settled), undefined for a plug-in.
ESTIMATE_METRICS = ("dob_err_rms", "nn_err_rms", "dob_err_rms_settled", "nn_err_rms_settled")


def _settled_keys() -> tuple[str, ...]:
    """Settled error metrics when sim/metrics.py provides them, else the whole-run ones."""
    keys = set(metrics.METRIC_KEYS)
    out = []
    for k in CELL_METRICS:
        settled = k.replace("_rms", "_rms_settled")
        out.append(settled if k in ("dob_err_rms", "nn_err_rms") and settled in keys else k)
    return tuple(out)


@lru_cache(maxsize=4)
def _setup(scenario_arg: str, controller: Path | None, overrides: tuple,
           randomize: str | None = None) -> tuple:
    """The scenario and controller, read once per worker process (both are immutable);
    ``randomize``: a ``--randomize`` file replacing the scenario's [randomize]."""
    sc, params = load_setup(scenario_arg, controller, dict(overrides))
    if randomize is not None:
        from arm_testbed.model.randomize import load_file

        sc = scenario.with_randomize(sc, load_file(randomize))
    return sc, params


def controllers_for(scenario_arg: str, controller: Path | None = None
                    ) -> list[tuple[str, object, dict]]:
    """(label, controller — a file, or None for the scenario's —, overrides) of the study's
    controllers on this scenario: the composite design and DOBC always, the plug-in baselines
    on a MuJoCo arm whose mode count their data match."""
    from arm_testbed import paths

    sc = scenario.load(scenario_arg)
    out = []
    for label, file, over in CONTROLLERS:
        if file is None:
            out.append((label, controller, over))
            continue
        if sc.backend != "mujoco":
            continue
        spec = resolve_controller(sc, paths.CONTROLLERS / file)
        n = len(spec.kwargs.get("inertia_kgm2", ())) if not isinstance(spec, ControllerParams) \
            else 0
        if not n and "model" in getattr(spec, "kwargs", {}):  # LQR, PID, MPC, H∞: their table
            from arm_testbed.control.lqr import load_model

            n = load_model(spec.kwargs["model"]).s
        if n == sc.system.s:
            out.append((label, paths.CONTROLLERS / file, over))
    return out


@lru_cache(maxsize=4)
def _certificate(scenario_arg: str, design: Path | None, randomize: str | None) -> tuple | None:
    """(P1, c) of the composite design's certified ellipsoids (the design model's ρ)."""
    from arm_testbed.synthesis.ellipsoid import certificate

    sc, params = _setup(scenario_arg, design, (("kind", "composite"),), randomize)
    return certificate(params, sc.system.torque_limit)


def _job(args: tuple, should_stop=worker_should_stop) -> dict:
    scenario_arg, controller, overrides, imp_name, level, seed, duration, *rest = args
    randomize = rest[0] if rest else None  # a --randomize file (older callers give none)
    # rest[2]: a disturbance plug-in (DisturbanceSpec), a fresh instance per episode
    disturbance = rest[2] if len(rest) > 2 else None
    if should_stop():  # queued before the signal: skip it
        return {"stop_reason": "interrupted"}
    sc, params = _setup(scenario_arg, controller, tuple(sorted(overrides.items())), randomize)
    if imp_name is not None:
        sc = BY_NAME[imp_name].apply(sc, level)
    # rest[1]: the composite design, whose certified set every episode is checked against
    held = uncertainty_study.Containment(
        _certificate(scenario_arg, rest[1], randomize) if len(rest) > 1 else None)
    res = run_episode(sc, params, seed=seed, duration_s=duration, should_stop=should_stop,
                      on_block=held, disturbance=disturbance)
    m = dict(res.metrics)  # streamed over the kernel's blocks
    if not isinstance(params, ControllerParams):  # a plug-in has no d̂0 and no θ̂ᵀξ: its
        for k in ESTIMATE_METRICS:  # "errors" would be |d0|, |f| themselves, not estimates
            if k in m:
                m[k] = None
    m["stop_reason"] = res.stop_reason
    m["randomized"] = res.randomized  # a drawn plant's values (model/randomize.py), or None
    m["inside_certified"] = held.inside(res.stop_reason is not None)
    return m


@dataclass(frozen=True)
class Cell:
    controller: str
    imperfection: str | None  # None: the ideal (unchanged) scenario
    level: float


def cells(labels: list[str] | None = None,
          imperfections: tuple[Imperfection, ...] = IMPERFECTIONS) -> list[Cell]:
    """The study's cells, per controller (default: all of CONTROLLERS) the ideal one first."""
    out = []
    for label in labels if labels is not None else [c[0] for c in CONTROLLERS]:
        out.append(Cell(label, None, 0.0))
        for imp in imperfections:
            out.extend(Cell(label, imp.name, v) for v in imp.levels)
    return out


def _stats(vals: list[float]) -> dict:
    a = np.asarray(vals, dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"mean": None, "std": None, "min": None, "max": None}
    return {"mean": float(np.mean(a)), "std": float(np.std(a, ddof=1)) if a.size > 1 else 0.0,
            "min": float(np.min(a)), "max": float(np.max(a))}


def study(scenario_arg: str, controller: Path | None, *, episodes: int, seed: int,
          duration_s: float, workers: int | None = None, progress=None, stop=None,
          randomize: str | None = None,
          imperfections: tuple[Imperfection, ...] = IMPERFECTIONS,
          labels: list[str] | None = None, disturbance=None) -> dict:
    """Run every cell on the same ``episodes`` seeds; the study's JSON-ready result.
    ``randomize``: a ``--randomize`` file (each episode's true plant drawn from its seed);
    ``imperfections``: those studied (default: the physical ones; UNCERTAINTIES too);
    ``labels``: the controllers run (default: all of controllers_for's);
    ``disturbance``: a disturbance plug-in (DisturbanceSpec) in every episode, a fresh instance
    each, ``reset`` with the episode's seed (its code loaded again in each worker)."""
    seeds = episode_seeds(seed, episodes)
    ctrls = {label: (c, o) for label, c, o in controllers_for(scenario_arg, controller)
             if labels is None or label in labels}
    spec = cells(list(ctrls), imperfections)
    rand = None if randomize is None else str(randomize)
    jobs = [(scenario_arg, *ctrls[c.controller], c.imperfection, c.level, s, duration_s, rand,
             controller, disturbance) for c in spec for s in seeds]
    stop = stop or (lambda: False)
    workers = workers or os.cpu_count() or 1
    results: list[dict] = []
    if workers == 1:
        for j in jobs:
            if stop():
                break
            results.append(_job(j, should_stop=stop))
            if progress:
                progress(1)
    else:
        event = get_context().Event()
        if hasattr(stop, "attach"):
            stop.attach(event)
        with process_pool(workers, event) as pool:
            futures = [pool.submit(_job, j) for j in jobs]
            for f in in_order(futures, stop):  # in order: a deterministic reduction
                results.append(f.result())
                if progress:
                    progress(1)
            if stop():  # the workers are killed, not waited for (their cells are incomplete)
                event.set()
                kill(pool)
    keys = _settled_keys()
    table = []
    for i, c in enumerate(spec):
        chunk = results[i * episodes:(i + 1) * episodes]
        if len(chunk) < episodes or any(m["stop_reason"] == "interrupted" for m in chunk):
            break  # the study was stopped inside this cell: report only the complete ones
        ok = [m for m in chunk if m["stop_reason"] is None]
        failed = [m["stop_reason"] for m in chunk if m["stop_reason"] in FAILURE_REASONS]
        row = {"controller": c.controller, "imperfection": c.imperfection or "ideal",
               "level": c.level, "episodes": episodes, "failures": len(failed),
               "failure_rate": len(failed) / episodes, "stop_reasons": sorted(set(failed))}
        for k in keys:
            row[k] = _stats([m[k] for m in ok])
        inside = [m.get("inside_certified") for m in chunk]
        # episodes inside the composite design's certified ellipsoids at every tick
        row["inside_certified_fraction"] = (None if None in inside
                                            else sum(inside) / episodes)
        lim = [k for k in LIMIT_KEYS if all(k in m for m in chunk)]  # a scenario with [limits]
        for k in lim:  # every episode's, a stopped one's up to its stop
            row[k] = _stats([m[k] for m in chunk])
        row["per_episode"] = [{"seed": sd, "failed": m["stop_reason"] is not None,
                               "x_final": m.get("x_final"),
                               "inside_certified": m.get("inside_certified"),
                               **{k: m[k] for k in lim}, **_drawn(m)}
                              for sd, m in zip(seeds, chunk, strict=True)]
        table.append(row)
    return {"seeds": seeds, "metrics": list(keys), "cells": table,
            "complete": len(table) == len(spec),
            "imperfections": [{"name": imp.name, "label": imp.label, "unit": imp.unit,
                               "levels": [0.0, *imp.levels]} for imp in imperfections],
            "controllers": list(ctrls),
            "breaks_first": breaks_first(table)}


def _drawn(m: dict) -> dict:
    """An episode's ``randomized`` (its drawn plant's values) where it had one."""
    r = m.get("randomized")
    return {"randomized": {k: v["drawn"] for k, v in r.items()}} if r else {}


def curve(table: list[dict], controller: str, imp: Imperfection, key: str) -> list[dict | None]:
    """The cells of one degradation curve, level 0 (the ideal cell) first; None where missing."""
    by = {(r["controller"], r["imperfection"], r["level"]): r for r in table}
    levels = [("ideal", 0.0)] + [(imp.name, v) for v in imp.levels]
    got = [by.get((controller, n, v)) for n, v in levels]
    return [None if r is None else r[key] for r in got]


def breaks_first(table: list[dict]) -> dict:
    """Per controller and imperfection, the mildest level whose mean x_final exceeds
    DEGRADED_FACTOR × the ideal cell's, or at which an episode failed (None: none does)."""
    out: dict[str, dict[str, float | None]] = {}
    ideal = {r["controller"]: r for r in table if r["imperfection"] == "ideal"}
    for r in table:
        if r["imperfection"] == "ideal" or r["controller"] not in ideal:
            continue
        ref = ideal[r["controller"]]["x_final"]["mean"]
        per = out.setdefault(r["controller"], {})
        per.setdefault(r["imperfection"], None)
        if per[r["imperfection"]] is not None:
            continue
        xf = r["x_final"]["mean"]
        if r["failures"] or xf is None or (ref is not None and xf > DEGRADED_FACTOR * ref):
            per[r["imperfection"]] = r["level"]
    return out


def _fmt(s: dict | None, pct: bool = False) -> str:
    if not s or s.get("mean") is None:
        return "—"
    if pct:
        return f"{100 * s['mean']:.1f} %"
    return f"{s['mean']:.3g} ± {s['std']:.2g}"


def rerun_notes(res: dict, scenario_arg: str, controller: Path | None, duration_s: float,
                randomize: str | Path | None = None,
                disturbance: tuple[str, Path | None] | None = None) -> list[str]:
    """The episodes' seeds and `run` lines for the worst and best episode (x_final) of the
    ideal cells: a cell with an imperfection changes the scenario in memory, which no `run`
    flag does. ``randomize``: the study's ``--randomize`` file (added to the lines);
    ``disturbance``: its ``--disturbance`` spec and ``--disturbance-params`` file, likewise."""
    from arm_testbed.experiments.ablation import _with_randomize
    from arm_testbed.experiments.episode_lines import (
        describe,
        disturbance_flags,
        extremes,
        run_line,
    )

    spec = {label: (c, o) for label, c, o in controllers_for(scenario_arg, controller)}
    ideal = []
    for r in res["cells"]:
        if r["imperfection"] != "ideal":
            continue
        c, o = spec[r["controller"]]
        ideal += [{**e, "row": f"{r['controller']}, ideal",
                   "run": disturbance_flags(_with_randomize(
                       run_line(scenario_arg, c, o, e["seed"], duration_s),
                       None if randomize is None else str(randomize)), *(disturbance or (None,)))}
                  for e in r["per_episode"]]
    out = ["episode seeds (`run --seed S`, the same in every cell): "
           + ", ".join(str(s) for s in res["seeds"])]
    ends = extremes(ideal)
    if ends:
        out += [describe("worst ideal-cell episode", ends[0]),
                describe("best ideal-cell episode", ends[1]),
                "(a cell with an imperfection applies it to the scenario in memory: rerun it "
                "with the study, or put the imperfection into a scenario file)"]
    return out


def markdown(res: dict) -> str:
    """The study as a markdown table: one row per imperfection level, every controller (the
    estimation-error columns only for the controllers that have the estimates)."""
    ctrls = res["controllers"]
    dob, nn = res["metrics"][1], res["metrics"][2]
    by = {(r["controller"], r["imperfection"], r["level"]): r for r in res["cells"]}

    def has(c: str, k: str) -> bool:
        return any(r[k]["mean"] is not None for (cc, _, _), r in by.items() if cc == c)

    cols = [("x_final", c) for c in ctrls] + [(k, c) for k in (dob, nn) for c in ctrls
                                              if has(c, k)]
    # a scenario with [limits]: the joint-limit violations per episode, per controller
    lim = [c for c in ctrls if any("limit_violations" in r for (cc, _, _), r in by.items()
                                   if cc == c)]
    head = ["imperfection", "level", *(f"{k} {c}" for k, c in cols),
            *(f"saturation {c}" for c in ctrls), *(f"limit violations {c}" for c in lim),
            "failures " + " / ".join(ctrls)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    rows = [("ideal", "ideal", 0.0, "")]
    for imp in res["imperfections"]:
        rows += [(imp["name"], imp["label"], v, imp["unit"]) for v in imp["levels"][1:]]
    for name, label, v, unit in rows:
        got = {c: by.get((c, name, v)) for c in ctrls}
        if not any(got.values()):
            continue
        cells_ = [label, "—" if name == "ideal" else f"{v:g} {unit}".strip()]
        cells_ += [_fmt(got[c][k]) if got[c] else "—" for k, c in cols]
        cells_ += [_fmt(got[c]["saturation_fraction"], pct=True) if got[c] else "—"
                   for c in ctrls]
        cells_ += [_fmt(got[c].get("limit_violations")) if got[c] else "—" for c in lim]
        cells_.append(" / ".join(f"{g['failures']}" if g else "—" for g in got.values())
                      + f" of {next(g for g in got.values() if g)['episodes']}")
        lines.append("| " + " | ".join(cells_) + " |")
    return "\n".join(lines)


def figure(res: dict, path: Path, title: str = "") -> Path:
    """Degradation curves: per imperfection, x_final and the observer error against the level
    (mean, with the min–max band over seeds), one line per controller."""
    from arm_testbed.experiments import figures

    curves = []
    for imp in IMPERFECTIONS:
        for key in ("x_final", res["metrics"][1]):
            lines = {c: curve(res["cells"], c, imp, key) for c in res["controllers"]}
            curves.append((imp.label, imp.unit, [0.0, *imp.levels], key, lines))
    return figures.degradation_curves(curves, path, title=title)
