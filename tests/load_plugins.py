"""Disturbance plug-ins for tests/test_uncertainty.py (plant/disturbance_plugin.py's protocol)."""

from __future__ import annotations

import math

import numpy as np


class Viscous:
    """A state-dependent load: −c x2 (N·m), plus a seeded random offset drawn at reset."""

    def __init__(self, c: float = 0.2, offset_std: float = 0.05) -> None:
        self.c, self.offset_std = c, offset_std
        self.calls = 0

    def reset(self, seed, x0, mode) -> None:
        self.offset = float(np.random.default_rng(seed).normal(0.0, self.offset_std))
        self.calls = 0

    def torque(self, t, x, mode) -> float:
        self.calls += 1
        return -self.c * float(x[1]) + self.offset


class NanAt:
    """Returns NaN from t = at_s on."""

    def __init__(self, at_s: float = 0.5) -> None:
        self.at_s = at_s

    def reset(self, seed, x0, mode) -> None:
        pass

    def torque(self, t, x, mode) -> float:
        return math.nan if t >= self.at_s else 0.1


class RaisesAt(NanAt):
    def torque(self, t, x, mode) -> float:
        if t >= self.at_s:
            raise RuntimeError("load cell disconnected")
        return 0.1


class NoTorque:
    def reset(self, seed, x0, mode) -> None:
        pass
