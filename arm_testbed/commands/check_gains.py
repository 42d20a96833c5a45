"""`arm-testbed check-gains FILE`: check a controller file's K_i and L against the paper.

Per mode: eigenvalues of A_i + B_i K_i and of W_i + L B_i V_i; then the analysis LMIs of
Theorem 4 (at the claimed γ, and the smallest certified γ) and Theorem 2 with the gains fixed.
Exit code 0 when the file's claim is certified, 1 when it is not (verdict ``weaker`` or
``rejected``), 2 for bad input.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING

import numpy as np

from arm_testbed.commands.synth import (
    CLI,
    _mu_list,
    _positive,
)
from arm_testbed.errors import InputError
from arm_testbed.model import scenario
from arm_testbed.model.config import Table

if TYPE_CHECKING:  # cvxpy is imported only when the command runs
    from arm_testbed.synthesis import checker


def main(args) -> int:
    from arm_testbed.synthesis import checker, theorem2
    from arm_testbed.synthesis.lmi import EPSILON

    pre = checker.read_gain_file(args.file)
    sc = scenario.load(args.scenario or pre.scenario or "example2")
    gf = checker.read_gain_file(args.file, sc.system)  # shapes against the system
    t = Table(dict(sc.synthesis), str(sc.path), "synthesis")
    mu_i = _mu_list(t.data.get("mu", 1.0), sc.system.s, str(sc.path), "synthesis.mu")
    lam = t.float("lambda", theorem2.LAMBDA, positive=True)
    q = t.float("q", theorem2.Q_DECAY, positive=True)
    if args.mu is not None:
        mu_i = _mu_list(list(args.mu), sc.system.s, CLI, "--mu")
    lam = _positive(args.lam, "--lambda") or lam
    q = _positive(args.q, "--q") or q
    eps = _positive(args.epsilon, "--epsilon") or EPSILON
    from arm_testbed.control.params import load_controller

    try:  # P1i (X1i⁻¹, or the Lyapunov fallback) for the certified ellipsoids
        params = load_controller(args.file, sc.system)
        P1 = params.P1
    except InputError:
        params, P1 = None, None  # a file the checker can read but `run` cannot: no ellipsoid
    res = checker.check(sc.system, gf, mu_i=mu_i, lam=lam, q=q, eps=eps, solver=args.solver,
                        P1=P1, params=params, disturbances=sc.disturbances,
                        condition=args.saturation_condition)
    d = res.as_dict()
    d["scenario"] = sc.name
    if args.json:
        print(json.dumps(d))
    else:
        _print(res, sc.name)
    return 0 if res.verdict == "certified" else 1


def _eig(e: np.ndarray) -> str:
    return ", ".join(f"{z.real:.4g}{z.imag:+.4g}j" if abs(z.imag) > 1e-12 else f"{z.real:.4g}"
                     for z in e)


def _g(x: float | None) -> str:
    return "none" if x is None else f"{x:.6g}"


def _print(r: checker.GainCheck, scen: str) -> None:
    print(f"arm-testbed check-gains: {r.path} against scenario {scen} "
          f"(claims Theorem {r.claimed_theorem}"
          + (f", gamma = {r.claimed_gamma:g})" if r.claimed_theorem == 4 else ")"))
    for i in range(len(r.K)):
        cl = "Hurwitz" if r.closed_loop_hurwitz[i] else "NOT Hurwitz"
        ob = "Hurwitz" if r.observer_hurwitz[i] else "NOT Hurwitz"
        print(f"  mode {i + 1}: eig(A+BK) = {_eig(r.closed_loop_eig[i])} ({cl}); "
              f"eig(W+LBV) = {_eig(r.observer_eig[i])} ({ob})")

    def line(name: str, o: checker.Outcome) -> str:
        if o.feasible:
            g = f", gamma = {o.gamma:.6g}" if o.gamma is not None else ""
            return f"  {name}: feasible{g} (min margin {o.min_margin:.3g})"
        why = f"; failing: {', '.join(o.failing)}" if o.failing else ""
        return f"  {name}: not met (status {o.status}{why})"

    print(line(f"Theorem 4 at gamma = {r.claimed_gamma:g}", r.theorem4))
    print(line("Theorem 4, smallest gamma", r.theorem4_min))
    p = r.theorem2.params
    fixed = f", mu = {p['mu']:g}, Q = {p['Q']:g} fixed" if p.get("mu") is not None else ""
    print(line(f"Theorem 2 (lambda = {p['lam']:g}, q = {p['q']:g}{fixed})", r.theorem2))
    cg = r.certified_gamma
    print(f"  certified gamma: {_g(cg)}")
    print(f"  probes: gamma with K fixed and L re-synthesized: {_g(r.gamma_with_L_free)}; "
          f"with -L: observer Hurwitz {r.negated_L_observer_hurwitz}, certified gamma "
          f"{_g(r.negated_L_certified_gamma)}")
    print(f"  decay: observer {r.observer_decay:.4g} 1/s, closed loop {r.closed_loop_decay:.4g} "
          "1/s (minus the largest real part over the modes)")
    if r.certified_levels is not None:
        lv = ", ".join(f"{c:.4g}" for c in r.certified_levels)
        print(f"  certified ellipsoids x'P1i x <= c_i (|K_i x| <= rho inside): c = [{lv}]; "
              f"x(0) inside: {r.x0_in_certified_set}")
    cs = r.certified_set
    if cs is not None:
        if cs["X"] is not None:
            print(f"  saturation-aware set ({cs['condition']}): one ellipsoid z'X^-1 z <= 1 in "
                  f"z = (x, e_omega) for every mode, certified {cs['certified']}; largest "
                  f"beta with beta*z(0) inside: {cs['beta']:.4g}; compensation bound "
                  f"{_g(r.compensation_bound_Nm)} N*m (d0 {_g(cs['d0_bound_Nm'])}, network "
                  f"{_g(cs['network_bound_Nm'])}); x(0) inside: {r.x0_in_certified_set}")
        else:
            print(f"  saturation-aware set ({cs['condition']}): none ({cs['detail']})")
    print(f"  verdict: {r.verdict}: " + "; ".join(r.reasons))
