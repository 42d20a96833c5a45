"""Ticks stepped from Python over the episode's compiled stages: a Python controller's ``step``
and/or a disturbance plug-in's ``torque`` (arm_testbed/plant/disturbance_plugin.py) between
them. The compiled built-in law without a plug-in runs a whole block in one kernel call
(``KernelEpisode.run_block``) instead; both record the same rows.

Per tick k: ``tick_sense`` (compiled); the law — a Python controller's ``step(t, y, σ, ref)``
(``ref`` = (r, ṙ, r̈) of ``[reference]``, zeros without one; ``step(t, y, σ)`` when the
controller's ``step`` takes three arguments, decided once per episode), or the
built-in composite law's compiled ``tick_law`` —; with a disturbance plug-in, its
``torque(t_k, x_k, r_k)`` on the TRUE state and mode, added to the scenario's load torque of the
tick; ``tick_act`` (compiled). The built-in law keeps its compiled tick: a disturbance plug-in
costs its own call plus three compiled calls from Python per tick instead of one per block.
"""

from __future__ import annotations

import numpy as np

from arm_testbed.control.protocol import command_value
from arm_testbed.sim import kernel
from arm_testbed.sim.blocks import (
    CONTROLLER_ERROR,
    DISTURBANCE_ERROR,
    INTERRUPTED,
    SIGNAL_DETAIL,
    BlockOutcome,
)


def python_block(ep, controller, dist, k0: int, k1: int, sink, should_stop) -> BlockOutcome:
    """Ticks k0 .. k1 − 1 of the KernelEpisode ``ep``.

    Parameters
    ----------
    ep : KernelEpisode
        The episode's compiled stages and state.
    controller : object or None
        A Python controller (``step(t, y, mode) -> float``, N·m); None: the built-in law.
    dist : object or None
        A disturbance plug-in instance (``torque(t, x, mode) -> float``, N·m), or None.
    k0, k1 : int
        The block's first tick and one past its last.
    sink : BlockSink
        Receives a Python controller's ``signals()``.
    should_stop : callable or None
        Polled every 100 ticks.
    """
    from arm_testbed.plant.disturbance_plugin import torque_value

    Tc = ep.Tc
    load = ep.blk[3]
    x_true = ep.st[kernel.S_X]
    mode = ep.st[kernel.S_MODE]
    takes_ref = ep.takes_ref
    for k in range(k0, k1):
        j = k - k0
        code = ep.sense_tick(k, j)
        if code != kernel.OK:
            return ep.outcome(k0, j, code)
        t = k * Tc
        if controller is None:
            code = int(kernel.tick_law(j, ep.ip, ep.fp, ep.law, ep.st, ep.blk))
            if code != kernel.OK:
                return ep.outcome(k0, j, code)
            u = float(ep.st[kernel.S_U][0])
        else:
            try:
                if takes_ref:
                    u = controller.step(t, ep.y.copy(), ep.sigma, ep.ref_rows[j].copy())
                else:
                    u = controller.step(t, ep.y.copy(), ep.sigma)
                u = command_value(u)  # m = 1
                sig = getattr(controller, "signals", None)
                if callable(sig):
                    sink.signals(j, dict(sig()), ep.B)
            except Exception as exc:  # noqa: BLE001 - a plug-in's failure stops its episode
                return BlockOutcome(j, (CONTROLLER_ERROR, t, f"{type(exc).__name__}: {exc}"))
        if dist is not None:
            try:
                tau = torque_value(dist.torque(t, x_true[0].copy(), int(mode[0])))
            except Exception as exc:  # noqa: BLE001 - the disturbance's failure stops it
                return BlockOutcome(j, (DISTURBANCE_ERROR, t, f"{type(exc).__name__}: {exc}"))
            load[j] = load[j] + tau
        code = ep.act_tick(k, j, u)
        if code != kernel.OK:
            return ep.outcome(k0, j + 1, code)
        if should_stop is not None and j % 100 == 99 and should_stop():
            return BlockOutcome(j + 1, (INTERRUPTED, t + Tc, SIGNAL_DETAIL))
    return BlockOutcome(k1 - k0)


def reset_disturbance(dist, seed: int, x0: np.ndarray, mode: int) -> tuple[str, str] | None:
    """``dist.reset(seed, x0, mode)`` (x0: rad, rad/s; mode 0-based); (reason, detail) when it
    raises."""
    try:
        dist.reset(int(seed), np.array(x0, dtype=float), int(mode))
    except Exception as exc:  # noqa: BLE001 - the user's reset: the episode stops at t = 0
        return DISTURBANCE_ERROR, f"reset(): {type(exc).__name__}: {exc}"
    return None
