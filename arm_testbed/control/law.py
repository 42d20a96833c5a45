"""The composite controller as a fixed-rate discrete system (Drake's shape x_{k+1} = f(k, x_k, u_k)).

At t_k = k·T_c the controller samples the plant state x_k and the mode r_k, outputs

    ω̂_k = v_k − L x_k,  d̂0_k = V_i ω̂_k                                     (10)
    u_k = −d̂0_k − θ̂_kᵀ ξ(x_k) + K_i x_k                                    (11)

which the plant holds (zero-order hold) until t_{k+1}, and advances its state over one period
with the sampled x_k and held u_k ("exact for the held inputs"):

    v̇ = (W_i + L B_i V_i) ω̂ + L (A_i x + B_i u_o + B_i θ̂ᵀξ)               (10)
      → v_{k+1} = Φ_i v_k + Γ_i [(L A_i − F_i L) x_k + L B_i (u_o + θ̂ᵀξ)],  F_i = W_i + L B_i V_i
    θ̂̇ = Q⁻¹ (ξ xᵀ P1i B_i − μ θ̂)   (Theorem 2; μ = 0: Theorem 4; correct sign, READING §2)
      → θ̂_{k+1} = Φθ θ̂_k + Γθ ξ_k (x_kᵀ P1i B_i)

with Φ, Γ from the matrix exponential (exact, since the inputs are constant over a period).
u_o is u_k ("command", the paper's) or sat(u_k) ("applied"). Every array has a leading
episode axis E, so one implementation serves a single run (E = 1) and batched Monte Carlo.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from arm_testbed.control.params import ControllerParams
from arm_testbed.control.rbf import basis
from arm_testbed.discretize import zoh
from arm_testbed.system import MJSystem


@dataclass
class ControllerState:
    """Explicit controller state, shape (E, ·) per field; saved/restored with copy()."""

    k: int  # tick index
    v: np.ndarray  # (E, r) observer internal state
    theta: np.ndarray  # (E, N) network weights θ̂
    u: np.ndarray  # (E,) last command (held)

    def copy(self) -> ControllerState:
        return ControllerState(self.k, self.v.copy(), self.theta.copy(), self.u.copy())

    def as_dict(self) -> dict[str, np.ndarray | int]:
        return {"k": self.k, "v": self.v.copy(), "theta": self.theta.copy(), "u": self.u.copy()}


@dataclass
class TickOutput:
    """What the controller computed at t_k (all (E,) or (E, ·))."""

    u: np.ndarray  # commanded u_k (N·m), before saturation
    omega_hat: np.ndarray  # (E, r)
    d0_hat: np.ndarray  # (E,)
    nn: np.ndarray  # (E,) θ̂_kᵀ ξ(x_k)
    theta_norm: np.ndarray  # (E,) ‖θ̂_k‖


class CompositeController:
    """Precomputed per-mode matrices for one parameter set; ``update`` is the discrete system."""

    def __init__(self, params: ControllerParams, system: MJSystem) -> None:
        self.params = params
        self.rho = system.torque_limit
        T = params.period_s
        self.period_s = T
        s, r = system.s, system.r
        A, B, V, W = (system.stacked(k) for k in ("A", "B", "V", "W"))
        L = params.L
        self.K = params.K  # (s, n)
        self.L = L  # (r, n)
        self.V = V[:, 0, :]  # (s, r)
        self.phi_v = np.empty((s, r, r))
        self.hx = np.empty((s, r, system.n))
        self.hu = np.empty((s, r))
        for i in range(s):
            F = W[i] + L @ B[i] @ V[i]  # observer error dynamics W_i + L B_i V_i
            forcing = np.hstack([L @ A[i] - F @ L, L @ B[i]])  # multiplies [x; u_o + nn]
            phi, gam = zoh(F, forcing, T)
            self.phi_v[i] = phi
            self.hx[i] = gam[:, : system.n]
            self.hu[i] = gam[:, system.n]
        self.pb = np.einsum("sij,sj->si", params.P1, B[:, :, 0])  # P1i B_i, (s, n)
        Qinv = np.linalg.inv(params.Q)
        sign = -1.0 if params.paper_sign else 1.0  # paper prints −; correct is + (READING §2)
        self.phi_th, self.gam_th = zoh(-params.mu * Qinv, sign * Qinv, T)
        # a diagonal Q (the usual Q = q I) keeps the adaptation elementwise: cheaper, and the
        # same bits for an episode whatever the batch it runs in (no BLAS reduction order)
        self.diag_q = bool(np.all(params.Q == np.diag(np.diag(params.Q))))
        if self.diag_q:
            self.phi_th_d, self.gam_th_d = np.diag(self.phi_th).copy(), np.diag(self.gam_th).copy()
        self.rbf = params.rbf
        self.use_obs = params.uses_observer
        self.use_nn = params.uses_network
        self.applied_input = params.observer_input == "applied"
        self.proj = params.projection_bound

    def initial_state(self, x0: np.ndarray) -> ControllerState:
        """v_0 = L x_0 (so ω̂_0 = 0), θ̂_0 = 0, u = 0; x0 is (E, n)."""
        E = x0.shape[0]
        v = (x0[:, None, :] * self.L).sum(axis=2) if self.use_obs else np.zeros((E, self.L.shape[0]))
        return ControllerState(0, v, np.zeros((E, self.rbf.size)), np.zeros(E))

    def update(
        self, state: ControllerState, x: np.ndarray, mode: np.ndarray
    ) -> tuple[ControllerState, TickOutput]:
        """One tick: outputs at t_k from (state_k, x_k, r_k) and state_{k+1}.

        Written with few, whole-array numpy operations (per-tick Python overhead dominates
        for a single episode); every product is batched over the leading episode axis.
        """
        E = x.shape[0]
        v, theta = state.v, state.theta
        if self.use_nn:
            xi = basis(self.rbf, x)
            nn = (theta * xi).sum(axis=1)
        else:
            nn = np.zeros(E)
        if self.use_obs:
            omega_hat = v - (x[:, None, :] * self.L).sum(axis=2)  # ω̂ = v − L x  (10)
            d0_hat = (self.V[mode] * omega_hat).sum(axis=1)
        else:
            omega_hat = np.zeros_like(v)
            d0_hat = np.zeros(E)
        u = (self.K[mode] * x).sum(axis=1) - d0_hat - nn  # (11)
        if self.use_obs:
            u_o = np.clip(u, -self.rho, self.rho) if self.applied_input else u
            v_next = (
                np.matmul(self.phi_v[mode], v[:, :, None])[:, :, 0]
                + np.matmul(self.hx[mode], x[:, :, None])[:, :, 0]
                + self.hu[mode] * (u_o + nn)[:, None]
            )
        else:
            v_next = v
        if self.use_nn:
            s_k = (x * self.pb[mode]).sum(axis=1)  # x_kᵀ P1i B_i
            if self.diag_q:
                theta_next = theta * self.phi_th_d + (xi * s_k[:, None]) * self.gam_th_d
            else:
                theta_next = theta @ self.phi_th.T + (xi * s_k[:, None]) @ self.gam_th.T
            if self.proj is not None:  # projection onto ‖θ̂‖ ≤ θ̄ (beyond the paper)
                norm = np.sqrt((theta_next * theta_next).sum(axis=1, keepdims=True))
                theta_next *= np.minimum(1.0, self.proj / np.maximum(norm, 1e-300))
        else:
            theta_next = theta
        out = TickOutput(u=u, omega_hat=omega_hat, d0_hat=d0_hat, nn=nn,
                         theta_norm=np.sqrt((theta * theta).sum(axis=1)))
        return ControllerState(state.k + 1, v_next, theta_next, u), out
