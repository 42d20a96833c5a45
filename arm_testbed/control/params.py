"""Controller parameters, read from a controller file (controllers/*.toml).

Parameters (gains, basis, rates) are kept apart from the controller's state (observer v,
weights θ̂, last command); see :mod:`arm_testbed.control.law`. Format: controllers/README.md.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from arm_testbed.errors import InputError
from arm_testbed.model.config import Table, as_array, load_toml
from arm_testbed.model.portable_linalg import inv, lyapunov, matmul
from arm_testbed.model.system import MJSystem

KINDS = ("composite", "dobc", "nn", "state_feedback")
#: Most RBF centres a controller may have (the adaptation gain Q is N x N).
MAX_CENTRES = 4096
#: X1, P1 and Q must be this well conditioned (smallest / largest eigenvalue).
MIN_RELATIVE_EIGENVALUE = 1e-12
LAWS = ("theorem4", "theorem2")
OBSERVER_INPUTS = ("command", "applied")
P1_SOURCES = ("file", "lyapunov")


@dataclass(frozen=True)
class RBFLayout:
    """Gaussian basis ξ_j(x) = exp(−‖x − ζ_j‖² / (2σ²)); centres (N, n), width σ."""

    centres: np.ndarray
    width: float
    normalize: bool = False

    @property
    def size(self) -> int:
        return self.centres.shape[0]


@dataclass(frozen=True)
class ControllerParams:
    #: Not a plug-in (:class:`arm_testbed.control.protocol.LawSettings`): the compiled law.
    is_plugin: ClassVar[bool] = False
    kind: str
    period_s: float  # T_c
    observer_input: str
    adaptive_law: str
    K: np.ndarray  # (s, n): u = K_i x
    L: np.ndarray  # (r, n): observer gain
    P1: np.ndarray  # (s, n, n): P1i = X1i⁻¹ in the adaptive law
    Q: np.ndarray  # (N, N) adaptation gain (θ̂̇ = Q⁻¹ ...)
    mu: float  # σ-modification leakage (Theorem 2); 0 for Theorem 4
    rbf: RBFLayout
    projection_bound: float | None  # θ̄ of Assumption 1 (beyond the paper), None = off
    paper_sign: bool = False  # the paper's printed (wrong) adaptive-law sign; tests/flag only
    path: Path | None = None
    text: str = ""
    provenance: dict[str, Any] = field(default_factory=dict)
    gamma: float | None = None
    X1: np.ndarray | None = None

    @property
    def uses_observer(self) -> bool:
        return self.kind in ("composite", "dobc")

    @property
    def uses_network(self) -> bool:
        return self.kind in ("composite", "nn")


def _rbf(t: Table, n: int) -> RBFLayout:
    width = t.float("width", positive=True)
    normalize = t.bool("normalize", False)
    if t.has("centres") and t.has("grid"):
        raise t.error("grid", "give either centres or grid, not both")
    if t.has("centres"):
        centres = t.array("centres", (None, n))
        if not 1 <= centres.shape[0] <= MAX_CENTRES:
            raise t.error("centres", f"needs 1..{MAX_CENTRES} centres, got {centres.shape[0]}")
    else:
        grid = t.data.get("grid")
        t._used.add("grid")
        if not isinstance(grid, list) or len(grid) != n:
            raise t.error("grid", f"must list [min, max, count] for each of the {n} states")
        axes = []
        for k, spec in enumerate(grid):
            if (
                not isinstance(spec, list)
                or len(spec) != 3
                or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in spec)
            ):
                raise t.error(f"grid[{k}]", "must be [min, max, count]")
            lo, hi, count = spec
            if not isinstance(count, int) or not 1 <= count <= MAX_CENTRES:
                raise t.error(f"grid[{k}]", f"count must be an integer in 1..{MAX_CENTRES}, "
                              f"got {count}")
            lo, hi = as_array([lo, hi], (2,), t.error, f"grid[{k}]")
            if hi < lo:
                raise t.error(f"grid[{k}]", f"need min <= max, got [{lo}, {hi}]")
            axes.append(np.linspace(lo, hi, count))
        if math.prod(len(a) for a in axes) > MAX_CENTRES:
            raise t.error("grid", f"{math.prod(len(a) for a in axes)} centres: at most "
                          f"{MAX_CENTRES} (Q is N x N)")
        centres = np.array(list(itertools.product(*axes)), dtype=float)
    t.done()
    return RBFLayout(centres=centres, width=width, normalize=normalize)


def _positive_definite(mat: np.ndarray, t: Table, key: str) -> None:
    if not np.allclose(mat, mat.T, atol=1e-9 * max(1.0, np.abs(mat).max())):
        raise t.error(key, "must be symmetric")
    eig = np.linalg.eigvalsh(0.5 * (mat + mat.T))  # not a result: a check of the input
    if eig.min() <= 0:
        raise t.error(key, f"must be positive definite (smallest eigenvalue {eig.min():.3g})")
    if eig.min() < MIN_RELATIVE_EIGENVALUE * eig.max():
        raise t.error(key, f"numerically singular (eigenvalues {eig.min():.3g} .. "
                      f"{eig.max():.3g}); its inverse would not be meaningful")


def _plain(value: Any) -> Any:
    """A TOML value as JSON can hold it (dates and times become ISO strings): provenance is
    copied into every run's record."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    if isinstance(value, str | int | bool) or (isinstance(value, float) and math.isfinite(value)):
        return value
    return value.isoformat() if hasattr(value, "isoformat") else str(value)


def lyapunov_P1(system: MJSystem, K: np.ndarray) -> np.ndarray:
    """P1i solving (A_i + B_i K_i)ᵀ P + P (A_i + B_i K_i) = −I (when a gain file has no X1i)."""
    out = []
    for i, m in enumerate(system.modes):
        acl = m.A + matmul(m.B, K[i : i + 1])
        with np.errstate(all="ignore"):
            try:
                p = lyapunov(acl.T, -np.eye(system.n))
            except (np.linalg.LinAlgError, ValueError):
                p = np.full((system.n, system.n), np.nan)
        out.append(p)
    return np.stack(out)


def load_controller(path: Path, system: MJSystem, physics_dt_s: float | None = None
                    ) -> ControllerParams:
    """Read and validate a controller file against the system it will control."""
    src = str(path)
    if not Path(path).is_file():
        raise InputError(src, None, "controller file not found" if not Path(path).exists()
                         else "not a file")
    text = Path(path).read_text(encoding="utf-8", errors="replace")
    root = Table(load_toml(Path(path)), src)
    s, n, r = system.s, system.n, system.r
    c = root.table("controller", required=True)
    kind = c.str("kind", "composite", choices=KINDS)
    period = c.float("period_s", 0.001, positive=True)
    observer_input = c.str("observer_input", "command", choices=OBSERVER_INPUTS)
    law = c.str("adaptive_law", "theorem4", choices=LAWS)
    proj = c.optional_float("projection_bound", positive=True)
    c.str("scenario", "")
    c.done()
    if physics_dt_s is not None:
        ratio = period / physics_dt_s
        if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
            raise InputError(
                src, "controller.period_s",
                f"control period {period} s is not an integer multiple of the physics step "
                f"{physics_dt_s} s",
            )

    g = root.table("gains", required=True)
    K = g.array("K", (s, n))
    L = g.array("L", (r, n))
    gamma = g.optional_float("gamma", positive=True)
    p1_source = g.str("P1_source", "file", choices=P1_SOURCES)
    X1 = None
    if p1_source == "lyapunov":
        if g.has("X1") or g.has("P1"):
            raise g.error("P1_source", "P1_source = \"lyapunov\" conflicts with X1/P1 in the file")
        P1 = lyapunov_P1(system, K)
        for i, m in enumerate(system.modes):
            acl = m.A + matmul(m.B, K[i : i + 1])
            hurwitz = np.linalg.eigvals(acl).real.max() < 0  # not a result: a check of the input
            if not (hurwitz and np.isfinite(P1[i]).all()
                    and np.linalg.eigvalsh(P1[i]).min() > 0):  # not a result: a check
                raise g.error("P1_source",
                              f"mode {i + 1}: A+BK is not Hurwitz, no Lyapunov P1 exists")
    elif g.has("X1"):
        if g.has("P1"):
            raise g.error("P1", "give X1 or P1, not both")
        X1 = g.array("X1", (s, n, n))
        for i in range(s):
            _positive_definite(X1[i], g, f"X1[{i}]")
        P1 = np.stack([inv(x) for x in X1])
    elif g.has("P1"):
        P1 = g.array("P1", (s, n, n))
        for i in range(s):
            _positive_definite(P1[i], g, f"P1[{i}]")
    else:
        raise g.error("X1", "missing: give X1 (from synthesis), P1, or P1_source = \"lyapunov\"")
    g.done()

    rbf = _rbf(root.table("rbf", required=True), n)
    a = root.table("adaptation")
    mu = a.float("mu", 0.0, nonnegative=True)
    if a.has("Q") and not isinstance(a.data["Q"], list):
        Q = np.eye(rbf.size) * a.float("Q", positive=True)
    else:
        Q = a.array("Q", (rbf.size, rbf.size), np.eye(rbf.size).tolist())
        _positive_definite(Q, a, "Q")
    a.done()
    if law == "theorem2" and mu <= 0:
        raise InputError(src, "adaptation.mu", "the theorem2 (σ-modified) law needs mu > 0")
    if law == "theorem4" and mu != 0:
        raise InputError(src, "adaptation.mu", "the theorem4 law has no leakage: set mu = 0 "
                         "or adaptive_law = \"theorem2\"")
    provenance = _plain(root.table("provenance").data)
    root.done()
    return ControllerParams(
        kind=kind, period_s=period, observer_input=observer_input, adaptive_law=law,
        K=K, L=L, P1=P1, Q=Q, mu=mu, rbf=rbf, projection_bound=proj, path=Path(path),
        text=text, provenance=dict(provenance), gamma=gamma, X1=X1,
    )
