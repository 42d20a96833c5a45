"""Compiled per-tick plant inputs (see plant/matched.py): one loop per episode, so an episode's
bits do not depend on its batch and a single run pays ~1 µs per tick."""

from __future__ import annotations

from numba import njit

from arm_testbed.model.disturbance import nonlinearity


@njit(cache=True)
def inputs_tick(omega, x, mode, F, d2, V, h, phi, gam, fcode, fpar, tau, d0, f, omega_next):
    """τ = d0 + f(x) + F h_i·x and ω_{k+1} = Φ_i ω + Γ_i d2 for every episode (f by its code
    ``fcode`` and parameter vector ``fpar``, model/disturbance.py)."""
    E, n = x.shape
    r = omega.shape[1]
    for e in range(E):
        i = mode[e]
        dd = 0.0
        for a in range(r):
            dd += V[i, a] * omega[e, a]
        hx = 0.0
        for c in range(n):
            hx += h[i, c] * x[e, c]
        fe = nonlinearity(fcode, x[e, 0], x[e, 1] if n > 1 else 0.0, fpar)
        d0[e] = dd
        f[e] = fe
        tau[e] = dd + fe + F * hx
        for a in range(r):
            acc = 0.0
            for b in range(r):
                acc += phi[i, a, b] * omega[e, b]
            omega_next[e, a] = acc + gam[i, a] * d2
