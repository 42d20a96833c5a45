"""Per-mode discrete LQR state feedback for the arm, a baseline plug-in.

Each mode's design model ẋ = A_i x + B_i u (the mode table in models/, read by
:func:`arm_testbed.model.system.load_arm_table`; optionally with gravity linearised,
sin x1 ≈ x1, i.e. E_i added to A_i's first column) is discretised exactly at the control
period T (zero-order hold), Φ_i = e^{A_i T}, Γ_i = ∫_0^T e^{A_i τ} dτ B_i, and the gain minimises

    Σ_k x_kᵀ Q_d x_k + R_d u_k²,   Q_d = Q T,  R_d = R T

(the sampled form of ∫ xᵀQx + R u² dt, so Q, R keep their continuous-time meaning):

    P_i = Φᵀ P Φ − Φᵀ P Γ (R_d + Γᵀ P Γ)⁻¹ Γᵀ P Φ + Q_d,   K_i = (R_d + Γᵀ P_i Γ)⁻¹ Γᵀ P_i Φ,
    u = −K_σ x  with σ the believed mode,

returned as the command; the actuator saturates it at ρ (MuJoCo's ctrlrange), as for the other
baselines, so ``saturation_fraction`` counts the ticks beyond ρ.

The discrete algebraic Riccati equation is solved once, at construction, by the structure-
preserving doubling algorithm (Chu, Fan, Lin, Wang 2004; quadratic convergence) in
:mod:`arm_testbed.model.portable_linalg`'s fixed-order arithmetic, so the gains have the same
bits on every CPU (scipy's ``solve_discrete_are`` goes through LAPACK, whose kernels are chosen
by the CPU; the tests check against it). Parameters: controllers/lqr.toml; the tuning of Q, R
is measured in controllers/README.md.
"""

from __future__ import annotations

import numpy as np

from arm_testbed import paths
from arm_testbed.control.feedforward import design_feedforward, reference_of
from arm_testbed.model.discretize import zoh
from arm_testbed.model.portable_linalg import matmul, solve
from arm_testbed.model.system import MJSystem, load_arm_table

#: Doubling iterations allowed (each squares the closed loop's decay: 60 is far beyond need).
MAX_DOUBLINGS = 60


def load_model(model: str) -> MJSystem:
    """The arm's mode table named by a controller file (a path relative to the repository or
    absolute, e.g. ``models/single_link_arm.toml``)."""
    p = paths.resolve(model)
    if not p.is_file():
        raise ValueError(f"model file not found: {model}")
    return load_arm_table(p)


def design_model(system: MJSystem, mode: int, gravity: bool) -> tuple[np.ndarray, np.ndarray]:
    """(A_i, B_i) of one mode; with ``gravity`` E_i sin x1 ≈ E_i x1 joins A_i."""
    m = system.modes[mode]
    A = np.array(m.A, dtype=float)
    if gravity:
        A[:, 0] = A[:, 0] + np.asarray(m.E, dtype=float)[:, 0]
    return A, np.array(m.B, dtype=float)


def _t(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(a, dtype=float).T)


def dare(phi: np.ndarray, gam: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """P solving Φᵀ P Φ − Φᵀ P Γ (R + Γᵀ P Γ)⁻¹ Γᵀ P Φ + Q = P, by doubling (SDA):
    A₀ = Φ, G₀ = Γ R⁻¹ Γᵀ, H₀ = Q;  W = I + G H;
    A' = A W⁻¹ A,  G' = G + A W⁻¹ G Aᵀ,  H' = H + Aᵀ H W⁻¹ A;  H → P."""
    n = phi.shape[0]
    eye = np.eye(n)
    a = np.array(phi, dtype=float)
    g = matmul(gam, solve(r, _t(gam)))
    h = np.array(q, dtype=float)
    for _ in range(MAX_DOUBLINGS):
        w = eye + matmul(g, h)
        wa = solve(w, a)
        wg = solve(w, g)
        h_next = h + matmul(_t(a), matmul(h, wa))
        g = g + matmul(a, matmul(wg, _t(a)))
        a = matmul(a, wa)
        done = float(np.max(np.abs(h_next - h))) <= 1e-14 * float(np.max(np.abs(h_next)))
        h = 0.5 * (h_next + _t(h_next))
        if done:
            return h
    raise ValueError(f"the Riccati iteration did not converge in {MAX_DOUBLINGS} doublings "
                     "(is (A_i, B_i) stabilisable and Q ⪰ 0, R > 0?)")


def lqr_gain(phi: np.ndarray, gam: np.ndarray, q: np.ndarray, r: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """(K, P): the discrete LQR gain (u = −K x, 1 × n) and the Riccati solution."""
    p = dare(phi, gam, q, r)
    gp = matmul(_t(gam), p)
    k = solve(r + matmul(gp, gam), matmul(gp, phi))
    return k, p


class PerModeLQR:
    """u = −K_σ x (saturated by the actuator), one discrete LQR gain per mode,
    Q = diag(q_x1, q_x2). Units: q_x1 in 1/rad², q_x2 in s²/rad², R in 1/(N·m)², period in s,
    torques in N·m."""

    def __init__(self, q_x1: float, q_x2: float, r: float, model: str = "models/single_link_arm.toml",
                 linearize_gravity: bool = False, use_mode: bool = True, nominal_mode: int = 1,
                 period_s: float = 0.001) -> None:
        q = np.array([q_x1, q_x2], dtype=float)
        if not np.all(np.isfinite(q)) or np.any(q < 0) or q.sum() == 0:
            raise ValueError("q_x1, q_x2 must be non-negative weights, not both 0")
        if not (np.isfinite(r) and r > 0):
            raise ValueError("r must be positive")
        if not (np.isfinite(period_s) and period_s > 0):
            raise ValueError("period_s must be positive (s)")
        self.system = load_model(model)
        s = self.system.s
        if not 1 <= int(nominal_mode) <= s:
            raise ValueError(f"nominal_mode must be 1..{s} (1-based)")
        self.period_s = float(period_s)
        self.use_mode = bool(use_mode)
        self.nominal = int(nominal_mode) - 1
        T = self.period_s
        self.Q = np.diag(q) * T
        self.R = np.array([[float(r) * T]])
        self.Phi, self.Gam, self.K, self.P = [], [], [], []
        for i in range(s):
            A, B = design_model(self.system, i, bool(linearize_gravity))
            phi, gam = zoh(A, B, T)
            k, p = lqr_gain(phi, gam, self.Q, self.R)
            self.Phi.append(phi)
            self.Gam.append(gam)
            self.K.append(k)
            self.P.append(p)
        self._k = [(float(k[0, 0]), float(k[0, 1])) for k in self.K]
        self.u = 0.0

    def reset(self, x0, mode: int) -> None:
        self.u = 0.0

    def step(self, t: float, x, mode: int, ref=None) -> float:
        """u = −K_i (x − x_ref) (+ the design model's feedforward u_ff of the mode the gain
        is for, control/feedforward.py, where a reference ``ref`` = (r, ṙ, r̈) is non-zero)."""
        i = mode if self.use_mode else self.nominal
        k1, k2 = self._k[i]
        r, rd, rdd = reference_of(ref)
        self.u = -(k1 * (float(x[0]) - r) + k2 * (float(x[1]) - rd))
        if r or rd or rdd:
            self.u += design_feedforward(self.system, i, r, rd, rdd)
        return self.u

    def signals(self) -> dict[str, float]:
        """The command before the actuator (N·m)."""
        return {"u_lqr": self.u}
