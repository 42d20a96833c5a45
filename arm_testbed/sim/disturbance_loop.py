"""Ticks with a disturbance plug-in (arm_testbed/plant/disturbance_plugin.py): the compiled
stages called one by one from Python, with the plug-in's one Python call per control tick
between the law and the plant.

Per tick k: ``tick_sense`` (compiled); the law — the built-in composite law's compiled
``tick_law``, or a Python controller's ``step`` — ; the plug-in's ``torque(t_k, x_k, r_k)`` on
the TRUE state and mode, added to the scenario's load torque of the tick; ``tick_act``
(compiled). The built-in law therefore keeps its compiled tick; the price of the plug-in is its
own call plus three compiled calls from Python per tick instead of one per block.
"""

from __future__ import annotations

import math

import numpy as np

from arm_testbed.plant.disturbance_plugin import torque_value
from arm_testbed.sim import kernel


def disturbance_block(ep, controller, dist, k0: int, k1: int, sink, should_stop):
    """Ticks k0 .. k1 − 1 of KernelEpisode ``ep`` with the plug-in instance ``dist``; returns
    (rows, stop code, None or (reason, t, detail)) like the Python-controller block."""
    Tc = ep.Tc
    load = ep.blk[3]
    x_true = ep.st[kernel.S_X]
    mode = ep.st[kernel.S_MODE]
    for k in range(k0, k1):
        j = k - k0
        code = ep.sense_tick(k, j)
        if code != kernel.OK:
            return j, code, None
        t = k * Tc
        if controller is None:
            code = int(kernel.tick_law(ep.ip, ep.fp, ep.law, ep.st))
            if code != kernel.OK:
                return j, code, None
            u = float(ep.st[kernel.S_U][0])
        else:
            try:
                u = controller.step(t, ep.y.copy(), ep.sigma)
                u = float(u) if isinstance(u, int | float | np.floating | np.integer) else u
                if not isinstance(u, float) or not math.isfinite(u):
                    raise ValueError(f"step() returned {u!r}, not a finite number")
                sig = getattr(controller, "signals", None)
                if callable(sig):
                    sink.signals(j, dict(sig()), ep.B)
            except Exception as exc:  # noqa: BLE001 - a plug-in's failure stops its episode
                return j, kernel.OK, ("controller_error", t, f"{type(exc).__name__}: {exc}")
        try:
            tau = torque_value(dist.torque(t, x_true[0].copy(), int(mode[0])))
        except Exception as exc:  # noqa: BLE001 - the disturbance's failure stops its episode
            return j, kernel.OK, ("disturbance_error", t, f"{type(exc).__name__}: {exc}")
        load[j] = load[j] + tau
        code = ep.act_tick(k, j, u)
        if code != kernel.OK:
            return j + 1, code, None
        if should_stop is not None and j % 100 == 99 and should_stop():
            return j + 1, kernel.OK, ("interrupted", t + Tc, "stopped by signal")
    return k1 - k0, kernel.OK, None


def reset_disturbance(dist, seed: int, x0: np.ndarray, mode: int) -> tuple[str, str] | None:
    """``dist.reset(seed, x0, mode)``; (reason, detail) when it raises."""
    try:
        dist.reset(int(seed), np.array(x0, dtype=float), int(mode))
    except Exception as exc:  # noqa: BLE001 - the user's reset: the episode stops at t = 0
        return "disturbance_error", f"reset(): {type(exc).__name__}: {exc}"
    return None
