"""The composite controller's tick (eqs. 10, 11, 24 discretised; see control/law.py) compiled
with numba: plain loops over episodes, in a fixed order of operations, so an episode gets the
same bits whether it runs alone or among a thousand, and a tick costs ~1 µs instead of tens of
µs of numpy dispatch. ``cache=True`` keeps the compiled code in __pycache__ between runs."""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True, inline="always")
def composite_tick(x, mode, v, theta, K, L, V, phi_v, hx, hu, pb, centres, neg_inv_2s2,
                   normalize, phi_th, gam_th, diag_q, use_obs, use_nn, applied, rho, proj,
                   u_out, omega_hat, d0_hat, nn_out, theta_norm, v_next, theta_next, scr):
    """One tick of E episodes; ``scr`` = (xi, xr, uff): ``xi`` (N,) is the caller's scratch
    for the basis ξ(x) (no allocation per tick); ``xr`` (E, n) and ``uff`` (E,) the tracking
    form's reference state and feedforward (controllers/README.md): the gain and the adaptive
    law act on the error e = x − x_ref and u_ff is added to u, while the observer and the basis
    keep the measured x. An empty ``xr`` (0 rows) is the regulation law, bit for bit. (One
    tuple, not three arguments: numba inlines calls of at most 30 arguments.)
    ``inline="always"``: compiled into the episode kernel's tick, so the 30 arguments are not
    marshalled (and reference-counted) once per tick."""
    xi, xr, uff = scr
    track = xr.shape[0] != 0
    E, n = x.shape
    r = v.shape[1]
    N = theta.shape[1]
    for e in range(E):
        i = mode[e]
        nn = 0.0
        tn = 0.0
        if use_nn:  # Gaussian RBF basis ξ_j(x) = exp(−‖x − ζ_j‖²/(2σ²))
            tot = 0.0
            for j in range(N):
                d2 = 0.0
                for c in range(n):
                    dd = x[e, c] - centres[j, c]
                    d2 += dd * dd
                xi[j] = math.exp(d2 * neg_inv_2s2)
                tot += xi[j]
            if normalize:
                tot = max(tot, 1e-300)
                for j in range(N):
                    xi[j] /= tot
            for j in range(N):
                nn += theta[e, j] * xi[j]
                tn += theta[e, j] * theta[e, j]
        d0h = 0.0
        for a in range(r):
            if use_obs:  # ω̂ = v − L x, d̂0 = V_i ω̂  (10)
                lx = 0.0
                for c in range(n):
                    lx += L[a, c] * x[e, c]
                w = v[e, a] - lx
                omega_hat[e, a] = w
                d0h += V[i, a] * w
            else:
                omega_hat[e, a] = 0.0
        kx = 0.0
        if track:
            for c in range(n):
                kx += K[i, c] * (x[e, c] - xr[e, c])
            u = kx - d0h - nn + uff[e]  # (11) in error coordinates, plus the feedforward
        else:
            for c in range(n):
                kx += K[i, c] * x[e, c]
            u = kx - d0h - nn  # (11)
        u_out[e] = u
        d0_hat[e] = d0h
        nn_out[e] = nn
        theta_norm[e] = math.sqrt(tn)
        if use_obs:  # v_{k+1} = Φ_i v_k + Hx_i x_k + hu_i (u_o + θ̂ᵀξ)
            uo = min(max(u, -rho), rho) if applied else u
            for a in range(r):
                acc = 0.0
                for b in range(r):
                    acc += phi_v[i, a, b] * v[e, b]
                acc2 = 0.0
                for c in range(n):
                    acc2 += hx[i, a, c] * x[e, c]
                v_next[e, a] = acc + acc2 + hu[i, a] * (uo + nn)
        else:
            for a in range(r):
                v_next[e, a] = v[e, a]
        if use_nn:  # θ̂_{k+1} = Φθ θ̂_k + Γθ ξ_k (x_kᵀ P1i B_i)  (24, correct sign in Γθ)
            s = 0.0
            if track:  # e_kᵀ P1i B_i: the error drives the adaptation
                for c in range(n):
                    s += (x[e, c] - xr[e, c]) * pb[i, c]
            else:
                for c in range(n):
                    s += x[e, c] * pb[i, c]
            if diag_q:
                for j in range(N):
                    theta_next[e, j] = theta[e, j] * phi_th[j, j] + xi[j] * s * gam_th[j, j]
            else:
                for j in range(N):
                    acc = 0.0
                    acc2 = 0.0
                    for q in range(N):
                        acc += phi_th[j, q] * theta[e, q]
                        acc2 += gam_th[j, q] * xi[q]
                    theta_next[e, j] = acc + acc2 * s
            if proj > 0.0:  # projection onto ‖θ̂‖ ≤ θ̄ (beyond the paper)
                nrm = 0.0
                for j in range(N):
                    nrm += theta_next[e, j] * theta_next[e, j]
                nrm = math.sqrt(nrm)
                if nrm > proj:
                    for j in range(N):
                        theta_next[e, j] *= proj / nrm
        else:
            for j in range(N):
                theta_next[e, j] = theta[e, j]
