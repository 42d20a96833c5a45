"""Compiled per-tick bookkeeping of the batched sweep (arm_testbed.sim.batch_episodes): mode
schedule, failure screening and the streamed statistics, one loop over the episodes instead
of dozens of numpy calls per tick."""

from __future__ import annotations

import math

from numba import njit

NONFINITE, DIVERGED, MUJOCO = 1, 2, 3
#: MuJoCo's mjMAXVAL: larger controls are rejected (zeroed with a warning) by mj_step.
MJ_MAXVAL = 1e10


@njit(cache=True)
def screen(k, x, sim_time, expected_time, alive, bound, seg_start, seg_mode, ptr, mode, x2, code):
    """Advance each episode's mode schedule to tick k, compute ‖x‖², and stop episodes whose
    state is non-finite, beyond ``bound``, or whose MuJoCo time did not advance (mj_step resets
    the data on a bad qacc). ``code[e]`` says why an episode stopped at this tick (0: it did not);
    stopped episodes get x = 0 (parked)."""
    E, n = x.shape
    tol = 1e-6 * max(1.0, expected_time)
    for e in range(E):
        while seg_start[e, ptr[e] + 1] <= k:
            ptr[e] += 1
        mode[e] = seg_mode[e, ptr[e]]
        s = 0.0
        for c in range(n):
            s += x[e, c] * x[e, c]
        x2[e] = s
        code[e] = 0
        if alive[e]:
            if not math.isfinite(s):
                code[e] = NONFINITE
            elif math.sqrt(s) > bound:
                code[e] = DIVERGED
            elif abs(sim_time[e] - expected_time) > tol:
                code[e] = MUJOCO
            if code[e] != 0:
                alive[e] = False
        if not alive[e]:
            for c in range(n):
                x[e, c] = 0.0


@njit(cache=True)
def accumulate(g, in_final, x, x2, alive, nominal, u, omega, omega_hat, mode, C1, C2, rho, d2,
               sum_x2, sum_x4, count, alive_ticks, sat_count, final_sum, l2_num, l2_den, code):
    """After the controller: reject commands MuJoCo would zero, then add this tick to the grid
    sums (g ≥ 0), saturation counts, the final-window ‖x‖ sums and the L2-gain integrals.
    Stopped episodes get u = 0."""
    E, n = x.shape
    p = C1.shape[1]
    r = omega.shape[1]
    for e in range(E):
        code[e] = 0
        if alive[e] and not abs(u[e]) < MJ_MAXVAL:
            code[e] = MUJOCO
            alive[e] = False
        if not alive[e]:
            u[e] = 0.0
            continue
        alive_ticks[e] += 1
        if g >= 0 and nominal[e]:
            sum_x2[g] += x2[e]
            sum_x4[g] += x2[e] * x2[e]
            count[g] += 1
        sat = min(max(u[e], -rho), rho)
        if abs(u[e]) > rho:
            sat_count[e] += 1
        if in_final:
            final_sum[e] += math.sqrt(x2[e])
        i = mode[e]
        zz = 0.0
        for q in range(p):  # z = C1_i x + C2_i (ω − ω̂)
            zq = 0.0
            for c in range(n):
                zq += C1[i, q, c] * x[e, c]
            for a in range(r):
                zq += C2[i, q, a] * (omega[e, a] - omega_hat[e, a])
            zz += zq * zq
        d1 = math.sin(x[e, 0])
        d3 = sat - u[e]
        l2_num[e] += zz
        l2_den[e] += d1 * d1 + d2 * d2 + d3 * d3
