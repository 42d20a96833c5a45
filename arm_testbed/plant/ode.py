"""The scipy ODE reference plant: eq. (1)-(2) integrated with Hairer's DOP853 (scipy's compiled
``ode(...).set_integrator("dop853")``) over each control period, the command held, the mode
switched at the exact switch times.

Why that code and not ``solve_ivp``: ``solve_ivp``'s Runge-Kutta stages and error norm are numpy
``dot`` calls, which BLAS carries out with kernels chosen at run time from the CPU, so its steps
(and the logged state) differed in their last bits between an AVX-512 and an AVX2 machine. The
compiled DOP853 has its own loops, and the right-hand side here sums in a fixed order
(:mod:`arm_testbed.model.portable_linalg`): the same bits on every CPU.

It is the backend of Example 1 (not an arm) and, for the arm, an independent cross-check and
performance baseline of the MuJoCo plant (same analytic model as eq. 51, realizable ΔA only).
Saturation sat(u) = sign(u) min(|u|, ρ) is applied here, at the plant's input. The load
torque of ``[disturbance] load`` enters with the matched torque, B_i (sat(u) + d0 + f + d_load).
Deterministic signals are evaluated at the integrator's times; stochastic ones
(model/stochastic.py) are drawn per block of ticks (:meth:`OdePlant.prepare_block`, from the
episode's Generator) and held over each control period, as on the MuJoCo arm.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import ode

from arm_testbed.model import markov
from arm_testbed.model.portable_linalg import matmul
from arm_testbed.model.scenario import Scenario
from arm_testbed.model.stochastic import BlockDraws
from arm_testbed.plant.analytic import realizable_rows

RTOL = 1e-9
ATOL = 1e-11


class OdePlant:
    def __init__(self, sc: Scenario) -> None:
        self.sc = sc
        self.system = sc.system
        self.dist = sc.disturbances
        self.rho = sc.system.torque_limit
        s = self.system
        self.A, self.B, self.E = s.stacked("A"), s.stacked("B")[:, :, 0], s.stacked("E")[:, :, 0]
        self.W, self.G, self.V = s.stacked("W"), s.stacked("G")[:, :, 0], s.stacked("V")[:, 0, :]
        MN = np.stack([matmul(m.M, m.N) for m in s.modes])
        MN[:, ~realizable_rows(s), :] = 0.0
        self.MN = MN
        self.n = s.n

    def begin(self, path: markov.ModePath, nsteps: int, steps_per_tick: int) -> None:
        self.path = path
        self.period = self.sc.physics_dt_s * steps_per_tick
        self.k = 0
        self.t = 0.0
        self.y = np.concatenate([self.system.x0, self.system.omega0]).astype(float)
        self._mode = int(path.modes[0])
        d = self.dist
        slots = {k: v for k, v in (("F", d.F), ("d2", d.d2), ("load", d.load)) if v.stochastic}
        self._draws = BlockDraws(slots, self.period, 0)
        self._block: tuple[int, dict[str, np.ndarray]] = (0, {})
        self._held: dict[str, float] = {}

    def prepare_block(self, rng: np.random.Generator, k0: int, k1: int) -> None:
        """Draw the stochastic signals of ticks k0 .. k1 − 1 (nothing when there are none)."""
        if self._draws.stochastic:
            self._block = (k0, self._draws.block(rng, k0, k1)[1])

    def _hold(self) -> None:
        """The stochastic signals' values over the control period that starts now (tick k)."""
        k0, vals = self._block
        self._held = {slot: float(v[self.k - k0]) for slot, v in vals.items()}

    def _signal(self, slot: str, t: float) -> float:
        held = self._held.get(slot)
        return held if held is not None else float(getattr(self.dist, slot)(t))

    @property
    def x(self) -> np.ndarray:
        return self.y[: self.n].copy()

    @property
    def omega(self) -> np.ndarray:
        return self.y[self.n :].copy()

    @property
    def mode(self) -> int:
        return int(self.path.mode_at(self.t))

    def observe(self) -> tuple[np.ndarray, np.ndarray, int, float, float]:
        """At t_k: x_k, ω(t_k), r_k, d0(t_k), f(x_k)."""
        x, w, i = self.x, self.omega, self.mode
        return x, w, i, float(matmul(self.V[i][None, :], w)[0]), float(self.dist.f(x))

    def _d1(self, t: float, x: np.ndarray) -> float:
        if self.dist.d1 is None:  # the arm: d1 = sin(x1) (gravity)
            return math.sin(x[0])
        return float(self.dist.d1(t))

    def _rhs(self, i: int, applied: float):
        A, B, E, MN = self.A[i], self.B[i], self.E[i], self.MN[i]
        W, G, V = self.W[i], self.G[i], self.V[i]
        n, dist = self.n, self.dist
        loaded = dist.load_posed

        def rhs(t: float, y: np.ndarray) -> np.ndarray:
            x, w = y[:n], y[n:]
            F = self._signal("F", t)
            d0 = float(matmul(V[None, :], w)[0])
            torque = applied + d0 + float(dist.f(x))
            if loaded:
                torque = torque + self._signal("load", t)
            dx = matmul(A, x) + F * matmul(MN, x) + B * torque + E * self._d1(t, x)
            dw = matmul(W, w) + G * self._signal("d2", t)
            return np.concatenate([dx, dw])

        return rhs

    def advance(self, u: float) -> float:
        applied = min(max(u, -self.rho), self.rho)
        if self._draws.stochastic:
            self._hold()
        self.k += 1
        t_end = self.k * self.period
        times = self.path.times
        cuts = times[(times > self.t) & (times < t_end)]
        for a, b in zip(np.concatenate([[self.t], cuts]), np.concatenate([cuts, [t_end]]),
                        strict=True):
            i = int(self.path.mode_at(a))
            solver = ode(self._rhs(i, applied)).set_integrator("dop853", rtol=RTOL, atol=ATOL,
                                                               nsteps=100_000)
            solver.set_initial_value(self.y, float(a))
            self.y = np.array(solver.integrate(float(b)), dtype=np.float64)
            if not solver.successful():
                self.y = np.full_like(self.y, np.nan)  # the episode stops as non-finite
        self.t = t_end
        return applied

    def warning(self) -> str | None:
        return None

    def exogenous_at(self, t: float, x: np.ndarray) -> tuple[float, float, float]:
        """(d1, d2, F) at tick time t, the start of the next :meth:`advance`."""
        if self._draws.stochastic:
            self._hold()
        return self._d1(t, x), self._signal("d2", t), self._signal("F", t)

    def load_at(self, t: float) -> float:
        """The load torque at tick time t (N·m; after :meth:`exogenous_at`)."""
        return self._signal("load", t) if self.dist.load_posed else 0.0

    def pose_at_tick(self) -> tuple[np.ndarray, np.ndarray]:
        """The arm's pose from x1 (hinge about y); zeros for a non-arm system."""
        if self.system.arm is None:
            return np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])
        q = float(self.y[0])
        L = self.system.arm.payload_distance_m
        pos = np.array([-L * math.sin(q), 0.0, -L * math.cos(q)])
        return pos, np.array([math.cos(q / 2), 0.0, math.sin(q / 2), 0.0])
