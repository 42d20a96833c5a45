"""The exosystem of eq. (2): ω̇ = W_r(t) ω + G_r(t) d2(t), d0 = V_r(t) ω.

Integrated continuously across mode switches (ω never resets). On a grid of step h the update is
exact for d2 held over a step: ω_{j+1} = e^{W_i h} ω_j + ∫_0^h e^{W_i τ} dτ G_i d2(t_j).
"""

from __future__ import annotations

import numpy as np

from arm_testbed.model.discretize import zoh
from arm_testbed.model.system import MJSystem


def discretize(system: MJSystem, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-mode (Φ_i, Γ_i), shapes (s, r, r) and (s, r)."""
    phis, gams = [], []
    for m in system.modes:
        phi, gam = zoh(m.W, m.G, h)
        phis.append(phi)
        gams.append(gam[:, 0])
    return np.stack(phis), np.stack(gams)
