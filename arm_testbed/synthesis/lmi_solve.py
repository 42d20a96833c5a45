"""Solving the LMI problems of Theorems 2 and 4 and of the gain checker (the blocks they are
built from: :mod:`arm_testbed.synthesis.lmi`): the solver call with its retry, the phase-one
diagnosis of an infeasible problem, and :func:`run_synthesis`, which solves, recovers the gains
and re-checks them in numpy. The native solve runs through the caller's runner
(:mod:`arm_testbed.synthesis.solve_runner`; the command line's runs it off the main thread under
the phase name "LMI solve", so a signal acts while it runs); by default it never stops.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np

from arm_testbed.model.system import MJSystem
from arm_testbed.synthesis.lmi import (
    SOLVERS,
    Block,
    SynthesisResult,
    Vars,
    _val,
    block_margin,
    check_gain_norms,
    gain_bound_constraints,
    is_expr,
    numeric_vars,
    recheck,
    recover_gains,
    to_constraints,
)
from arm_testbed.synthesis.solve_runner import run_solve


# -- solving -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Solve:
    status: str  # cvxpy status, or "solver_error"
    seconds: float
    detail: str = ""


def _solve_once(problem: cp.Problem, solver: str, kw: dict[str, Any]) -> str | None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # cvxpy's "solution may be inaccurate": status says it
        try:
            run_solve(lambda: problem.solve(solver=SOLVERS[solver], **kw))
        except cp.error.SolverError:
            return None
    return str(problem.status)


def solve(problem: cp.Problem, solver: str) -> Solve:
    """Solve with Clarabel or SCS; never raises on solver failure.

    Clarabel (default settings) sometimes stops with a NumericalError on an infeasible LMI
    while its dual certificate diverges; it is then run once more without equilibration,
    which reports the infeasibility properly. SCS runs with tolerances 1e-9.
    """
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}")
    kw: dict[str, Any] = {}
    if solver == "scs":
        kw = dict(eps_abs=1e-9, eps_rel=1e-9, max_iters=50_000)
    t0 = time.perf_counter()
    status = _solve_once(problem, solver, kw)
    detail = ""
    if status is None and solver == "clarabel":
        detail = "Clarabel numerical error; retried without equilibration"
        status = _solve_once(problem, solver, dict(equilibrate_enable=False))
    if status is None:
        return Solve("solver_error", time.perf_counter() - t0, _join(detail, "solver failed"))
    return Solve(status, time.perf_counter() - t0, detail)


def _join(*parts: str) -> str:
    return "; ".join(p for p in parts if p)


@dataclass(frozen=True)
class Diagnosis:
    failing: list[str]  # blocks that need a positive slack, largest first
    slacks: dict[str, float]  # their slacks t_b
    solved: bool

    @property
    def summary(self) -> str:
        if not self.solved:
            return "phase-one diagnosis did not solve"
        if not self.failing:
            return "phase-one diagnosis: no block needs a slack (numerically borderline)"
        worst = ", ".join(f"{n} (slack {self.slacks[n]:.3g})" if n in self.slacks else n
                          for n in self.failing)
        return f"phase-one relaxation: the LMIs are infeasible; failing block(s): {worst}"


def diagnose(blocks: Sequence[Block], hard: Sequence[cp.Constraint], eps: float,
             solver: str) -> Diagnosis:
    """Name the failing blocks of an unsolved problem (phase one).

    Every condition block b gets its own slack t_b ≥ 0 (``⪯ (t_b − ε)I``); the variables'
    domains (X1i, P2, ... ≻ εI) and the gain bounds stay hard. Minimising Σ t_b (a strictly
    feasible problem whose ℓ1 objective favours few relaxed blocks) and listing the blocks with
    t_b > 0 names a set of conditions that cannot hold together. Constant blocks (values fixed
    by the checker) are judged directly.
    """
    const_bad = [b.name for b in blocks if not is_expr(b.matrix) and block_margin(b) <= 0]
    slacks = [None if (b.domain or not is_expr(b.matrix)) else cp.Variable(nonneg=True)
              for b in blocks]
    used = [t for t in slacks if t is not None]
    if not used:
        return Diagnosis(const_bad, {}, True)
    prob = cp.Problem(cp.Minimize(cp.sum(cp.hstack(used))),
                      [*to_constraints(blocks, eps, slacks), *hard])
    res = solve(prob, solver)
    if res.status not in ("optimal", "optimal_inaccurate") or used[0].value is None:
        return Diagnosis(const_bad, {}, False)
    vals = {b.name: float(t.value) for b, t in zip(blocks, slacks, strict=True) if t is not None}
    top = max(vals.values())
    thr = max(10 * eps, 1e-3 * top)
    bad = sorted((n for n, t in vals.items() if t > thr), key=lambda n: -vals[n])
    return Diagnosis(const_bad + bad, {n: vals[n] for n in bad}, True)



def run_synthesis(system: MJSystem, *, theorem: int, v: Vars, build: Any, objective: Any,
                  eps: float, solver: str, max_gain: float | None,
                  max_observer_gain: float | None, extra_hard: Sequence[cp.Constraint] = (),
                  fixed: tuple[np.ndarray, np.ndarray] | None = None,
                  **result_kw: Any) -> SynthesisResult:
    """Impose ``build(v)`` (+ gain bounds), solve, recover K and L, re-check in numpy.

    ``build`` maps a :class:`Vars` (cvxpy or numpy) to the theorem's list of blocks. The result
    is certified (``.ok``) only for solver status ``optimal`` and a passing numpy re-check;
    otherwise ``failing`` names the failing blocks (from the re-check, or from
    :func:`diagnose` when the solver found no solution). With ``fixed = (K, L)`` (analysis:
    ``v`` made with K and L given) the re-check uses exactly these gains.
    """
    blocks = build(v)
    hard = [*gain_bound_constraints(v, max_gain, max_observer_gain), *extra_hard]
    prob = cp.Problem(objective, [*to_constraints(blocks, eps), *hard])
    res = solve(prob, solver)
    common = dict(theorem=theorem, solve_s=res.seconds, solver=solver, epsilon=eps,
                  max_gain=max_gain, max_observer_gain=max_observer_gain, **result_kw)
    have_values = all(_val(x) is not None for x in [*v.X, v.P2, v.R2, *v.R1])
    if res.status not in ("optimal", "optimal_inaccurate") or not have_values:
        diag = diagnose(blocks, hard, eps, solver)
        return SynthesisResult(status=res.status, K=None, L=None, X1=None, P2=None, gamma=None,
                               failing=diag.failing, detail=_join(res.detail, diag.summary),
                               **common)
    K, L = recover_gains(v) if fixed is None else (np.asarray(fixed[0]), np.asarray(fixed[1]))
    nv = numeric_vars(v, K, L)
    chk = recheck(build(nv))
    failing = chk.failing + check_gain_norms(K, L, max_gain, max_observer_gain)
    gamma = math.sqrt(nv.gamma_sq) if nv.gamma_sq is not None else None
    return SynthesisResult(
        status=res.status, K=K, L=L, X1=np.stack(nv.X), P2=nv.P2, S=np.stack(nv.S), gamma=gamma,
        margins=chk.margins, failing=failing, mu=nv.mu, Q=nv.Q,
        tau=[float(t) for t in nv.tau if t is not None], **common,
    )
