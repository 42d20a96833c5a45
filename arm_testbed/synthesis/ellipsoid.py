"""Certified ellipsoids ε(P1i, c_i) = {x : xᵀ P1i x ≤ c_i} of a synthesized gain set.

P1i = X1i⁻¹ is the mode-i Lyapunov matrix of Theorem 4 (V(x, i) = xᵀ P1i x, eq. 36 ff.). The
paper treats the saturation error d3 = sat(u) − u as one more L2 input of the H∞ bound and gives
no set. The standard local treatment (Hu & Lin, *Control Systems with Actuator Saturation*,
2001, Ch. 7; the polytopic condition with the auxiliary feedback H_i = K_i) gives one:

    ε(P1i, c) ⊂ 𝓛(K_i) = {x : |K_i x| ≤ ρ}   ⇔   c · K_i X1i K_iᵀ ≤ ρ²,

so c_i = ρ² / (K_i X1i K_iᵀ) is the largest level on which the state-feedback part K_i x of the
command stays within the actuator limit ρ: there sat(K_i x) = K_i x and the loop is the linear
one whose Lyapunov decrease the LMIs certify (mean-square, with the jump terms Σ λij P1j).

What it does not certify: (i) the compensation −d̂0 − θ̂ᵀξ shares the ±ρ budget, so the whole
command may still clip inside ε while the observer and the network are far off; (ii) the
certificate is stochastic (𝓛V < 0 in expectation): a mode jump i → j may land outside
ε(P1j, c_j) without contradicting it. Leaving the set is therefore a warning sign, not a proof
of failure — which is exactly why a sweep reports how often it happens.

The per-sample test :func:`inside` is pure numpy (rows of x, mode); :func:`mark_left` is the
same test compiled with numba for a batched sweep's tick loop: call it once per control tick
with the E episodes' states and 0-based modes, and it sets ``left[e]`` for every episode that
is outside its mode's ellipsoid (fraction that ever left = ``left.mean()`` at the end).
:func:`block_left` is the one-episode form a sweep's block loop calls once per block of ticks
(arm_testbed.sim.batch_episodes), :func:`certificate` the (P1, c) pair of a controller.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from arm_testbed.model.portable_linalg import inv, solve


def levels(K: np.ndarray, P1: np.ndarray, rho: float) -> np.ndarray:
    """c_i = ρ² / (K_i P1i⁻¹ K_iᵀ) per mode, shape (s,); K (s, n), P1 (s, n, n), ρ in N·m.
    A mode with K_i = 0 gets ``inf`` (its feedback never saturates)."""
    K = np.asarray(K, dtype=float)
    P1 = np.asarray(P1, dtype=float)
    out = np.empty(len(K))
    for i, (k, p) in enumerate(zip(K, P1, strict=True)):
        y = solve(p, k)
        q = 0.0
        for a in range(len(k)):  # kᵀ P1⁻¹ k in a fixed order (the same bits on every CPU)
            q += float(k[a]) * float(y[a])
        out[i] = np.inf if q <= 0.0 else rho**2 / q
    return out


def inside(x: np.ndarray, mode: np.ndarray | int, P1: np.ndarray, level: np.ndarray
           ) -> np.ndarray | bool:
    """xᵀ P1_mode x ≤ level_mode for one state (x (n,), mode int, 0-based) or for rows
    (x (m, n), mode (m,)); returns a bool or a bool array (m,)."""
    x = np.asarray(x, dtype=float)
    P1 = np.ascontiguousarray(P1, dtype=np.float64)
    level = np.asarray(level, dtype=float)
    if x.ndim == 1:
        i = int(mode)
        return bool(quadratic_forms(x[None, :], np.array([i]), P1)[0] <= level[i])
    mode = np.asarray(mode, dtype=np.int64)
    return quadratic_forms(np.ascontiguousarray(x), mode, P1) <= level[mode]


@njit(cache=True)
def quadratic_forms(x: np.ndarray, mode: np.ndarray, P1: np.ndarray) -> np.ndarray:
    """x[k]ᵀ P1[mode[k]] x[k] per row (x (m, n), mode (m,) 0-based), summed in the order of
    :func:`mark_left` and :func:`block_left`, so the three tests agree bit for bit."""
    rows, n = x.shape
    out = np.empty(rows)
    for k in range(rows):
        i = mode[k]
        v = 0.0
        for a in range(n):
            for b in range(n):
                v += x[k, a] * P1[i, a, b] * x[k, b]
        out[k] = v
    return out


@njit(cache=True)
def mark_left(x: np.ndarray, mode: np.ndarray, alive: np.ndarray, P1: np.ndarray,
              level: np.ndarray, left: np.ndarray) -> None:
    """In place, for E episodes at one tick: ``left[e] = True`` where episode e is alive and
    x[e]ᵀ P1[mode[e]] x[e] > level[mode[e]]. x (E, n), mode (E,) int 0-based, alive (E,) bool,
    P1 (s, n, n), level (s,), left (E,) bool."""
    E, n = x.shape
    for e in range(E):
        if not alive[e] or left[e]:
            continue
        i = mode[e]
        v = 0.0
        for a in range(n):
            for b in range(n):
                v += x[e, a] * P1[i, a, b] * x[e, b]
        if v > level[i]:
            left[e] = True


@njit(cache=True)
def block_left(x: np.ndarray, mode: np.ndarray, base: int, P1: np.ndarray,
               level: np.ndarray) -> bool:
    """Did one episode leave its certified set in a block of ticks? x (rows, n), mode (rows,)
    int with first mode ``base`` (1 for the recorder's 1-based column, 0 for 0-based),
    P1 (s, n, n), level (s,). Stops at the first row outside; a NaN row is outside (as in
    :func:`inside`)."""
    rows, n = x.shape
    for k in range(rows):
        i = mode[k] - base
        v = 0.0
        for a in range(n):
            for b in range(n):
                v += x[k, a] * P1[i, a, b] * x[k, b]
        if not v <= level[i]:
            return True
    return False


def certified_set_X(params) -> np.ndarray | None:
    """X (m×m) of the saturation-aware set ε(X⁻¹, 1) in z = (x, e_ω) that ``synth
    --contain-x0/--contain`` wrote to the file's [provenance.certified_set] (certified = true),
    else None (arm_testbed.synthesis.invariant_set)."""
    prov = getattr(params, "provenance", None) or {}
    cs = prov.get("certified_set") if isinstance(prov, dict) else None
    if not isinstance(cs, dict) or cs.get("certified") is not True or cs.get("X") is None:
        return None
    X = np.asarray(cs["X"], dtype=np.float64)
    return X if X.ndim == 2 and X.shape[0] == X.shape[1] else None


def certificate(params, rho: float) -> tuple[np.ndarray, np.ndarray] | None:
    """(P1 (s, n, n), levels c_i (s,)) of a controller's certified ellipsoids, ρ in N·m; None
    for a controller without one (a plug-in: no P1i, no K_i of the synthesis).

    A file that carries the saturation-aware set (:func:`certified_set_X`) gives its
    projection onto x instead, P_x = (X_xx)⁻¹ with level 1 in every mode (one set for all
    modes). A sweep records x only, not e_ω: x ∉ {xᵀP_x x ≤ 1} implies z ∉ ε(X⁻¹, 1), so
    leaving the projection is a certain exit from the set (a violation of the certificate when
    z(0) was inside), while staying in it is necessary, not sufficient, for staying in the set:
    the fraction is a lower bound on the fraction that left the set."""
    P1, K = getattr(params, "P1", None), getattr(params, "K", None)
    if P1 is None or K is None or getattr(params, "is_plugin", False):
        return None
    X = certified_set_X(params)
    n = np.asarray(K).shape[1]
    if X is not None and X.shape[0] >= n:
        Px = inv(0.5 * (X[:n, :n] + X[:n, :n].T))
        s = np.asarray(K).shape[0]
        return (np.ascontiguousarray(np.stack([Px] * s), dtype=np.float64),
                np.ones(s, dtype=np.float64))
    P1 = np.ascontiguousarray(P1, dtype=np.float64)
    return P1, levels(K, P1, rho)


def ever_left(x: np.ndarray, mode: np.ndarray, P1: np.ndarray, level: np.ndarray) -> bool:
    """Did an episode's trajectory (rows of x, mode) ever leave its certified ellipsoid?"""
    return not bool(np.all(inside(x, mode, P1, level)))  # a NaN row is outside


def boundary(P1i: np.ndarray, level: float, points: int = 200) -> np.ndarray:
    """(points, 2) points of the ellipse xᵀ P1i x = level (first two states), for drawing."""
    P = np.asarray(P1i, dtype=float)[:2, :2]
    w, V = np.linalg.eigh(0.5 * (P + P.T))  # not a result: a curve to draw
    th = np.linspace(0.0, 2.0 * np.pi, points)
    circle = np.stack([np.cos(th), np.sin(th)])  # not a result: a curve to draw
    return (V @ (np.sqrt(level / w)[:, None] * circle)).T  # not a result: a curve to draw
