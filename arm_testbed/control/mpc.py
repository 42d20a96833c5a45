"""Linear model-predictive control of the arm with input and joint-angle constraints (OSQP),
a baseline plug-in.

Every MPC period T (``period_s``; the episode holds the command in between, so T may be a
multiple of the physics step) the believed mode i's design model — (A_i, B_i) from the mode
table in models/, optionally with gravity linearised (as :mod:`arm_testbed.control.lqr`),
discretised exactly at T, Φ_i, Γ_i — predicts N steps ahead and the quadratic program

    min  Σ_{k<N} x_kᵀ Q_d x_k + R_d u_k²  +  x_Nᵀ P_i x_N
    s.t. x_0 = x,  x_{k+1} = Φ_i x_k + Γ_i u_k,  |u_k| ≤ ρ,  x1_min ≤ x_{1,k} ≤ x1_max (k = 1..N)

is solved by OSQP (Stellato et al. 2020, ADMM); u_0 is the command. Q_d = Q T, R_d = R T (the
sampled ∫ xᵀQx + R u² dt, as for LQR), and the terminal weight P_i is the discrete Riccati
solution of mode i at T (lqr.lqr_gain), so without active constraints the first move is the
LQR command. The QP is built once per mode in OSQP's sparse form (variables x_0..x_N, u_0..u_{N-1});
each solve updates only the first two equality bounds (x_0 = x) and is warm-started from the mode's
previous solution.

Determinism: fixed OSQP settings, ``adaptive_rho_interval`` among them (set to 0, OSQP would pick
the interval from a measured setup time, tying the result to the machine's speed), no time
limit; each episode's ``reset`` builds the solvers afresh, so an episode does not depend on the
one before. OSQP does its own linear algebra (QDLDL, no BLAS), so the iterates have one order of
operations per build of the library.

A solve that OSQP does not report as solved (primal infeasible — the angle bounds cannot be kept
from x with |u| ≤ ρ — or the iteration limit) falls back to the saturated LQR command
sat_ρ(−K_i x) and is counted (signal ``mpc_fallbacks``).

Joint limits: the angle bounds are the scenario's ``[limits] joint_range_rad`` when it poses one
(the episode assigns the scenario's limits to the ``limits`` attribute before ``reset``,
control/protocol.py), else ``x1_min``/``x1_max`` of the parameters. A velocity limit
(``max_velocity_rad_s``) is not a constraint of the QP: the scenario measures it.
Units: angles in rad, rates in rad/s,
torques in N·m, periods in s; q_x1 in 1/rad², q_x2 in s²/rad², r in 1/(N·m)².
Parameters: controllers/mpc.toml; tuning measured in controllers/README.md.
"""

from __future__ import annotations

import math
import time

import numpy as np

from arm_testbed.control.feedforward import design_feedforward, reference_of
from arm_testbed.control.lqr import design_model, load_model, lqr_gain
from arm_testbed.model.discretize import zoh

#: OSQP settings, fixed (the defaults where not named), so a run is reproducible.
OSQP_SETTINGS = {"verbose": False, "warm_starting": True, "polishing": False,
                 "adaptive_rho": True, "adaptive_rho_interval": 50, "check_termination": 25,
                 "scaling": 10}


def qp_matrices(phi: np.ndarray, gam: np.ndarray, q: np.ndarray, r: float, p: np.ndarray,
                horizon: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(P's upper triangle, A, row index of each x1 bound) of the MPC QP ½zᵀPz s.t. l ≤ A z ≤ u
    (dense here; OSQP gets them sparse), with
    z = (x_0..x_N, u_0..u_{N-1}) (n = 2 states, one input). Rows: 2(N+1) dynamics equalities
    (the first two are x_0 = x), N input bounds, N angle bounds on x_{1,1}..x_{1,N}."""
    n, N = 2, int(horizon)
    nx = n * (N + 1)
    nz = nx + N
    hess = np.zeros((nz, nz))
    for k in range(N):
        hess[n * k:n * k + n, n * k:n * k + n] = q
        hess[nx + k, nx + k] = r
    hess[n * N:nx, n * N:nx] = p
    a = np.zeros((nx + 2 * N, nz))
    for k in range(N + 1):
        a[n * k:n * k + n, n * k:n * k + n] = -np.eye(n)
        if k:
            a[n * k:n * k + n, n * (k - 1):n * k] = phi
            a[n * k:n * k + n, nx + k - 1] = gam[:, 0]
    for k in range(N):
        a[nx + k, nx + k] = 1.0
        a[nx + N + k, n * (k + 1)] = 1.0
    hess = 0.5 * (hess + hess.T)
    return np.triu(hess), a, np.arange(nx + N, nx + 2 * N)


class LinearMPC:
    """Constrained linear MPC on the believed mode's design model, solved by OSQP."""

    def __init__(self, q_x1: float, q_x2: float, r: float, horizon: int = 20,
                 x1_min: float = -1.2, x1_max: float = 1.2, torque_limit_Nm: float | None = None,
                 model: str = "models/single_link_arm.toml", linearize_gravity: bool = False,
                 use_mode: bool = True, nominal_mode: int = 1, period_s: float = 0.01,
                 eps_abs: float = 1e-5, eps_rel: float = 1e-5, max_iter: int = 4000) -> None:
        q = np.array([q_x1, q_x2], dtype=float)
        if not np.all(np.isfinite(q)) or np.any(q < 0) or q.sum() == 0:
            raise ValueError("q_x1, q_x2 must be non-negative weights, not both 0")
        if not (math.isfinite(r) and r > 0):
            raise ValueError("r must be positive")
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
            raise ValueError("horizon must be a positive integer (steps)")
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError("period_s must be positive (s)")
        if not x1_min < x1_max:
            raise ValueError("x1_min must be below x1_max (rad)")
        for name, v in (("eps_abs", eps_abs), ("eps_rel", eps_rel)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive")
        if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 1:
            raise ValueError("max_iter must be a positive integer")
        self.system = load_model(model)
        s = self.system.s
        if not 1 <= int(nominal_mode) <= s:
            raise ValueError(f"nominal_mode must be 1..{s} (1-based)")
        self.limit = float(torque_limit_Nm) if torque_limit_Nm else float(self.system.torque_limit)
        if not (math.isfinite(self.limit) and self.limit > 0):
            raise ValueError("torque_limit_Nm must be positive (N·m)")
        self.period_s, self.horizon = float(period_s), int(horizon)
        self.x1_bounds = (float(x1_min), float(x1_max))
        self._own_bounds = self.x1_bounds  # used where the scenario poses no joint range
        #: The scenario's :class:`arm_testbed.model.limits.Limits`, assigned by the episode
        #: before ``reset``; its ``joint_range_rad`` replaces (x1_min, x1_max).
        self.limits = None
        self.use_mode, self.nominal = bool(use_mode), int(nominal_mode) - 1
        self.settings = {**OSQP_SETTINGS, "eps_abs": float(eps_abs), "eps_rel": float(eps_rel),
                         "max_iter": int(max_iter)}
        T = self.period_s
        qd, rd = np.diag(q) * T, float(r) * T
        self.K, self.P, self._qp = [], [], []
        for i in range(s):
            A, B = design_model(self.system, i, bool(linearize_gravity))
            phi, gam = zoh(A, B, T)
            k, p = lqr_gain(phi, gam, qd, np.array([[rd]]))
            self.K.append((float(k[0, 0]), float(k[0, 1])))
            self.P.append(p)
            self._qp.append(qp_matrices(phi, gam, qd, rd, p, self.horizon))
        N, nx = self.horizon, 2 * (self.horizon + 1)
        self._l = np.concatenate([np.zeros(nx), np.full(N, -self.limit),
                                  np.full(N, self.x1_bounds[0])])
        self._u = np.concatenate([np.zeros(nx), np.full(N, self.limit),
                                  np.full(N, self.x1_bounds[1])])
        self._solvers: list = []
        self.solve_times_s: list[float] = []  # wall time per solve (not logged: not reproducible)
        self.u, self.fallbacks, self.iterations = 0.0, 0, 0
        self._shifted = False  # the bounds hold a reference's shift (control/mpc.py step)

    def _setup(self) -> None:
        import osqp  # here, not at import: loading a spec (the parent of a sweep) needs no solver
        import scipy.sparse as sp

        self._osqp_solved = osqp.SolverStatus.OSQP_SOLVED
        self._solvers = []
        for hess, a, _ in self._qp:
            solver = osqp.OSQP()
            solver.setup(P=sp.csc_matrix(hess), q=np.zeros(hess.shape[0]), A=sp.csc_matrix(a),
                         l=self._l, u=self._u, **self.settings)
            self._solvers.append(solver)

    def reset(self, x0, mode: int) -> None:
        rng = getattr(getattr(self, "limits", None), "joint_range_rad", None)
        bounds = (float(rng[0]), float(rng[1])) if rng is not None else self._own_bounds
        if self._shifted or bounds != self.x1_bounds:
            self.x1_bounds = bounds
            self._shift_bounds(0.0, 0.0, 0.0)
            self._shifted = False
        self._setup()
        self.u, self.fallbacks, self.iterations = 0.0, 0, 0

    def step(self, t: float, x, mode: int, ref=None) -> float:
        """The first move of the QP at x, or, with a reference ``ref`` = (r, ṙ, r̈) that is
        not zero, of the QP in error coordinates e = x − (r, ṙ): the model's feedforward u_ff
        (control/feedforward.py) held over the horizon, |v + u_ff| ≤ ρ, and the angle bounds
        shifted by the reference extrapolated linearly (r + ṙ·kT); u = v_0 + u_ff."""
        if not self._solvers:
            self._setup()
        i = mode if self.use_mode else self.nominal
        r, rd, rdd = reference_of(ref)
        track = bool(r or rd or rdd)
        uff = design_feedforward(self.system, i, r, rd, rdd) if track else 0.0
        if track or self._shifted:
            self._shift_bounds(r, rd, uff)
            self._shifted = track
        x1, x2 = float(x[0]) - r, float(x[1]) - rd
        self._l[0], self._l[1] = -x1, -x2
        self._u[0], self._u[1] = -x1, -x2
        solver = self._solvers[i]
        start = time.perf_counter()
        solver.update(l=self._l, u=self._u)
        res = solver.solve(raise_error=False)  # a failed solve is a status: the fallback acts
        self.solve_times_s.append(time.perf_counter() - start)
        self.iterations = int(res.info.iter)
        u0 = float(res.x[2 * (self.horizon + 1)]) if res.x is not None else math.nan
        if res.info.status_val != self._osqp_solved or not math.isfinite(u0):
            k1, k2 = self.K[i]
            u0 = min(max(-(k1 * x1 + k2 * x2), -self.limit - uff), self.limit - uff)
            self.fallbacks += 1
        self.u = u0 + uff if track else u0
        return self.u

    def _shift_bounds(self, r: float, rd: float, uff: float) -> None:
        """The input and angle rows of the bounds for the error QP (zeros: regulation's)."""
        N, nx, T = self.horizon, 2 * (self.horizon + 1), self.period_s
        lo, hi = self.x1_bounds
        for k in range(N):
            self._l[nx + k], self._u[nx + k] = -self.limit - uff, self.limit - uff
            rk = r + rd * (k + 1) * T
            self._l[nx + N + k], self._u[nx + N + k] = lo - rk, hi - rk

    def signals(self) -> dict[str, float]:
        """The command (N·m), the last solve's OSQP iterations and the fallbacks so far."""
        return {"u_mpc": self.u, "mpc_iterations": float(self.iterations),
                "mpc_fallbacks": float(self.fallbacks)}
