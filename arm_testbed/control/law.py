"""The composite controller as a fixed-rate discrete system (Drake's shape x_{k+1} = f(k, x_k, u_k)).

At t_k = k·T_c the controller samples the plant state x_k and the mode r_k, outputs

    ω̂_k = v_k − L x_k,  d̂0_k = V_i ω̂_k                                     (10)
    u_k = −d̂0_k − θ̂_kᵀ ξ(x_k) + K_i x_k                                    (11)

which the plant holds (zero-order hold) until t_{k+1}, and advances its state over one period
with the sampled x_k and held u_k ("exact for the held inputs"):

    v̇ = (W_i + L B_i V_i) ω̂ + L (A_i x + B_i u_o + B_i θ̂ᵀξ)               (10)
      → v_{k+1} = Φ_i v_k + Γ_i [(L A_i − F_i L) x_k + L B_i (u_o + θ̂ᵀξ)],  F_i = W_i + L B_i V_i
    θ̂̇ = Q⁻¹ (ξ xᵀ P1i B_i − μ θ̂)   (Theorem 2; μ = 0: Theorem 4; correct sign, docs/paper.md §2)
      → θ̂_{k+1} = Φθ θ̂_k + Γθ ξ_k (x_kᵀ P1i B_i)

with Φ, Γ from the matrix exponential (exact, since the inputs are constant over a period).
u_o is u_k ("command", the paper's) or sat(u_k) ("applied"). Every array has a leading
episode axis E, so one implementation serves a single run (E = 1) and batched Monte Carlo.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from arm_testbed.control.kernel import composite_tick
from arm_testbed.control.params import ControllerParams
from arm_testbed.model.discretize import zoh
from arm_testbed.model.portable_linalg import inv, matmul
from arm_testbed.model.system import MJSystem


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
            F = W[i] + matmul(matmul(L, B[i]), V[i])  # observer error dynamics W_i + L B_i V_i
            forcing = np.hstack([matmul(L, A[i]) - matmul(F, L), matmul(L, B[i])])  # [x; u_o + nn]
            phi, gam = zoh(F, forcing, T)
            self.phi_v[i] = phi
            self.hx[i] = gam[:, : system.n]
            self.hu[i] = gam[:, system.n]
        self.pb = np.stack([matmul(params.P1[i], B[i, :, 0]) for i in range(s)])  # P1i B_i, (s, n)
        Qinv = inv(params.Q)
        sign = -1.0 if params.paper_sign else 1.0  # paper prints −; correct is + (docs/paper.md §2)
        self.phi_th, self.gam_th = zoh(-params.mu * Qinv, sign * Qinv, T)
        self.diag_q = bool(np.all(params.Q == np.diag(np.diag(params.Q))))  # elementwise law
        self.rbf = params.rbf
        self._neg_inv_2s2 = -0.5 / self.rbf.width**2
        self._xi = np.zeros(self.rbf.size)  # composite_tick's scratch for ξ(x)
        for name in ("K", "L", "V", "phi_v", "hx", "hu", "pb", "phi_th", "gam_th"):
            setattr(self, name, np.ascontiguousarray(getattr(self, name), dtype=np.float64))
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
        """One tick: outputs at t_k from (state_k, x_k, r_k) and state_{k+1} (the compiled
        loop of :mod:`arm_testbed.control.kernel`, episode by episode)."""
        E = x.shape[0]
        r, N = state.v.shape[1], state.theta.shape[1]
        u, d0_hat, nn, tn = np.empty(E), np.empty(E), np.empty(E), np.empty(E)
        omega_hat, v_next, theta_next = np.empty((E, r)), np.empty((E, r)), np.empty((E, N))
        composite_tick(
            np.ascontiguousarray(x, dtype=np.float64), np.asarray(mode, dtype=np.int64),
            state.v, state.theta, self.K, self.L, self.V, self.phi_v, self.hx, self.hu, self.pb,
            self.rbf.centres, self._neg_inv_2s2, self.rbf.normalize, self.phi_th, self.gam_th,
            self.diag_q, self.use_obs, self.use_nn, self.applied_input, self.rho,
            self.proj if self.proj is not None else 0.0,
            u, omega_hat, d0_hat, nn, tn, v_next, theta_next,
            (self._xi, np.zeros((0, x.shape[1])), np.zeros(0)),
        )
        out = TickOutput(u=u, omega_hat=omega_hat, d0_hat=d0_hat, nn=nn, theta_norm=tn)
        return ControllerState(state.k + 1, v_next, theta_next, u), out

    # -- the controller protocol (arm_testbed.control.protocol), one episode (E = 1) ------------
    # The episode runs the built-in law on its compiled path; these let the same law run
    # through the Python path of a plug-in (tests compare the two bit for bit).
    def reset(self, x0: np.ndarray, mode: int) -> None:
        self._state = self.initial_state(np.asarray(x0, dtype=np.float64)[None, :])
        self._mode = np.zeros(1, dtype=np.int64)
        self._out: TickOutput | None = None

    def step(self, t: float, x: np.ndarray, mode: int) -> float:
        """u_k (N·m) at t_k from the measured x_k and the believed 0-based mode (eqs. 10, 11)."""
        self._mode[0] = mode
        self._state, self._out = self.update(self._state, np.asarray(x, dtype=np.float64)[None, :],
                                             self._mode)
        return float(self._out.u[0])

    def signals(self) -> dict[str, float]:
        """d̂0 (N·m), θ̂ᵀξ(x_k) (N·m) and ‖θ̂‖ of the last tick."""
        o = self._out
        if o is None:
            return {"d0_hat": 0.0, "nn": 0.0, "theta_norm": 0.0}
        return {"d0_hat": float(o.d0_hat[0]), "nn": float(o.nn[0]),
                "theta_norm": float(o.theta_norm[0])}
