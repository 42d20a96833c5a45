"""`arm-testbed synth`: LMI synthesis of the composite controller's gains (Theorems 2 and 4).

Settings come from the flags, else from the scenario's [synthesis] table, else from the paper
(Theorem 4, γ = 1, μ_i = 1; Theorem 2: λ = 1, μ_i = 1 and q = 0.1, our choice). The gain file
is written only for a certified solution: solver status ``optimal`` and every LMI block
re-checked in numpy. Otherwise the exit code is 1 and the message names the solver status and
the failing block(s).
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from arm_testbed import paths
from arm_testbed.errors import InputError, SynthesisError
from arm_testbed.model import scenario
from arm_testbed.model.config import Table

if TYPE_CHECKING:  # cvxpy is imported only when a command runs (it costs ~1.5 s)
    from arm_testbed.synthesis.lmi import SynthesisResult

from arm_testbed.flags.synth import (  # noqa: F401  (the defaults --help shows)
    HELP_EPSILON,
    HELP_LAMBDA,
    HELP_Q,
    SOLVER_NAMES,
)

CLI = "command line"


@dataclass(frozen=True)
class Settings:
    theorem: int
    gamma: float | None  # None: minimise γ²
    mu_i: list[float]
    lam: float
    q: float
    eps: float
    max_gain: float | None
    max_observer_gain: float | None
    solver: str
    closed_loop_decay: float = 0.0  # α_x (1/s), Theorem 4 decay region
    observer_decay: float = 0.0  # α_o (1/s)
    maximize_decay: str | None = None  # observer | closed-loop | both
    observer_input: str = "command"  # written to the controller file
    adaptive_law: str | None = None  # None: the theorem's own law
    leakage: float | None = None  # σ-modification μ written with adaptive_law theorem2
    adaptation_gain: float | None = None  # Q written to the file


def _positive(value: float | None, key: str, source: str = CLI) -> float | None:
    if value is not None and not (np.isfinite(value) and value > 0):
        raise InputError(source, key, f"must be a finite number > 0, got {value}")
    return value


def _mu_list(raw: Any, s: int, source: str, key: str) -> list[float]:
    vals = [raw] if not isinstance(raw, list) else raw
    if not vals or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in vals):
        raise InputError(source, key, "must be a number or a list of numbers")
    vals = [float(v) for v in vals]
    if len(vals) == 1:
        vals = vals * s
    if len(vals) != s:
        raise InputError(source, key, f"needs 1 or {s} values (one per mode), got {len(vals)}")
    for v in vals:
        _positive(v, key, source)
    return vals


def settings(args, sc: scenario.Scenario) -> Settings:
    """Flags over the scenario's [synthesis] table over the paper's defaults."""
    from arm_testbed.synthesis import theorem2
    from arm_testbed.synthesis.lmi import EPSILON, SOLVERS

    src = str(sc.path)
    t = Table(dict(sc.synthesis), src, "synthesis")
    s = sc.system.s
    theorem = t.int("theorem", 4)
    if theorem not in (2, 4):
        raise t.error("theorem", f"must be 2 or 4, got {theorem}")
    gamma = t.optional_float("gamma", positive=True)
    minimize = t.bool("minimize_gamma", False)
    mu_raw = t.data.get("mu", 1.0)
    t._used.add("mu")
    mu_i = _mu_list(mu_raw, s, src, "synthesis.mu")
    lam = t.float("lambda", theorem2.LAMBDA, positive=True)
    q = t.float("q", theorem2.Q_DECAY, positive=True)
    eps = t.float("epsilon", EPSILON, positive=True)
    max_gain = t.optional_float("max_gain", positive=True)
    max_obs = t.optional_float("max_observer_gain", positive=True)
    solver = t.str("solver", "clarabel", choices=tuple(SOLVERS))
    t.done()

    if args.theorem is not None:
        theorem = args.theorem
    if args.gamma is not None or args.minimize_gamma:
        gamma = _positive(args.gamma, "--gamma")
        minimize = bool(args.minimize_gamma)
    if theorem == 2 and (args.gamma is not None or args.minimize_gamma):
        raise InputError(CLI, "--gamma" if args.gamma is not None else "--minimize-gamma",
                         "Theorem 2 has no attenuation level gamma (use --theorem 4)")
    if args.mu is not None:
        mu_i = _mu_list(list(args.mu), s, CLI, "--mu")
    lam = _positive(args.lam, "--lambda") or lam
    q = _positive(args.q, "--q") or q
    eps = _positive(args.epsilon, "--epsilon") or eps
    if args.max_gain is not None:
        max_gain = _positive(args.max_gain, "--max-gain")
    if args.max_observer_gain is not None:
        max_obs = _positive(args.max_observer_gain, "--max-observer-gain")
    if max_obs is None:
        max_obs = max_gain
    solver = args.solver or solver
    if theorem == 4 and not minimize and gamma is None:
        gamma = 1.0
    ax = getattr(args, "closed_loop_decay", None)
    ao = getattr(args, "observer_decay", None)
    for val, key in ((ax, "--closed-loop-decay"), (ao, "--observer-decay")):
        if val is not None and not (np.isfinite(val) and val >= 0):
            raise InputError(CLI, key, f"must be a finite number >= 0, got {val}")
    maximize = getattr(args, "maximize_decay", None)
    if theorem == 2 and (ax or ao or maximize):
        raise InputError(CLI, "--maximize-decay" if maximize else
                         ("--observer-decay" if ao else "--closed-loop-decay"),
                         "decay regions are added to Theorem 4's LMIs (use --theorem 4)")
    law = getattr(args, "adaptive_law", None)
    leakage = _positive(getattr(args, "leakage", None), "--leakage")
    qgain = _positive(getattr(args, "adaptation_gain", None), "--adaptation-gain")
    if law == "theorem2" and theorem == 4 and leakage is None:
        raise InputError(CLI, "--leakage", "the theorem2 law on Theorem 4 gains needs the "
                         "sigma-modification mu (--leakage MU)")
    if leakage is not None and (law or ("theorem2" if theorem == 2 else "theorem4")) != "theorem2":
        raise InputError(CLI, "--leakage", "only the theorem2 (sigma-modified) law has a leakage")
    return Settings(theorem, None if (theorem == 4 and minimize) else gamma, mu_i, lam, q, eps,
                    max_gain, max_obs, solver, ax or 0.0, ao or 0.0, maximize,
                    getattr(args, "observer_input", None) or "command", law, leakage, qgain)


def command_line(sc: scenario.Scenario, st: Settings, out: Path) -> str:
    parts = ["arm-testbed synth", f"--scenario {sc.name}", f"--theorem {st.theorem}"]
    if st.theorem == 4:
        parts.append("--minimize-gamma" if st.gamma is None else f"--gamma {st.gamma:g}")
    else:
        parts += [f"--lambda {st.lam:g}", f"--q {st.q:g}"]
    parts.append("--mu " + " ".join(f"{m:g}" for m in st.mu_i))
    if st.max_gain is not None:
        parts.append(f"--max-gain {st.max_gain:g}")
    if st.max_observer_gain is not None and st.max_observer_gain != st.max_gain:
        parts.append(f"--max-observer-gain {st.max_observer_gain:g}")
    from arm_testbed.synthesis.toml_out import relative

    if st.maximize_decay is not None:
        parts.append(f"--maximize-decay {st.maximize_decay}")
    if st.closed_loop_decay and st.maximize_decay not in ("closed-loop", "both"):
        parts.append(f"--closed-loop-decay {st.closed_loop_decay:g}")
    if st.observer_decay and st.maximize_decay not in ("observer", "both"):
        parts.append(f"--observer-decay {st.observer_decay:g}")
    if st.observer_input != "command":
        parts.append(f"--observer-input {st.observer_input}")
    if st.adaptive_law is not None:
        parts.append(f"--adaptive-law {st.adaptive_law}")
    if st.leakage is not None:
        parts.append(f"--leakage {st.leakage:g}")
    if st.adaptation_gain is not None:
        parts.append(f"--adaptation-gain {st.adaptation_gain:g}")
    parts += [f"--epsilon {st.eps:g}", f"--solver {st.solver}", f"--out {relative(out)}"]
    return " ".join(parts)


def run_synthesis(sc: scenario.Scenario, st: Settings) -> SynthesisResult:
    from arm_testbed.synthesis import theorem2, theorem4

    if st.theorem == 4 and st.maximize_decay is not None:
        # nothing is written before the bisection ends: SIGINT/SIGTERM between solves stop it
        return theorem4.maximize_decay(
            sc.system, st.maximize_decay, gamma=st.gamma, mu_i=st.mu_i, eps=st.eps,
            max_gain=st.max_gain, max_observer_gain=st.max_observer_gain, solver=st.solver,
            alpha_x=st.closed_loop_decay, alpha_o=st.observer_decay)
    if st.theorem == 4:
        return theorem4.synthesize(sc.system, gamma=st.gamma, mu_i=st.mu_i, eps=st.eps,
                                   max_gain=st.max_gain, max_observer_gain=st.max_observer_gain,
                                   solver=st.solver, alpha_x=st.closed_loop_decay,
                                   alpha_o=st.observer_decay)
    return theorem2.synthesize(sc.system, lam=st.lam, q=st.q, mu_i=st.mu_i, eps=st.eps,
                               max_gain=st.max_gain, max_observer_gain=st.max_observer_gain,
                               solver=st.solver)


def failure_message(r: SynthesisResult) -> str:
    head = f"Theorem {r.theorem} synthesis failed: solver status '{r.status}' ({r.solver})"
    if r.status == "optimal" and r.failing:
        worst = ", ".join(
            f"{n} (margin {r.margins[n]:.3g})" if n in r.margins else n for n in r.failing)
        body = f"numpy re-check failed for block(s): {worst}"
    elif r.failing:
        body = r.detail or f"failing block(s): {', '.join(r.failing)}"
    else:
        body = r.detail or "no failing block could be singled out"
    return f"{head}; {body}; no gain file written"


def law_settings(st: Settings) -> dict[str, Any]:
    """What the controller file's [controller]/[adaptation] get beyond the theorem's default."""
    return {"observer_input": st.observer_input, "adaptive_law": st.adaptive_law,
            "mu": st.leakage, "Q": st.adaptation_gain}


def main(args) -> int:
    sc = scenario.load(args.scenario)
    st = settings(args, sc)
    # never onto a shipped controller by default: logs/, and an existing file only with --force
    out = args.out if args.out is not None else paths.LOGS / f"{sc.name}_thm{st.theorem}.toml"
    paths.check_new(out, args.force, "pass --force to overwrite it, or --out to write elsewhere")
    if args.out is None:
        out.parent.mkdir(parents=True, exist_ok=True)
    from arm_testbed.synthesis.toml_out import write_controller

    r = run_synthesis(sc, st)
    from arm_testbed.synthesis import containment

    want = containment.request(args, sc, st)
    if want is not None and r.ok:
        r = containment.design(sc, st, r, want)
    if not r.ok:
        msg = failure_message(r)
        if args.json:
            print(json.dumps(_json(r, None, sc, st, error=msg)))
            print(f"arm-testbed: {msg}", file=sys.stderr)
            return SynthesisError.exit_code
        raise SynthesisError(msg)
    written = write_controller(Path(out), r, sc, command_line(sc, st, Path(out))
                               + containment.flags(want), law=law_settings(st))
    if args.json:
        print(json.dumps(_json(r, written, sc, st)))
    else:
        _print(r, written, sc, st)
    return 0


def _json(r: SynthesisResult, out: Path | None, sc: scenario.Scenario, st: Settings,
          error: str | None = None) -> dict:
    d: dict[str, Any] = {
        "status": r.status,
        "certified": r.ok,
        "theorem": r.theorem,
        "scenario": sc.name,
        "gamma": r.gamma if r.ok else None,
        "K": r.K.tolist() if r.ok else None,
        "L": r.L.tolist() if r.ok else None,
        "solve_s": r.solve_s,
        "min_margin": r.min_margin if r.ok else None,
        "epsilon": r.epsilon,
        "solver": r.solver,
        "max_gain": r.max_gain,
        "max_observer_gain": r.max_observer_gain,
        "mu_i": r.mu_i,
        "out": str(out) if out is not None else None,
        "failing": r.failing,
    }
    if r.theorem == 2:
        d.update(mu=r.mu if r.ok else None, Q=r.Q if r.ok else None, q=st.q, **{"lambda": st.lam})
    if r.ok:
        from arm_testbed.synthesis.lmi import hurwitz_report

        h = hurwitz_report(sc.system, r.K, r.L)
        d.update(closed_loop_hurwitz=h["closed_loop_hurwitz"],
                 observer_hurwitz=h["observer_hurwitz"],
                 observer_poles_max_real=max(float(e.real.max()) for e in h["observer_eig"]),
                 closed_loop_poles_max_real=max(float(e.real.max())
                                                for e in h["closed_loop_eig"]))
    if r.theorem == 4:
        d.update(observer_decay=r.observer_decay if r.ok else None,
                 closed_loop_decay=r.closed_loop_decay if r.ok else None,
                 maximize_decay=st.maximize_decay,
                 decay_bracket=list(r.decay_bracket) if r.decay_bracket else None)
    if r.certified_set is not None:
        from arm_testbed.synthesis import containment

        d.update(containment.json_keys(r))
    if error:
        d["error"] = error
    return d


def _fmt(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{x:.4f}" for x in np.ravel(v)) + "]"


def _eig(e: np.ndarray) -> str:
    return ", ".join(f"{z.real:.3g}{z.imag:+.3g}j" if abs(z.imag) > 1e-12 else f"{z.real:.3g}"
                     for z in e)


def _print(r: SynthesisResult, out: Path, sc: scenario.Scenario, st: Settings) -> None:
    if r.theorem == 4:
        how = "minimised" if st.gamma is None else "prescribed"
        what = f"gamma = {r.gamma:.6g} ({how})"
    else:
        what = f"lambda = {st.lam:g}, q = {st.q:g}, mu = {r.mu:.6g}, Q = {r.Q:.6g}"
    bound = "" if r.max_gain is None else f", ||K_i|| <= {r.max_gain:g}"
    if r.max_observer_gain is not None:
        bound += f", ||L|| <= {r.max_observer_gain:g}"
    if r.observer_decay or r.closed_loop_decay:
        what += (f", decay regions: observer {r.observer_decay:.4g} 1/s, closed loop "
                 f"{r.closed_loop_decay:.4g} 1/s")
    print(f"arm-testbed synth: Theorem {r.theorem}, scenario {sc.name}, {what}, "
          f"mu_i = {_fmt(np.array(r.mu_i))}{bound}")
    print(f"  status {r.status} ({r.solver}, {r.solve_s:.2f} s); {len(r.margins)} LMI blocks "
          f"re-checked in numpy, min margin {r.min_margin:.3g} (epsilon {r.epsilon:g})")
    from arm_testbed.synthesis.lmi import hurwitz_report

    h = hurwitz_report(sc.system, r.K, r.L)
    for i in range(sc.system.s):
        print(f"  mode {i + 1}: K = {_fmt(r.K[i])}  eig(A+BK) = {_eig(h['closed_loop_eig'][i])}"
              f"  eig(W+LBV) = {_eig(h['observer_eig'][i])}")
    print(f"  L = {np.array2string(r.L, precision=4, suppress_small=True)}".replace("\n", ""))
    from arm_testbed.synthesis.toml_out import relative

    print(f"  wrote {relative(out)}")
