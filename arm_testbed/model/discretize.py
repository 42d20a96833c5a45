"""Exact zero-order-hold discretisation of linear dynamics ẏ = F y + G w, w held over T."""

from __future__ import annotations

import numpy as np

from arm_testbed.model.portable_linalg import expm


def zoh(F: np.ndarray, G: np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray]:
    """Φ = e^{F T}, Γ = ∫_0^T e^{F τ} dτ · G, from one matrix exponential (Van Loan)."""
    a, b = F.shape[0], G.shape[1]
    big = np.zeros((a + b, a + b))
    big[:a, :a] = F * T
    big[:a, a:] = G * T
    e = expm(big)  # fixed-order arithmetic: the same Φ, Γ on every CPU
    return e[:a, :a], e[:a, a:]
