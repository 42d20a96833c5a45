"""The compiled episode kernel: a block of control ticks in one call, calling libmujoco directly.

Per control tick k (t_k = k T_c), with the true mode r_k and the believed mode σ_k read from
two segment schedules (start tick, 0-based mode: O(switches) memory):

1. r_k, σ_k from the schedules; the TRUE state x_k = (qpos, qvel) checked (finite, inside the
   divergence bound, and, with ``[limits] stop_on_violation``, inside the joint limits);
2. ``mj_step1`` (positions, velocities, sensors at x_k) with r_k's model; the ``jointpos`` /
   ``jointvel`` sensors and the payload pose read from ``d.sensordata``, ``d.xpos``, ``d.xquat``;
3. y_k = ``sensing.measure`` of the sensors (ideal: y = x bit for bit);
4. the controller: the compiled composite law (control/kernel.py) fed (y_k, σ_k) — with a
   ``[reference]``, its tracking form fed x_ref,k = (r_k, ṙ_k) and the design model's
   feedforward of σ_k —, or a Python controller's ``step`` between :func:`tick_sense` and
   :func:`tick_act`;
5. the command sent, ``actuation.delayed_command``;
6. the plant's matched inputs at x_k, r_k (plant/matched_kernel.py, eqs. 2 and 51), plus the
   load torque d_load(t_k) (unknown to every controller; added only when non-zero, so a run
   without a load applies the same bits);
7. ``d.ctrl``, ``d.qfrc_applied`` written, ``mj_step2``, then ``mj_step`` × (steps − 1) with r_k's
   model (a mode switch is another model pointer for the same MjData: the sizes are equal);
8. the row recorded (x_ref,k, the reference state, in stage 3's part); MuJoCo's warning counters
   (``d.warning[i].number``) read.

With MuJoCo's Euler integrator ``mj_step1`` + ``mj_step2`` gives the bits of ``mj_step``, so
the kernel reproduces the Python tick loop it replaced (tests/test_kernel.py). The functions are
``nogil``: sweeps run one episode (one MjData) per thread.

Argument bundles (tuples of arrays, built by :class:`arm_testbed.sim.episode.KernelEpisode`):
``ip`` int64 parameters (layout ``I_*``), ``fp`` float64 parameters (``F_*``), ``mptr`` the
per-mode ``mjModel*`` addresses, ``views`` the MjData arrays, ``sched`` the two schedules and
their cursors, ``sense`` the measurement and actuation stages' arrays, ``law`` and ``plant``
the per-mode matrices (``plant`` ends with f(x)'s parameter vector), ``st`` the episode's
state, ``blk`` this block's exogenous samples (F, d2, the sensing noise, the load torque, the
reference rows (r, ṙ, r̈): zeros and unread without a ``[reference]``),
``cols`` = (the block buffer, one row-major float64 array (block ticks, width), and ``co`` the
offset of each column in :func:`arm_testbed.telemetry.recorder.column_shapes` order): a tick
writes one contiguous row.
"""

from __future__ import annotations

import math

from numba import njit

from arm_testbed.control.kernel import composite_tick
from arm_testbed.plant.actuation import delayed_command
from arm_testbed.plant.matched_kernel import inputs_tick
from arm_testbed.plant.mj_ctypes import mj_step, mj_step1, mj_step2
from arm_testbed.plant.sensing import measure
from arm_testbed.sim.borrow import borrowed

#: Stop codes (0: the tick ran).
OK, NONFINITE, DIVERGED, MUJOCO, CONTROLLER_NONFINITE, LIMIT = 0, 1, 2, 3, 4, 5

# ip layout
I_DATA, I_ADR_Q, I_ADR_QD, I_PAYLOAD, I_LINK, I_SPT, I_FCODE, I_DELAY = range(8)
I_USE_OBS, I_USE_NN, I_NORMALIZE, I_DIAG_Q, I_APPLIED, I_BUILTIN = range(8, 14)
I_TRACK, I_LIMIT_STOP = 14, 15  # the tracking form; stop at a limit violation
N_IP = 16
# fp layout
F_TC, F_BOUND, F_RHO, F_NEG_INV_2S2, F_PROJ = range(5)
F_QLO, F_QHI, F_VMAX = 5, 6, 7  # the limits [limits] (±inf when not posed)
N_FP = 8
# column order of the block buffer (telemetry/recorder.py column_shapes): offsets in ``co``
(C_T, C_MODE, C_X, C_OMEGA, C_OMEGA_HAT, C_D0, C_D0_HAT, C_F, C_NN, C_U, C_SAT_U, C_D3,
 C_THETA_NORM, C_THETA, C_V, C_Z, C_D1, C_D2, C_FF, C_POS, C_QUAT, C_Y, C_SIGMA,
 C_UCMD, C_DLOAD, C_XREF) = range(26)
N_COLS = 26
# st layout (one array per quantity, so that no tick slices an array: a slice is a new
# reference, and numba's reference counting of it costs more than the arithmetic)
(S_X, S_Y, S_OMEGA, S_OMEGA_NEXT, S_V, S_THETA, S_V_NEXT, S_THETA_NEXT, S_MODE, S_SIGMA,
 S_OMEGA_HAT, S_Y1, S_U, S_D0H, S_NN, S_TN, S_TAU, S_D0, S_F, S_UCMD) = range(20)
N_ST = 20


@njit(nogil=True, cache=True, inline="always")
def tick_sense(k, j, ip, fp, mptr, views, sched, sense, st, blk, cols):
    """Stages 1–3 at tick ``k`` into row ``j`` of the block; returns OK or a stop code
    (NONFINITE, DIVERGED: the row is not recorded)."""
    qpos, qvel, ctrl, qfrc, sdata, xpos, xquat, act_force, warn = views
    seg_start, seg_mode, sig_start, sig_mode, ptr = sched
    (x, y, omega, omega_next, v, theta, v_next, theta_next, mode1, sig1, omega_hat, y1, u1, d0h1,
     nn1, tn1, tau1, d01, f1, ucmd1) = st
    noise = blk[2]
    while seg_start[ptr[0] + 1] <= k:  # 1: r_k and σ_k
        ptr[0] += 1
    while sig_start[ptr[1] + 1] <= k:
        ptr[1] += 1
    mode = seg_mode[ptr[0]]
    mode1[0] = mode
    sig1[0] = sig_mode[ptr[1]]
    n = x.shape[1]
    sq = 0.0
    for c in range(n):  # the true state, before MuJoCo's own checks could reset it
        x[0, c] = qpos[0] if c == 0 else qvel[0]
        sq += x[0, c] * x[0, c]
    ws = 0.0
    for a in range(omega.shape[1]):
        ws += omega[0, a]
    if not (math.isfinite(sq) and math.isfinite(ws)):
        return NONFINITE
    if sq > fp[F_BOUND] * fp[F_BOUND]:
        return DIVERGED
    if ip[I_LIMIT_STOP] != 0 and (x[0, 0] < fp[F_QLO] or x[0, 0] > fp[F_QHI]
                                  or abs(x[0, 1]) > fp[F_VMAX]):
        return LIMIT
    mj_step1(mptr[mode], ip[I_DATA])  # 2: kinematics and sensors at x_k
    measure(sdata[ip[I_ADR_Q]], sdata[ip[I_ADR_QD]], noise[j], sense[0], sense[1], y1)  # 3
    buf, co = cols
    buf[j, co[C_T]] = k * fp[F_TC]
    buf[j, co[C_MODE]] = mode + 1
    buf[j, co[C_SIGMA]] = sig1[0] + 1
    for c in range(n):
        buf[j, co[C_X] + c] = x[0, c]
        buf[j, co[C_Y] + c] = y[0, c]
    pid, lid = ip[I_PAYLOAD], ip[I_LINK]
    for c in range(3):
        buf[j, co[C_POS] + c] = xpos[pid, c]
    for c in range(4):
        buf[j, co[C_QUAT] + c] = xquat[lid, c]
    ref = blk[4]
    for c in range(n):
        buf[j, co[C_XREF] + c] = ref[j, c]
    return OK


@njit(nogil=True, cache=True, inline="always")
def tick_law(j, ip, fp, law, st, blk):
    """Stage 4, the built-in composite law (eqs. 10, 11, 24) at (y_k, σ_k) of row ``j``;
    returns OK or CONTROLLER_NONFINITE. Tracking (``ip[I_TRACK]``): x_ref = (r, ṙ) of the
    block's reference row, and the feedforward u_ff = B_σ⁺ (ẋ_ref − A_σ x_ref − E_σ sin r), the
    torque that holds the reference on the design model of σ_k (d1 = sin x1 on the arm)."""
    (K, L, V, phi_v, hx, hu, pb, centres, phi_th, gam_th, xi, Ad, Bp, Ed, xr, uff) = law
    (x, y, omega, omega_next, v, theta, v_next, theta_next, mode1, sig1, omega_hat, y1, u1, d0h1,
     nn1, tn1, tau1, d01, f1, ucmd1) = st
    if ip[I_TRACK] != 0:
        ref = blk[4]
        i = sig1[0]
        n = xr.shape[1]
        xr[0, 0] = ref[j, 0]
        xr[0, 1] = ref[j, 1]
        d1 = math.sin(ref[j, 0])
        acc = 0.0
        for a in range(n):
            xd = ref[j, a + 1]  # ẋ_ref = (ṙ, r̈)
            for c in range(n):
                xd -= Ad[i, a, c] * xr[0, c]
            xd -= Ed[i, a] * d1
            acc += Bp[i, a] * xd
        uff[0] = acc
    composite_tick(y, sig1, v, theta, K, L, V, phi_v, hx, hu, pb, centres,
                   fp[F_NEG_INV_2S2], ip[I_NORMALIZE] != 0, phi_th, gam_th, ip[I_DIAG_Q] != 0,
                   ip[I_USE_OBS] != 0, ip[I_USE_NN] != 0, ip[I_APPLIED] != 0, fp[F_RHO],
                   fp[F_PROJ], u1, omega_hat, d0h1, nn1, tn1, v_next, theta_next,
                   (xi, xr, uff))
    if not (math.isfinite(u1[0]) and math.isfinite(nn1[0])):
        return CONTROLLER_NONFINITE
    return OK


@njit(nogil=True, cache=True, inline="always")
def tick_act(k, j, ip, fp, mptr, views, sched, sense, plant, st, blk, cols):
    """Stages 5–8 at tick ``k`` with the command ``st[S_U][0]``; records row ``j`` and
    returns OK or MUJOCO (a warning was counted: the row is recorded, the episode stops)."""
    qpos, qvel, ctrl, qfrc, sdata, xpos, xquat, act_force, warn = views
    Vd, h, phi, gam, C1, C2, fpar = plant
    (x, y, omega, omega_next, v, theta, v_next, theta_next, mode1, sig1, omega_hat, y1, u1, d0h1,
     nn1, tn1, tau1, d01, f1, ucmd1) = st
    F_blk, d2_blk, load_blk = blk[0], blk[1], blk[3]
    mode = mode1[0]
    u = u1[0]
    ucmd = delayed_command(k, u, ip[I_DELAY], sense[2])  # 5
    ucmd1[0] = ucmd
    inputs_tick(omega, x, mode1, F_blk[j], d2_blk[j], Vd, h, phi, gam, ip[I_FCODE], fpar,
                tau1, d01, f1, omega_next)  # 6
    ctrl[0] = ucmd  # 7
    load = load_blk[j]
    q = tau1[0]
    if load != 0.0:
        q += load
    qfrc[0] = q
    m, d = mptr[mode], ip[I_DATA]
    mj_step2(m, d)
    for _ in range(ip[I_SPT] - 1):
        mj_step(m, d)
    applied = act_force[0]
    buf, co = cols
    n, r = x.shape[1], omega.shape[1]
    for a in range(r):
        buf[j, co[C_OMEGA] + a] = omega[0, a]
        buf[j, co[C_OMEGA_HAT] + a] = omega_hat[0, a]
        buf[j, co[C_V] + a] = v[0, a]
    for q in range(theta.shape[1]):
        buf[j, co[C_THETA] + q] = theta[0, q]
    buf[j, co[C_D0]] = d01[0]
    buf[j, co[C_D0_HAT]] = d0h1[0]
    buf[j, co[C_F]] = f1[0]
    buf[j, co[C_NN]] = nn1[0]
    buf[j, co[C_U]] = u
    buf[j, co[C_SAT_U]] = applied
    buf[j, co[C_D3]] = applied - ucmd
    buf[j, co[C_THETA_NORM]] = tn1[0]
    buf[j, co[C_UCMD]] = ucmd
    for q in range(C1.shape[1]):  # z = C1_i x + C2_i (ω − ω̂), the performance output
        a1 = 0.0
        for c in range(n):
            a1 += C1[mode, q, c] * x[0, c]
        a2 = 0.0
        for a in range(r):
            a2 += C2[mode, q, a] * (omega[0, a] - omega_hat[0, a])
        buf[j, co[C_Z] + q] = a1 + a2
    buf[j, co[C_D1]] = math.sin(x[0, 0])
    buf[j, co[C_D2]] = d2_blk[j]
    buf[j, co[C_FF]] = F_blk[j]
    buf[j, co[C_DLOAD]] = load
    for a in range(r):  # 8: the states move on to t_{k+1}
        omega[0, a] = omega_next[0, a]
        v[0, a] = v_next[0, a]
    for q in range(theta.shape[1]):
        theta[0, q] = theta_next[0, q]
    for i in range(warn.shape[0]):
        if warn[i] > 0:
            return MUJOCO
    return OK


@njit(nogil=True, cache=True)
def run_block(k0, k1, ip, fp, mptr, views, sched, sense, law, plant, st, blk, cols):
    """Ticks k0 .. k1 − 1 with the built-in law into rows 0 .. k1 − k0 − 1; returns
    (rows recorded, stop code)."""
    # the bundles as views without reference counts, for this call only (sim/borrow.py)
    ip, fp, mptr, views, sched = borrowed(ip), borrowed(fp), borrowed(mptr), borrowed(views), \
        borrowed(sched)
    sense, law, plant, st, blk = borrowed(sense), borrowed(law), borrowed(plant), borrowed(st), \
        borrowed(blk)
    cols = borrowed(cols)
    for k in range(k0, k1):
        j = k - k0
        code = tick_sense(k, j, ip, fp, mptr, views, sched, sense, st, blk, cols)
        if code != OK:
            return j, code
        code = tick_law(j, ip, fp, law, st, blk)
        if code != OK:
            return j, code
        code = tick_act(k, j, ip, fp, mptr, views, sched, sense, plant, st, blk, cols)
        if code != OK:
            return j + 1, code
    return k1 - k0, OK


