"""Compiled per-episode statistics of a sweep (arm_testbed.sim.batch_episodes), from one block
of an episode's rows as the episode kernel recorded them: ‖x‖² on the decimated time grid,
saturation counts, the final-window ‖x‖ sums and the L2-gain integrals. Episodes are reduced
in episode order afterwards, so the sums do not depend on the number of threads."""

from __future__ import annotations

import math

from numba import njit

#: acc layout (per episode)
A_ALIVE, A_SAT, A_FINAL_SUM, A_FINAL_N, A_L2_NUM, A_L2_DEN = range(6)
N_ACC = 6


@njit(nogil=True, cache=True)
def episode_stats(k0, rows, x, u, omega, omega_hat, mode, d2, C1, C2, rho, Tc, final_from,
                  grid_ticks, x2grid, acc):
    """Rows 0 .. rows − 1 (ticks k0 + j): ‖x‖² into ``x2grid[g]`` at grid ticks, and the sums
    ``acc`` (layout A_*). ``mode`` is the recorded 1-based mode."""
    n = x.shape[1]
    p = C1.shape[1]
    r = omega.shape[1]
    n_grid = x2grid.shape[0]
    for j in range(rows):
        k = k0 + j
        s = 0.0
        for c in range(n):
            s += x[j, c] * x[j, c]
        if k % grid_ticks == 0 and k // grid_ticks < n_grid:
            x2grid[k // grid_ticks] = s
        acc[A_ALIVE] += 1
        sat = min(max(u[j], -rho), rho)
        if abs(u[j]) > rho:
            acc[A_SAT] += 1
        if k * Tc >= final_from:
            acc[A_FINAL_SUM] += math.sqrt(s)
            acc[A_FINAL_N] += 1
        i = mode[j] - 1
        zz = 0.0
        for q in range(p):  # z = C1_i x + C2_i (ω − ω̂)
            zq = 0.0
            for c in range(n):
                zq += C1[i, q, c] * x[j, c]
            for a in range(r):
                zq += C2[i, q, a] * (omega[j, a] - omega_hat[j, a])
            zz += zq * zq
        d1 = math.sin(x[j, 0])
        d3 = sat - u[j]
        acc[A_L2_NUM] += zz
        acc[A_L2_DEN] += d1 * d1 + d2[j] * d2[j] + d3 * d3
