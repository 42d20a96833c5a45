"""The exosystem of eq. (2): ω̇ = W_r(t) ω + G_r(t) d2(t), d0 = V_r(t) ω.

Integrated continuously across mode switches (ω never resets). On the physics grid with step h
the update is exact for d2 held over a step: ω_{j+1} = e^{W_i h} ω_j + ∫_0^h e^{W_i τ} dτ G_i d2(t_j).
"""

from __future__ import annotations

import numpy as np

from arm_testbed.discretize import zoh
from arm_testbed.system import MJSystem


def discretize(system: MJSystem, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-mode (Φ_i, Γ_i), shapes (s, r, r) and (s, r)."""
    phis, gams = [], []
    for m in system.modes:
        phi, gam = zoh(m.W, m.G, h)
        phis.append(phi)
        gams.append(gam[:, 0])
    return np.stack(phis), np.stack(gams)


def trajectory(
    system: MJSystem, modes: np.ndarray, d2: np.ndarray, omega0: np.ndarray, h: float
) -> np.ndarray:
    """ω at every physics step: ``modes`` and ``d2`` are (nsteps,), result (nsteps + 1, r)."""
    phi, gam = discretize(system, h)
    out = np.empty((len(modes) + 1, system.r))
    w = np.asarray(omega0, dtype=float).copy()
    out[0] = w
    # piecewise-constant mode: iterate segment by segment with one matrix per segment
    change = np.flatnonzero(np.diff(modes)) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(modes)]])
    for a, b in zip(starts, ends, strict=True):
        P, g = phi[modes[a]], gam[modes[a]]
        for j in range(a, b):
            w = P @ w + g * d2[j]
            out[j + 1] = w
    return out
