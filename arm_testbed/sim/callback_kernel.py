"""A block of control ticks in one compiled call that calls back into Python once a tick: the
plug-in path of sim/tick_loop.py (a Python controller's ``step`` and/or a disturbance
plug-in's ``torque`` between the compiled stages).

The tick's stages are the kernel's own (:func:`arm_testbed.sim.kernel.tick_sense`,
``tick_law`` for the built-in law, ``tick_act``), on views borrowed once per block
(sim/borrow.py), so every bit is that of the stages called one at a time from Python. Between
sense and act the block calls ``tick(k, j, t_k, σ_k)``, a ctypes callback (``TICK``) into
Python that calls the plug-in and returns the command u_k (N·m); a non-finite return stops
the block, the callback having kept the reason. Every ``poll_every`` ticks, after the act,
``poll(k)`` (``POLL``) asks whether to stop (signals). A ctypes callback takes the GIL itself,
so the block releases it (``nogil``) between callbacks, as the stages did when called one at
a time.

What this saves against one Python loop calling ``tick_sense`` and ``tick_act``: numba's
dispatcher typing and unboxing the ≈ 60 arrays of their argument bundles twice a tick
(tens of µs a tick), and the loop's own bookkeeping.
"""

from __future__ import annotations

import ctypes
import math

from numba import njit

from arm_testbed.sim.borrow import borrowed
from arm_testbed.sim.kernel import F_TC, OK, S_SIGMA, S_U, tick_act, tick_law, tick_sense

#: ``tick(k, j, t_k s, σ_k 0-based) -> u_k`` (N·m; NaN: stop, the callback kept why).
TICK = ctypes.CFUNCTYPE(ctypes.c_double, ctypes.c_int64, ctypes.c_int64, ctypes.c_double,
                        ctypes.c_int64)
#: ``poll(k) -> 1`` to stop after tick k (the callback kept why), 0 to go on.
POLL = ctypes.CFUNCTYPE(ctypes.c_int64, ctypes.c_int64)
#: The stop code of a block that a callback stopped (the kernel's codes are ≥ 0).
CALLBACK_STOP = -1


@njit(nogil=True, cache=True)
def callback_block(k0, k1, builtin, poll_every, tick, poll, ip, fp, mptr, views, sched, sense,
                   law, plant, st, blk, cols):
    """Ticks k0 .. k1 − 1 into rows 0 .. k1 − k0 − 1: sense, the built-in law when
    ``builtin``, ``tick`` (its return is the command unless ``builtin``), act, and ``poll``
    after every ``poll_every``-th tick of the block (0: never). Returns (rows recorded, stop
    code): a kernel code, or CALLBACK_STOP."""
    ip, fp, mptr, views, sched = borrowed(ip), borrowed(fp), borrowed(mptr), borrowed(views), \
        borrowed(sched)
    sense, law, plant, st, blk = borrowed(sense), borrowed(law), borrowed(plant), borrowed(st), \
        borrowed(blk)
    cols = borrowed(cols)
    u1, sig1 = st[S_U], st[S_SIGMA]
    for k in range(k0, k1):
        j = k - k0
        code = tick_sense(k, j, ip, fp, mptr, views, sched, sense, st, blk, cols)
        if code != OK:
            return j, code
        if builtin:
            code = tick_law(j, ip, fp, law, st, blk)
            if code != OK:
                return j, code
        u = tick(k, j, k * fp[F_TC], sig1[0])
        if not math.isfinite(u):
            return j, CALLBACK_STOP
        if not builtin:
            u1[0] = u
        code = tick_act(k, j, ip, fp, mptr, views, sched, sense, plant, st, blk, cols)
        if code != OK:
            return j + 1, code
        if poll_every > 0 and j % poll_every == poll_every - 1 and poll(k) != 0:
            return j + 1, CALLBACK_STOP
    return k1 - k0, OK
