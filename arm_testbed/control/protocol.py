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

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Controller(Protocol):
    """A fixed-rate controller for the arm.

    Attributes:
        period_s: control period T_c in seconds; must be an integer multiple of the scenario's
            physics step.
    """

    period_s: float

    def reset(self, x0: np.ndarray, mode: int) -> None:
        """Start an episode. ``x0`` (n,): the state as measured at t = 0 (x1 rad, x2 rad/s on
        the arm); ``mode``: the 0-based mode index the controller believes at t = 0."""

    def step(self, t: float, x: np.ndarray, mode: int, ref: np.ndarray) -> float:
        """One tick at time ``t`` (s) with the measured state ``x`` (n,), the believed 0-based
        mode index and the reference ``ref`` = (r, ṙ, r̈); returns the commanded torque u_k in
        N·m (held until the next tick). ``ref`` may be left out of the signature."""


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


def signals_of(controller: object) -> dict[str, float]:
    """The controller's optional extra per-tick signals (``signals()``), or {}."""
    fn = getattr(controller, "signals", None)
    return dict(fn()) if callable(fn) else {}
