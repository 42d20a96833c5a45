"""Gaussian RBF network basis ξ(x), Section 2: ξ_j(x) = exp(−‖x − ζ_j‖² / (2σ²))."""

from __future__ import annotations

import numpy as np

from arm_testbed.control.params import RBFLayout


def basis(layout: RBFLayout, x: np.ndarray) -> np.ndarray:
    """ξ(x) for x of shape (E, n): returns (E, N). With ``normalize``, ξ_j / Σ_k ξ_k."""
    diff = x[:, None, :] - layout.centres
    xi = np.exp((diff * diff).sum(axis=2) * (-0.5 / layout.width**2))
    if layout.normalize:
        xi /= np.maximum(xi.sum(axis=1, keepdims=True), 1e-300)
    return xi
