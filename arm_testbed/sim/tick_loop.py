"""Ticks stepped with Python in the loop: a Python controller's ``step`` and/or a disturbance
plug-in's ``torque`` (arm_testbed/plant/disturbance_plugin.py) between the episode's compiled
stages. The compiled built-in law without a plug-in runs a whole block in one kernel call
(``KernelEpisode.run_block``) instead; both record the same rows.

Per tick k: ``tick_sense`` (compiled); the law — a Python controller's ``step(t, y, σ, ref)``
(``ref`` = (r, ṙ, r̈) of ``[reference]``, zeros without one; ``step(t, y, σ)`` when the
controller's ``step`` takes three arguments, decided once per episode), or the
built-in composite law's compiled ``tick_law`` —; with a disturbance plug-in, its
``torque(t_k, x_k, r_k)`` on the TRUE state and mode, added to the scenario's load torque of the
tick; ``tick_act`` (compiled). A block is one compiled call
(:func:`arm_testbed.sim.callback_kernel.callback_block`) that calls back into Python once a
tick for the plug-in(s): the plug-in path costs the plug-in's own calls, one ctypes callback and
a fresh copy of y_k (and of the reference row) a tick, not a Python loop over compiled calls.
"""

from __future__ import annotations

import math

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
from arm_testbed.sim.callback_kernel import CALLBACK_STOP, POLL, TICK, callback_block


def python_block(ep, controller, dist, k0: int, k1: int, sink, should_stop) -> BlockOutcome:
    """Ticks k0 .. k1 − 1 of the KernelEpisode ``ep``, in one compiled call
    (:func:`arm_testbed.sim.callback_kernel.callback_block`) that calls back into Python once a
    tick for the plug-in(s).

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
    cb = _Callbacks(ep, controller, dist, sink, should_stop)
    poll_every = POLL_TICKS if should_stop is not None else 0
    rows, code = callback_block(k0, k1, controller is None, poll_every, cb.tick_fn, cb.poll_fn,
                                ep.ip, ep.fp, ep.mptr, ep.views, ep.sched, ep.sense, ep.law,
                                ep.plant, ep.st, ep.blk, ep.cols)
    if cb.raised is not None:  # a signal's Interrupted (or the like) inside a callback
        raise cb.raised
    if code == CALLBACK_STOP:  # rows: j for a failed plug-in, j + 1 after a poll
        return BlockOutcome(int(rows), cb.stop)
    return ep.outcome(k0, int(rows), int(code))


#: Ticks between two polls of ``should_stop`` (signals).
POLL_TICKS = 100


class _Callbacks:
    """The Python side of one block's callbacks: the plug-in's ``step`` (bound once; called
    with a fresh copy of y_k and of the reference row, as a plug-in may keep them), its
    ``signals()``, the disturbance's ``torque``; the stop a callback met (``stop``), or the
    BaseException it caught (``raised``: a ctypes callback cannot raise through the compiled
    block)."""

    def __init__(self, ep, controller, dist, sink, should_stop) -> None:
        self.stop: tuple[str, float, str] | None = None
        self.raised: BaseException | None = None
        self.should_stop = should_stop
        self.Tc = ep.Tc
        if controller is None:
            tick = self._dist_only(ep, dist)
        else:
            tick = self._plugin(ep, controller, dist, sink)
        self.tick_fn = TICK(tick)
        self.poll_fn = POLL(self._poll)

    def _plugin(self, ep, controller, dist, sink):
        step = controller.step
        y = ep.y
        takes_ref = ep.takes_ref
        ref_rows = ep.ref_rows
        # without a [reference] every row is zeros: a copy of one zero row (no row view a tick)
        zeros = None if ep.reference.posed else np.zeros(ref_rows.shape[1])
        sig = getattr(controller, "signals", None)
        signals = sink.signals if callable(sig) else None
        B = ep.B
        torque = self._torque(ep, dist) if dist is not None else None
        fail = self._fail
        f64 = np.float64

        def tick(k: int, j: int, t: float, sigma: int) -> float:
            try:
                try:
                    if not takes_ref:
                        u = step(t, y.copy(), sigma)
                    elif zeros is not None:
                        u = step(t, y.copy(), sigma, zeros.copy())
                    else:
                        u = step(t, y.copy(), sigma, ref_rows[j].copy())
                    if type(u) is f64:  # x[0] arithmetic gives numpy's float64, a float
                        u = float(u)
                    if type(u) is not float or u - u != 0.0:  # not a finite float: the check
                        u = command_value(u)  # m = 1
                    if signals is not None:
                        values = sig()
                        signals(j, values if type(values) is dict else dict(values), B)
                except Exception as exc:  # noqa: BLE001 - a plug-in's failure stops its episode
                    return fail(j, CONTROLLER_ERROR, t, exc)
                if torque is not None and torque(k, j, t) != 0:
                    return math.nan
                return u
            except BaseException as exc:  # a signal's Interrupted: raised after the block
                self.raised = exc
                return math.nan

        return tick

    def _dist_only(self, ep, dist):
        torque = self._torque(ep, dist)

        def tick(k: int, j: int, t: float, sigma: int) -> float:
            try:
                return math.nan if torque(k, j, t) != 0 else 0.0
            except BaseException as exc:  # a signal's Interrupted: raised after the block
                self.raised = exc
                return math.nan

        return tick

    def _torque(self, ep, dist):
        """The disturbance's tick: its torque on the TRUE state and mode added to the load
        torque of row j; 0, or 1 when it failed (``stop`` set)."""
        from arm_testbed.plant.disturbance_plugin import torque_value

        load = ep.blk[3]
        x_true = ep.st[kernel.S_X]
        mode = ep.st[kernel.S_MODE]
        fn = dist.torque
        fail = self._fail

        def torque(k: int, j: int, t: float) -> int:
            try:
                tau = torque_value(fn(t, x_true[0].copy(), int(mode[0])))
            except Exception as exc:  # noqa: BLE001 - the disturbance's failure stops it
                fail(j, DISTURBANCE_ERROR, t, exc)
                return 1
            load[j] = load[j] + tau
            return 0

        return torque

    def _fail(self, j: int, reason: str, t: float, exc: Exception) -> float:
        self.stop = (reason, t, f"{type(exc).__name__}: {exc}")
        return math.nan

    def _poll(self, k: int) -> int:
        try:
            if self.should_stop():
                self.stop = (INTERRUPTED, k * self.Tc + self.Tc, SIGNAL_DETAIL)
                return 1
        except BaseException as exc:  # noqa: BLE001 - raised after the block
            self.raised = exc
            return 1
        return 0


def reset_disturbance(dist, seed: int, x0: np.ndarray, mode: int) -> tuple[str, str] | None:
    """``dist.reset(seed, x0, mode)`` (x0: rad, rad/s; mode 0-based); (reason, detail) when it
    raises."""
    try:
        dist.reset(int(seed), np.array(x0, dtype=float), int(mode))
    except Exception as exc:  # noqa: BLE001 - the user's reset: the episode stops at t = 0
        return DISTURBANCE_ERROR, f"reset(): {type(exc).__name__}: {exc}"
    return None
