"""A mode-independent H∞ state-feedback gain for every mode of the arm: the bounded-real-lemma LMI
with one Lyapunov matrix for all modes (Boyd et al. 1994, §7.5; Gahinet & Apkarian 1994).

Each mode i of the design model (models/, :func:`arm_testbed.control.lqr.design_model`),

    ẋ = A_i x + B_i u + B_w,i w,   B_w,i = [B_i  E_i],   w = (d, d1),
    z = (C_q x, √r u),   C_q = diag(√q_x1, √q_x2),

with d the matched disturbance (d0 + f, through B_i) and d1 = sin x1 taken as an exogenous input
through E_i. With u = −K x, X = P⁻¹ ≻ 0 and Y = K X, the LMIs (one per mode, the same X, Y)

    [[He(A_i X − B_i Y), B_w,i, X C_qᵀ, −√r Yᵀ],
     [·,                 −γ I,   0,      0    ],
     [·,                 ·,      −γ I,   0    ],
     [·,                 ·,      ·,      −γ   ]]  ≺ 0

give V = xᵀPx with V̇ + zᵀz/γ − γ wᵀw < 0 in every mode, so ‖z‖₂ < γ‖w‖₂ along **any** mode path
(arbitrary switching, hence Markov jumps of any rates, known or not), with one gain K = Y X⁻¹ that
needs no mode estimate. γ is minimised (Clarabel through cvxpy) subject to ‖K‖₂ ≤ κ: without a
bound the problem is singular — d enters where u does, so γ falls towards √(r (1 + (m_i g L)²))
only as K → ∞ — and κ is the knob that trades attenuation against gain. Scaling C_q and √r
together scales γ and leaves K unchanged, so r = 1 and q, κ are what is tuned.

The gains are data: ``python -m arm_testbed.synthesis.hinf_design --out controllers/hinf.toml``
writes them with the design inputs; tests/test_baselines.py regenerates and compares.
(python-control's ``hinfsyn`` — slycot installs here from a binary wheel — solves the H∞ problem
for one LTI plant with a dynamic output-feedback controller; it cannot impose one static gain on
three plants, which is what a mode-independent design is.)
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import cvxpy as cp
import numpy as np

from arm_testbed.control.lqr import design_model, load_model
from arm_testbed.synthesis.lmi_solve import solve

#: Strictness margin of the LMIs (≺ −ε I) and X ≻ ε I.
EPS = 1e-7


@dataclass(frozen=True)
class HinfDesign:
    K: np.ndarray  # (2,), u = −K x (N·m/rad, N·m·s/rad)
    gamma: float  # the L2 gain bound from w to z, common to every mode
    X: np.ndarray  # (2, 2), P⁻¹ of the common Lyapunov function
    status: str


def brl_matrix(A: np.ndarray, B: np.ndarray, Bw: np.ndarray, cq: np.ndarray, sr: float, X, Y,
               gamma):
    """The bounded-real-lemma matrix of one mode (numpy arrays or cvxpy expressions)."""
    n, m = A.shape[0], Bw.shape[1]
    is_var = isinstance(X, cp.Expression)
    stack = cp.bmat if is_var else np.block
    g = gamma if is_var else float(gamma)
    eye = np.eye
    ax = A @ X - B @ Y
    return stack([
        [ax + ax.T, Bw, X @ cq.T, -sr * Y.T],
        [Bw.T, -g * eye(m), np.zeros((m, n)), np.zeros((m, 1))],
        [cq @ X, np.zeros((n, m)), -g * eye(n), np.zeros((n, 1))],
        [-sr * Y, np.zeros((1, m)), np.zeros((1, n)), -g * eye(1)],
    ])


def mode_data(model: str, linearize_gravity: bool = False) -> list[tuple[np.ndarray, ...]]:
    """(A_i, B_i, B_w,i) of every mode."""
    system = load_model(model)
    out = []
    for i in range(system.s):
        A, B = design_model(system, i, linearize_gravity)
        out.append((A, B, np.hstack([B, np.asarray(system.modes[i].E, dtype=float)])))
    return out


def design(q_x1: float, q_x2: float, r: float = 1.0, max_gain: float = 100.0,
           model: str = "models/single_link_arm.toml", linearize_gravity: bool = False,
           solver: str = "clarabel") -> HinfDesign:
    """Minimise γ over (X, Y) subject to every mode's LMI and ‖K‖₂ ≤ κ (``max_gain``, through
    X ⪰ βI, [[κ²β, Y], [Yᵀ, X]] ⪰ 0, so K Kᵀ = Y X⁻² Yᵀ ⪯ Y X⁻¹ Yᵀ / β ⪯ κ²); K = Y X⁻¹."""
    cq = np.diag([np.sqrt(q_x1), np.sqrt(q_x2)])
    sr = float(np.sqrt(r))
    X = cp.Variable((2, 2), symmetric=True)
    Y = cp.Variable((1, 2))
    gamma = cp.Variable()
    beta = cp.Variable(nonneg=True)
    bound = cp.bmat([[max_gain**2 * beta * np.eye(1), Y], [Y.T, X]])
    cons = [X >> EPS * np.eye(2), X - beta * np.eye(2) >> 0, 0.5 * (bound + bound.T) >> 0]
    for A, B, Bw in mode_data(model, linearize_gravity):
        M = brl_matrix(A, B, Bw, cq, sr, X, Y, gamma)
        cons.append(0.5 * (M + M.T) << -EPS * np.eye(M.shape[0]))
    prob = cp.Problem(cp.Minimize(gamma), cons)
    res = solve(prob, solver)
    if res.status not in ("optimal", "optimal_inaccurate"):
        raise ValueError(f"H∞ state-feedback LMI not solved: {res.status} {res.detail}".strip())
    Xv = np.asarray(X.value, dtype=float)
    K = np.linalg.solve(Xv, np.asarray(Y.value, dtype=float).T)[:, 0]  # Y = K X, X symmetric
    return HinfDesign(K, float(gamma.value), Xv, res.status)


def recheck(K, gamma: float, X: np.ndarray, q_x1: float, q_x2: float, r: float, model: str,
            linearize_gravity: bool = False) -> float:
    """The largest eigenvalue of any mode's BRL matrix at (K, γ, X) in numpy (< 0: certified)."""
    cq = np.diag([np.sqrt(q_x1), np.sqrt(q_x2)])
    Y = np.asarray(K, dtype=float).reshape(1, 2) @ X
    worst = -np.inf
    for A, B, Bw in mode_data(model, linearize_gravity):
        M = brl_matrix(A, B, Bw, cq, float(np.sqrt(r)), X, Y, gamma)
        worst = max(worst, float(np.max(np.linalg.eigvalsh(0.5 * (M + M.T)))))
    return worst


TEMPLATE = """\
# Mode-independent H∞ state feedback u = −K x, one gain for every mode of Example 2's arm: the
# bounded-real-lemma LMI with a common Lyapunov matrix for all modes' (A_i, B_i, [B_i E_i]) from
# {model}, γ minimised (Clarabel). A baseline plug-in:
# `arm-testbed run --controller controllers/hinf.toml`. The gains are data; regenerate with
#     uv run python -m arm_testbed.synthesis.hinf_design --q-x1 {q_x1:g} --q-x2 {q_x2:g} \\
#         --max-gain {max_gain:g} --out controllers/hinf.toml
# (tests/test_baselines.py regenerates and compares). Weights tuned by measurement
# (controllers/README.md, `uv run python -m arm_testbed.experiments.baseline_tuning --round hinf`).
[plugin]
class = "arm_testbed.control.hinf:HinfStateFeedback"
description = "mode-independent H∞ state feedback u = −K x (common-P bounded-real LMI)"

[params]
K = [{k0!r}, {k1!r}]   # u = −K x (N·m/rad, N·m·s/rad), from the design below
period_s = 0.001                # T_c (s)
# the design the gains came from (a record: the plug-in uses K only)
gamma = {gamma!r}      # the certified L2 gain from w = (d, sin x1) to z
q_x1 = {q_x1!r}                  # z = (√q_x1 x1, √q_x2 x2, √r u) (tuned)
q_x2 = {q_x2!r}
r = {r!r}
max_gain = {max_gain!r}               # κ: ‖K‖₂ ≤ κ (tuned)
model = "{model}"
linearize_gravity = {lin}
"""


def toml_text(d: HinfDesign, q_x1: float, q_x2: float, r: float, max_gain: float, model: str,
              linearize_gravity: bool) -> str:
    """The plug-in TOML holding the design."""
    return TEMPLATE.format(model=model, q_x1=float(q_x1), q_x2=float(q_x2), r=float(r),
                           max_gain=float(max_gain),
                           k0=float(d.K[0]), k1=float(d.K[1]), gamma=float(d.gamma),
                           lin=str(bool(linearize_gravity)).lower())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--q-x1", type=float, default=1.0)
    p.add_argument("--q-x2", type=float, default=1.0)
    p.add_argument("--r", type=float, default=1.0)
    p.add_argument("--max-gain", type=float, default=100.0, help="κ: ‖K‖₂ ≤ κ")
    p.add_argument("--model", default="models/single_link_arm.toml")
    p.add_argument("--linearize-gravity", action="store_true")
    p.add_argument("--out", type=Path, default=None, help="write the plug-in TOML here")
    a = p.parse_args(argv)
    d = design(a.q_x1, a.q_x2, a.r, a.max_gain, a.model, a.linearize_gravity)
    text = toml_text(d, a.q_x1, a.q_x2, a.r, a.max_gain, a.model, a.linearize_gravity)
    if a.out is None:
        sys.stdout.write(text)
    else:
        a.out.write_text(text, encoding="utf-8")
        print(f"K = {d.K.tolist()}, γ = {d.gamma:.6g} → {a.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
