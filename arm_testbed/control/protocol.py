"""The controller protocol: what the episode asks of any control law, built in or plug-in.

A controller is a discrete-time system with a declared fixed period (Drake's shape): at each
control tick t_k = k·period_s the episode calls ``step(t_k, x_k, mode_k, ref_k)`` and holds the
returned torque until t_{k+1}. ``ref_k`` is the scenario's ``[reference]`` at t_k, an array
(r rad, ṙ rad/s, r̈ rad/s²) — zeros for regulation. A ``step`` that takes three arguments
(``step(t, x, mode)``, the older form) is called without it: decided once per episode from its
signature, not per tick.

Joint limits: a controller with an attribute ``limits`` gets the scenario's
:class:`arm_testbed.model.limits.Limits` assigned to it before ``reset`` (``joint_range_rad``,
``max_velocity_rad_s``; None where not posed).

Saturation stays in the actuator (MuJoCo's ctrlrange/forcerange = ±ρ), so a controller returns
the *commanded* torque.

The built-in composite law (and its parts) satisfies this protocol through
:class:`arm_testbed.control.law.CompositeController`; the episode runs it on a compiled fast path
and calls ``step`` in Python only for other controllers.
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Controller(Protocol):
    """A fixed-rate controller for the arm.

    Attributes
    ----------
    period_s : float
        Control period T_c (s); an integer multiple of the scenario's physics step.
    """

    period_s: float

    def reset(self, x0: np.ndarray, mode: int) -> None:
        """Start an episode.

        Parameters
        ----------
        x0 : ndarray, shape (n,)
            The state as measured at t = 0 (x1 rad, x2 rad/s on the arm).
        mode : int
            The 0-based mode index the controller believes at t = 0.
        """

    def step(self, t: float, x: np.ndarray, mode: int, ref: np.ndarray) -> float:
        """One control tick.

        Parameters
        ----------
        t : float
            The tick's time t_k (s).
        x : ndarray, shape (n,)
            The measured state (rad, rad/s).
        mode : int
            The believed 0-based mode index.
        ref : ndarray, shape (3,)
            The reference (r, ṙ, r̈) (rad, rad/s, rad/s²); zeros for regulation. It may be
            left out of the signature: a three-argument ``step`` is called without it.

        Returns
        -------
        float
            The commanded torque u_k (N·m), held until the next tick (m numbers for an arm
            with m inputs: :func:`command_value`).
        """


def step_takes_reference(controller: object) -> bool:
    """True when ``controller.step`` accepts a fourth positional argument (the reference)."""
    import inspect

    try:
        sig = inspect.signature(controller.step)
    except (TypeError, ValueError):
        return False
    n = 0
    for p in sig.parameters.values():
        if p.kind is p.VAR_POSITIONAL:
            return True
        if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD):
            n += 1
    return n >= 4


def give_limits(controller: object, limits) -> None:
    """Assign the scenario's limits to a controller that declares a ``limits`` attribute."""
    if hasattr(controller, "limits"):
        try:
            controller.limits = limits
        except AttributeError:  # a read-only property: the controller keeps its own
            pass


class LawSettings(Protocol):
    """What the core asks of a resolved controller, whatever its case: the built-in law's
    :class:`~arm_testbed.control.params.ControllerParams`, a plug-in's
    :class:`~arm_testbed.control.plugin.PluginSpec`, or the harness's ``BuiltinLaw`` and
    ``PluginLaw`` that hold them. The core branches on ``is_plugin``, never on a kind string.

    Attributes
    ----------
    is_plugin : bool
        True for Python code called per tick: sweeps run it episode by episode (not in the
        batched kernel), and it has no certificate.
    period_s : float
        Control period T_c (s).
    """

    is_plugin: bool
    period_s: float


def command_value(u: object, m: int = 1) -> float | np.ndarray:
    """A controller's ``step`` return checked for an input of width ``m``.

    Parameters
    ----------
    u : object
        What ``step`` returned: a number for m = 1, an array-like of m numbers otherwise
        (N·m per input channel).
    m : int
        Input width (1 for the single-link arm).

    Returns
    -------
    float or ndarray
        The command as a float (m = 1) or a float64 array of shape (m,).

    Raises
    ------
    ValueError
        When it is not a finite number (m = 1) or not m finite numbers.
    """
    if m == 1:
        u = float(u) if isinstance(u, int | float | np.floating | np.integer) else u
        if not isinstance(u, float) or not math.isfinite(u):
            raise ValueError(f"step() returned {u!r}, not a finite number")
        return u
    try:
        a = np.asarray(u, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        a = None
    if a is None or a.shape != (m,) or not np.isfinite(a).all():
        raise ValueError(f"step() returned {u!r}, not {m} finite numbers")
    return a


def signals_of(controller: object) -> dict[str, float]:
    """The controller's optional extra per-tick signals.

    Parameters
    ----------
    controller : object
        A controller; its ``signals()``, if it has one, returns {name: number}.

    Returns
    -------
    dict of str to float
        ``signals()`` as a dict, or {} without one.
    """
    fn = getattr(controller, "signals", None)
    return dict(fn()) if callable(fn) else {}
