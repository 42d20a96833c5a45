"""What the compensation −d̂0 − θ̂ᵀξ can take of the actuator's ±ρ (N·m), from what the design knows.

The composite command is u = K_i x − d̂0 − θ̂ᵀξ(x). With e_ω = ω − ω̂ the observer error,
d̂0 = V_i ω̂ = d0 − V_i e_ω, so

    u = [K_i  V_i] z − (d0 + θ̂ᵀξ),   z = (x, e_ω).

The invariant-set conditions (:mod:`arm_testbed.synthesis.invariant_set`) keep e_ω in the
state, so the part of the command that is *not* a function of z is the offset
c = d0 + θ̂ᵀξ, and its bound is the compensation's share of ρ:

- **d0 = V_i ω** (the exosystem). When W_i + W_iᵀ ⪯ 0 in every mode (e.g. the skew W of
  both examples), ‖ω(t)‖ is non-increasing without input and
  ‖ω(t)‖ ≤ ‖ω(0)‖ + max_i ‖G_i‖ ∫₀^∞ |d2| dt, so |d0| ≤ max_i ‖V_i‖ · that. ∫|d2| is finite
  for ``zero`` (0), ``decaying_sine`` (≤ A/k) and ``pulse`` (A·(t_off − t_on)); for a
  persistent d2 into a marginally stable exosystem there is no bound (None), unless every
  G_i = 0.
- **θ̂ᵀξ** (the network): |θ̂ᵀξ| ≤ ‖θ̂‖ ξ̄ with ξ̄ = sup_x ‖ξ(x)‖ (:func:`xi_norm_bound`).
  With the projection (‖θ̂‖ ≤ θ̄), ‖θ̂‖ ≤ θ̄. With the σ-law θ̂' = Q⁻¹(ξ s − μ θ̂),
  s = xᵀP1iB_i, d/dt (θ̂ᵀQθ̂)/2 = θ̂ᵀξ s − μ‖θ̂‖² < 0 whenever ‖θ̂‖ > ξ̄ s̄ / μ, so from
  θ̂(0) = 0, ‖θ̂(t)‖ ≤ √cond(Q) · ξ̄ s̄ / μ while |s| ≤ s̄, i.e. while x stays in the set
  (s̄ = sup over the set of |xᵀP1iB_i|; the set analysis checks it on its own result).
  The leakage-free law without projection has no bound (None).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from arm_testbed.model.disturbance import Signal
from arm_testbed.model.system import MJSystem

#: Grid step of :func:`xi_norm_bound`, in units of the RBF width σ.
XI_GRID_STEP = 0.01


def d2_integral(d2: Signal) -> float | None:
    """∫₀^∞ |d2(t)| dt (bound), or None when it is infinite (a persistent signal)."""
    if d2.kind == "zero" or d2.amplitude == 0.0:
        return 0.0
    if d2.kind == "decaying_sine":
        return abs(d2.amplitude) / d2.decay_per_s if d2.decay_per_s > 0 else None
    if d2.kind == "pulse":
        return abs(d2.amplitude) * (d2.t_off_s - d2.t_on_s)
    return None


def d0_bound(system: MJSystem, d2: Signal) -> float | None:
    """sup_t |d0(t)| = sup |V_i ω(t)| in N·m (module docstring), or None without a bound."""
    for m in system.modes:
        if np.linalg.eigvalsh(m.W + m.W.T).max() > 1e-12:
            return None  # ‖ω‖ may grow: no bound from the amplitude alone
    g = max(float(np.linalg.norm(m.G, 2)) for m in system.modes)
    integral = 0.0 if g == 0.0 else d2_integral(d2)
    if integral is None:
        return None
    v = max(float(np.linalg.norm(m.V, 2)) for m in system.modes)
    return v * (float(np.linalg.norm(system.omega0)) + g * integral)


def xi_norm_bound(centres: np.ndarray, width: float, normalize: bool) -> float:
    """ξ̄ ≥ sup_x ‖ξ(x)‖ (dimensionless). Normalised: Σξ_j = 1, ξ_j ≥ 0 ⇒ ‖ξ‖ ≤ 1. Otherwise
    g(x) = ‖ξ(x)‖² = Σ_j exp(−‖x − ζ_j‖²/σ²) takes its maximum in the centres' bounding box
    (projecting x onto the box shortens every distance to a centre); it is sampled there on a
    grid of step h = 0.01σ and raised by the Lipschitz bound ‖∇g‖ ≤ N √(2/e)/σ times the
    largest distance to a grid point, h√n/2. Exact for n ≤ 3 within that margin; for larger n
    the crude N (all centres at once) is returned."""
    if normalize:
        return 1.0
    c = np.asarray(centres, dtype=float)
    N, n = c.shape
    if n > 3:
        return math.sqrt(N)
    h = XI_GRID_STEP * width
    axes = [np.arange(lo, hi + h, h) for lo, hi in zip(c.min(0), c.max(0), strict=True)]
    best = 0.0
    for x0 in axes[0]:  # one slice at a time: bounded memory
        rest = np.array(list(itertools.product(*axes[1:]))) if n > 1 else np.zeros((1, 0))
        pts = np.hstack([np.full((len(rest), 1), x0), rest])
        d2 = ((pts[:, None, :] - c[None, :, :]) ** 2).sum(-1)
        best = max(best, float(np.exp(-d2 / width**2).sum(1).max()))
    lip = N * math.sqrt(2.0 / math.e) / width
    return math.sqrt(min(float(N), best + lip * h * math.sqrt(n) / 2.0))


@dataclass(frozen=True)
class NetworkLaw:
    """What the network bound needs of a controller: its law and layout."""

    uses_network: bool
    mu: float  # σ-leakage (0: none)
    Q_cond: float  # cond(Q) (1 for a scalar Q)
    projection_bound: float | None  # θ̄
    xi_bar: float  # sup ‖ξ‖


def network_bound(law: NetworkLaw, s_bar: float) -> float | None:
    """sup |θ̂ᵀξ| in N·m while |xᵀP1iB_i| ≤ s_bar (module docstring); None without a bound."""
    if not law.uses_network:
        return 0.0
    best: float | None = None
    if law.projection_bound is not None:
        best = law.projection_bound * law.xi_bar
    if law.mu > 0:
        sig = math.sqrt(law.Q_cond) * law.xi_bar**2 * s_bar / law.mu
        best = sig if best is None else min(best, sig)
    return best


def law_of(params) -> NetworkLaw:
    """:class:`NetworkLaw` of loaded controller parameters (arm_testbed.control.params)."""
    w = np.linalg.eigvalsh(0.5 * (params.Q + params.Q.T))
    return NetworkLaw(uses_network=params.uses_network, mu=float(params.mu),
                      Q_cond=float(w.max() / w.min()), projection_bound=params.projection_bound,
                      xi_bar=xi_norm_bound(params.rbf.centres, params.rbf.width,
                                           params.rbf.normalize))
