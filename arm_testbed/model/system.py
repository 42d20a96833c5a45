"""The linear Markovian jump system (MJS) seen by the designer, eqs. (1), (2), (6):

    ẋ = (A_i + M_i F N_i) x + B_i [sat(u) + d0 + f(x)] + E_i d1,   ω̇ = W_i ω + G_i d2,
    d0 = V_i ω,   z = C1_i x + C2_i e_ω

with partially known transition rates. Built either from the arm's physical mode table
(Example 2) or from explicit matrices in a scenario (Example 1 and any user system).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from arm_testbed.model.config import Table, load_toml
from arm_testbed.model.markov import RateMatrix, validate_full, validate_generator


@dataclass(frozen=True)
class Mode:
    """Matrices of one mode i (n states, r exosystem states, scalar input, p outputs)."""

    A: np.ndarray  # n x n
    B: np.ndarray  # n x 1
    E: np.ndarray  # n x 1 (d1 input)
    M: np.ndarray  # n x q (uncertainty)
    N: np.ndarray  # q x n
    W: np.ndarray  # r x r (exosystem)
    G: np.ndarray  # r x 1 (d2 input)
    V: np.ndarray  # 1 x r (d0 = V ω)
    C1: np.ndarray  # p x n
    C2: np.ndarray  # p x r
    name: str = ""


@dataclass(frozen=True)
class ArmParameters:
    """Physical parameters of the single-link arm (eq. 51-52); SI units."""

    payload_distance_m: float  # L
    damping_Nms_per_rad: float  # D
    gravity_m_s2: float  # g
    payload_radius_m: float
    inertia_kgm2: tuple[float, ...]  # J_i per mode
    payload_mass_kg: tuple[float, ...]  # m_i per mode


@dataclass(frozen=True)
class MJSystem:
    modes: tuple[Mode, ...]
    rates: RateMatrix
    true_rates: np.ndarray | None  # full generator for simulation, if given
    torque_limit: float  # ρ
    x0: np.ndarray
    omega0: np.ndarray
    initial_mode: int  # 0-based
    arm: ArmParameters | None = None  # set for the physical arm
    source: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def s(self) -> int:
        return len(self.modes)

    @property
    def n(self) -> int:
        return self.modes[0].A.shape[0]

    @property
    def r(self) -> int:
        return self.modes[0].W.shape[0]

    @property
    def m(self) -> int:
        """Input width m (the columns of B_i; 1 for the single-link arm: its torque)."""
        return self.modes[0].B.shape[1]

    def stacked(self, name: str) -> np.ndarray:
        """Per-mode matrices stacked along a leading mode axis, e.g. stacked("A") is (s, n, n)."""
        return np.stack([getattr(m, name) for m in self.modes])


def _read_rates(t: Table, s: int, source: str) -> tuple[RateMatrix, np.ndarray | None]:
    gen = t.array("generator", (s, s), allow_unknown=True)
    rates = validate_generator(gen, source, t.key("generator"), s_expected=s)
    true = None
    if t.has("true"):
        true = validate_full(t.array("true", (s, s), allow_unknown=True), rates, source, t.key("true"))
    t.done()
    return rates, true


def _generator_shape_check(t: Table, s: int) -> None:
    raw = t.data.get("generator")
    if isinstance(raw, list) and len(raw) != s:
        raise t.error(
            "generator", f"transition-rate matrix has {len(raw)} rows but the mode table has {s} modes"
        )
    if isinstance(raw, list) and any(isinstance(r, list) and len(r) != len(raw) for r in raw):
        raise t.error("generator", "transition-rate matrix must be square")


def read_rates(t: Table, s: int) -> tuple[RateMatrix, np.ndarray | None]:
    """Read a [rates] table (generator with '?' entries, optional true completion)."""
    _generator_shape_check(t, s)
    return _read_rates(t, s, t.source)


def _leading_dim(t: Table, name: str) -> int:
    """Number of rows of matrix ``name`` (fixes n or r from the first mode)."""
    raw = t.data.get(name)
    if not isinstance(raw, list) or not raw:
        raise t.error(name, "missing or empty matrix")
    return len(raw)


def _mode_matrices(t: Table, n: int, r: int) -> dict[str, np.ndarray]:
    M = t.array("M", (n, None))
    q = M.shape[1]
    return dict(
        M=M,
        N=t.array("N", (q, n)),
        W=t.array("W", (r, r)),
        G=t.array("G", (r, 1)),
        V=t.array("V", (1, r)),
    )


def _read_initial(t: Table, n: int, r: int, s: int) -> tuple[np.ndarray, np.ndarray, int]:
    x0 = t.array("x", (n,))
    omega0 = t.array("omega", (r,))
    mode = t.int("mode", 1, minimum=1)
    if mode > s:
        raise t.error("mode", f"initial mode {mode} but only {s} modes")
    t.done()
    return x0, omega0, mode - 1


def load_arm_table(path: Path) -> MJSystem:
    """The arm's mode table (models/single_link_arm.toml) as an MJS, eq. (51)-(52)."""
    src = str(path)
    root = Table(load_toml(path), src)
    arm = root.table("arm", required=True)
    L = arm.float("payload_distance_m", positive=True)
    D = arm.float("damping_Nms_per_rad", nonnegative=True)
    g = arm.float("gravity_m_s2", nonnegative=True)
    rho = arm.float("torque_limit_Nm", positive=True)
    radius = arm.float("payload_radius_m", 0.05, positive=True)
    arm.done()
    n = 2
    mode_tables = root.tables("modes")
    r = _leading_dim(mode_tables[0], "W")
    out = root.table("output")
    C1 = out.array("C1", (None, n), np.eye(n).tolist())
    p = C1.shape[0]
    C2 = out.array("C2", (p, r), np.zeros((p, r)).tolist())
    out.done()
    modes: list[Mode] = []
    J_all, m_all = [], []
    for mt in mode_tables:
        name = mt.str("name", "")
        J = mt.float("inertia_kgm2", positive=True)
        m = mt.float("payload_mass_kg", positive=True)
        if J <= m * L**2:
            raise mt.error(
                "inertia_kgm2",
                f"J = {J} kg·m² is not larger than the payload's own m L² = {m * L**2:g} kg·m²",
            )
        mats = _mode_matrices(mt, n, r)
        mt.done()
        A = np.array([[0.0, 1.0], [0.0, -D / J]])
        B = np.array([[0.0], [1.0 / J]])
        E = np.array([[0.0], [-m * g * L / J]])
        modes.append(Mode(A=A, B=B, E=E, C1=C1, C2=C2, name=name, **mats))
        J_all.append(J)
        m_all.append(m)
    return _with_rates_and_initial(root, modes, rho,
                                   ArmParameters(L, D, g, radius, tuple(J_all), tuple(m_all)))


def read_explicit_system(t: Table) -> MJSystem:
    """A [system] table with explicit per-mode matrices (Example 1 or any user MJS)."""
    rho = t.float("torque_limit", positive=True)
    mode_tables = t.tables("modes")
    n = _leading_dim(mode_tables[0], "A")
    r = _leading_dim(mode_tables[0], "W")
    modes = []
    for mt in mode_tables:
        name = mt.str("name", "")
        A = mt.array("A", (n, n))
        B = mt.array("B", (n, 1))
        E = mt.array("E", (n, 1))
        mats = _mode_matrices(mt, n, r)
        C1 = mt.array("C1", (None, n))
        C2 = mt.array("C2", (C1.shape[0], r))
        mt.done()
        modes.append(Mode(A=A, B=B, E=E, C1=C1, C2=C2, name=name, **mats))
    return _with_rates_and_initial(t, modes, rho, None)


def _with_rates_and_initial(t: Table, modes: list[Mode], rho: float, arm: ArmParameters | None
                            ) -> MJSystem:
    """Read the [rates] and [initial] tables beside the modes, reject unknown keys, build."""
    n, r = modes[0].A.shape[0], modes[0].W.shape[0]
    rates, true = read_rates(t.table("rates", required=True), len(modes))
    x0, omega0, mode0 = _read_initial(t.table("initial", required=True), n, r, len(modes))
    t.done()
    return MJSystem(modes=tuple(modes), rates=rates, true_rates=true, torque_limit=rho, x0=x0,
                    omega0=omega0, initial_mode=mode0, arm=arm, source=t.source)
