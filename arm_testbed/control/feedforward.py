"""The tracking feedforward of a design model: the torque that holds a reference on it.

For mode i's design model ẋ = A_i x + B_i u + E_i d1 (eq. 1 without the disturbances the
controller does not know; on the arm d1 = sin x1, gravity), the reference x_ref = (r, ṙ) with
ẋ_ref = (ṙ, r̈) is a solution when u = u_ff with

    u_ff = B_i⁺ (ẋ_ref − A_i x_ref − E_i sin r),   B_i⁺ = B_iᵀ / (B_iᵀ B_i)

(exact on the arm, whose B_i = [0, 1/J_i]ᵀ: u_ff = J_i r̈ + D ṙ + m_i g L sin r). The compiled
composite law computes the same expression in sim/kernel.py ``tick_law``; this is its Python
form for the plug-in baselines, plain ``math`` arithmetic (CPU-independent).
"""

from __future__ import annotations

import math

import numpy as np

from arm_testbed.model.system import MJSystem


def design_feedforward(system: MJSystem, mode: int, r: float, rd: float, rdd: float) -> float:
    """u_ff (N·m) of 0-based ``mode`` for r (rad), ṙ (rad/s), r̈ (rad/s²)."""
    m = system.modes[mode]
    n = m.A.shape[0]
    xr = (r, rd) if n == 2 else (r,) + (0.0,) * (n - 1)
    xd = (rd, rdd) if n == 2 else (rd,) + (0.0,) * (n - 1)
    d1 = math.sin(r)
    bb = 0.0
    for a in range(n):
        bb += float(m.B[a, 0]) * float(m.B[a, 0])
    if bb == 0.0:
        return 0.0
    acc = 0.0
    for a in range(n):
        v = xd[a]
        for c in range(n):
            v -= float(m.A[a, c]) * xr[c]
        v -= float(m.E[a, 0]) * d1
        acc += float(m.B[a, 0]) / bb * v
    return acc


def reference_of(ref) -> tuple[float, float, float]:
    """(r, ṙ, r̈) of a plug-in's ``ref`` argument (None: regulation, zeros)."""
    if ref is None:
        return 0.0, 0.0, 0.0
    return float(ref[0]), float(ref[1]), float(ref[2])


def feedforward_model(system: MJSystem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per mode the design model's A_i (s, n, n), B_i⁺ = B_iᵀ/(B_iᵀB_i) (s, n) and E_i (s, n)
    of the tracking feedforward (sim/kernel.py ``tick_law``), in plain arithmetic."""
    A = np.ascontiguousarray(system.stacked("A"), dtype=np.float64)
    B = system.stacked("B")[:, :, 0]
    Bp = np.zeros_like(B, dtype=np.float64)
    for i in range(B.shape[0]):
        bb = 0.0
        for c in range(B.shape[1]):
            bb += float(B[i, c]) * float(B[i, c])
        for c in range(B.shape[1]):
            Bp[i, c] = float(B[i, c]) / bb if bb > 0.0 else 0.0
    E = np.ascontiguousarray(system.stacked("E")[:, :, 0], dtype=np.float64)
    return A, Bp, E
