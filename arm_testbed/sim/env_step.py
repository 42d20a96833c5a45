"""One Gymnasium step of the arm as one compiled call: the episode kernel's ``tick_act`` of tick k
with the agent's torque, then ``tick_sense`` of tick k + 1 (the next observation), the
observation and the reward written into a small float64 row — for one arm
(:class:`arm_testbed.gym_env.MarkovArmEnv`) or N arms in one call
(:class:`arm_testbed.gym_vector.MarkovArmVecEnv`).

The stages are the kernel's own (arm_testbed/sim/kernel.py, inlined), so a step gives the bits
of a plug-in episode's tick; what is new is only that no per-step Python stands between them.
An arm's argument bundles (:func:`bundle`) travel in a ``numba.typed.List``: numba types a
typed list in O(1) when it is called, while a tuple of ~60 arrays costs it ≈ 15× a one-array
call per call (measured on the arm; that, not the physics, was most of a step).

Per arm, the row ``out`` (layout ``O_*``) holds the observation state of the env between
steps: x (rad, rad/s) as the sensing stage measured it (MuJoCo's state after the horizon or a
failed sensing stage), the believed mode σ (0-based), the applied torque of the step (N·m),
the step's reward, and the stop code of the step (``CODE_*``: 0, or which stage stopped and
the kernel's stop code).

``nxt`` says what follows tick k's act stage: ``NEXT_SENSE`` (sense tick k + 1 in the same
block), ``NEXT_BLOCK`` (tick k + 1 starts a new block: the caller hands the block on, draws
the next one and calls :func:`sense`), ``NEXT_HORIZON`` (k + 1 is the horizon: the observation
is MuJoCo's state).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba.typed import List

from arm_testbed.sim.borrow import borrowed
from arm_testbed.sim.kernel import (
    C_SAT_U,
    OK,
    S_SIGMA,
    S_U,
    S_Y1,
    tick_act,
    tick_sense,
)

#: ``out`` row layout: x1 (rad), x2 (rad/s), σ (0-based), applied torque (N·m), reward, code.
O_X1, O_X2, O_MODE, O_SAT_U, O_REWARD, O_CODE = range(6)
W_OUT = 6
#: ``rp`` (reward parameters) layout: c (u_weight, rad²/(N·m)²), T_c (s), reward_scale.
R_UW, R_TC, R_SCALE = range(3)
NEXT_BLOCK, NEXT_SENSE, NEXT_HORIZON = 0, 1, 2
#: ``out[O_CODE]``: 0, or ACT + kernel code (tick k's act stage stopped), or SENSE + kernel
#: code (tick k + 1's sensing stage stopped).
CODE_ACT, CODE_SENSE = 10, 20


def bundle(ep) -> tuple:
    """The argument bundles of a :class:`arm_testbed.sim.episode.KernelEpisode` that the two
    stages read, in :func:`step`'s order (call again after each ``prepare_block``: the block's
    samples are new arrays)."""
    return (ep.ip, ep.fp, ep.mptr, ep.views, ep.sched, ep.sense, ep.plant, ep.st, ep.blk,
            ep.cols)


def bundles(eps) -> List:
    """A typed list of :func:`bundle` of each episode (one call types it in O(1))."""
    out = List()
    for ep in eps:
        out.append(bundle(ep))
    return out


@njit(nogil=True, cache=True, inline="always")
def _plant_state(views, o):
    qpos, qvel = views[0], views[1]
    o[O_X1] = qpos[0]
    o[O_X2] = qvel[0]


@njit(nogil=True, cache=True, inline="always")
def _reward(u, rp, o):
    """−scale·(‖x‖² + c u²)·T_c at the row's x (−inf when ‖x‖² is not finite); ‖x‖² summed
    from the first coordinate up, as portable_linalg.row_squared_norms."""
    sq = 0.0
    sq = sq + o[O_X1] * o[O_X1]
    sq = sq + o[O_X2] * o[O_X2]
    if math.isfinite(sq):
        r = -(sq + rp[R_UW] * u * u) * rp[R_TC]
    else:
        r = -math.inf
    if rp[R_SCALE] != 1.0:
        r *= rp[R_SCALE]
    o[O_REWARD] = r


@njit(nogil=True, cache=True, inline="always")
def _sense(k, j, b, o):
    """Tick k's sensing stage into block row j; the observation into ``o``; the kernel code."""
    ip, fp, mptr, views, sched, sense, plant, st, blk, cols = b
    code = tick_sense(k, j, ip, fp, mptr, views, sched, sense, st, blk, cols)
    if code == OK:
        y = st[S_Y1]
        o[O_X1] = y[0]
        o[O_X2] = y[1]
        o[O_MODE] = st[S_SIGMA][0]
    else:
        _plant_state(views, o)
    return code


@njit(nogil=True, cache=True, inline="always")
def _tick(b, k, j, u, nxt, rp, o):
    ip, fp, mptr, views, sched, sense, plant, st, blk, cols = b
    ip, fp, mptr, views, sched = borrowed(ip), borrowed(fp), borrowed(mptr), borrowed(views), \
        borrowed(sched)
    sense, plant, st, blk, cols = borrowed(sense), borrowed(plant), borrowed(st), \
        borrowed(blk), borrowed(cols)
    st[S_U][0] = u
    code = tick_act(k, j, ip, fp, mptr, views, sched, sense, plant, st, blk, cols)
    buf, co = cols
    o[O_SAT_U] = buf[j, co[C_SAT_U]]
    if code != OK:
        o[O_CODE] = CODE_ACT + code
        if nxt == NEXT_HORIZON:
            _plant_state(views, o)
    else:
        o[O_CODE] = 0
        if nxt == NEXT_SENSE:
            code = _sense(k + 1, j + 1, (ip, fp, mptr, views, sched, sense, plant, st, blk,
                                         cols), o)
            if code != OK:
                o[O_CODE] = CODE_SENSE + code
        elif nxt == NEXT_HORIZON:
            _plant_state(views, o)
    _reward(u, rp, o)


@njit(nogil=True, cache=True)
def step(bs, i, k, j, u, nxt, rp, out):
    """Arm i of ``bs``: tick k (block row j) acted with the torque u (N·m), then ``nxt``;
    ``out`` its row (``O_*``)."""
    _tick(bs[i], k, j, u, nxt, rp, out)


@njit(nogil=True, cache=True)
def step_many(bs, k, j, u, nxt, live, rp, out):
    """:func:`step` for every arm i with ``live[i]`` (arrays over the arms; ``out`` (N, W_OUT)):
    the arms one after another in one call."""
    for i in range(len(bs)):
        if live[i]:
            _tick(bs[i], k[i], j[i], u[i], nxt[i], rp, out[i])


@njit(nogil=True, cache=True)
def sense(bs, i, k, j, u, rp, out):
    """Arm i's sensing stage of tick k (block row j) after a block change (or at reset), its
    observation and the reward of the torque u (N·m) into ``out``; returns the kernel code."""
    code = _sense(k, j, bs[i], out)
    _reward(u, rp, out)
    return code


def reward_params(u_weight: float, period_s: float, scale: float) -> np.ndarray:
    """``rp``: c (rad²/(N·m)²), T_c (s), the reward scale."""
    rp = np.zeros(3)
    rp[R_UW], rp[R_TC], rp[R_SCALE] = u_weight, period_s, scale
    return rp
