"""The controller protocol: what the episode asks of any control law, built in or plug-in.

A controller is a discrete-time system with a declared fixed period (Drake's shape): at each
control tick t_k = k·period_s the episode calls ``step(t_k, x_k, mode_k)`` and holds the returned
torque until t_{k+1}. Saturation stays in the actuator (MuJoCo's ctrlrange/forcerange = ±ρ), so a
controller returns the *commanded* torque.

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

    def step(self, t: float, x: np.ndarray, mode: int) -> float:
        """One tick at time ``t`` (s) with the measured state ``x`` (n,) and the believed 0-based
        mode index; returns the commanded torque u_k in N·m (held until the next tick)."""


def signals_of(controller: object) -> dict[str, float]:
    """The controller's optional extra per-tick signals (``signals()``), or {}."""
    fn = getattr(controller, "signals", None)
    return dict(fn()) if callable(fn) else {}
