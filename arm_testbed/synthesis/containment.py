"""`synth --contain-x0 / --contain FILE`: the request, the design and its JSON keys.

The design itself is :func:`arm_testbed.synthesis.certified_design.design` (Theorem 4 kept,
K_i re-designed with the first stage's L fixed, the two certificates with their own Lyapunov
matrices); this module reads the request, builds the set
data from the scenario and the law the file will carry, and turns the outcome into the
synthesis result that ``synth`` writes (or refuses to write: a set that does not contain every
requested state is a failure, exit 1, nothing written).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from arm_testbed.errors import InputError
from arm_testbed.model.config import Table, load_toml

CLI = "command line"


@dataclass(frozen=True)
class Request:
    points: np.ndarray  # rows z = (x, ω(0)) to contain
    source: str  # "x0" or the file's path
    condition: str
    observer_decay: float | None = None  # the decay region kept (1/s); None: the first stage's


def read_states(path: Path, n: int) -> np.ndarray:
    """Initial states from a TOML file ``x = [[x1, x2], ...]`` (rad, rad/s), shape (k, n)."""
    src = str(path)
    if not Path(path).is_file():
        raise InputError(src, None, "initial-state file not found")
    t = Table(load_toml(Path(path)), src)
    x = t.array("x", (None, n))
    t.done()
    if x.shape[0] == 0:
        raise InputError(src, "x", "needs at least one initial state")
    if not np.all(np.isfinite(x)):
        raise InputError(src, "x", "must hold finite numbers")
    return x


def request(args, sc, st) -> Request | None:
    """The containment request of ``synth``'s flags, or None; bad combinations raise
    InputError (one line, exit 2)."""
    x0 = bool(getattr(args, "contain_x0", False))
    f = getattr(args, "contain", None)
    cond = getattr(args, "saturation_condition", None)
    ao = getattr(args, "contain_observer_decay", None)
    if not x0 and f is None:
        for val, key in ((cond, "--saturation-condition"), (ao, "--contain-observer-decay")):
            if val is not None:
                raise InputError(CLI, key, "needs --contain-x0 or --contain FILE")
        return None
    if ao is not None and not (np.isfinite(ao) and ao >= 0):
        raise InputError(CLI, "--contain-observer-decay", f"must be a finite number >= 0, "
                         f"got {ao}")
    if x0 and f is not None:
        raise InputError(CLI, "--contain", "give --contain-x0 or --contain FILE, not both")
    if st.theorem != 4:
        raise InputError(CLI, "--contain-x0" if x0 else "--contain",
                         "the certified-set design keeps Theorem 4's LMIs (use --theorem 4)")
    if st.gamma is None:
        raise InputError(CLI, "--minimize-gamma",
                         "the certified-set design needs a prescribed gamma (--gamma G)")
    sy = sc.system
    xs = sy.x0[None, :] if x0 else read_states(f, sy.n)
    pts = np.hstack([xs, np.repeat(sy.omega0[None, :], len(xs), axis=0)])
    return Request(pts, "x0" if x0 else str(f), cond or "polytopic", ao)


def flags(req: Request | None) -> str:
    if req is None:
        return ""
    head = " --contain-x0" if req.source == "x0" else f" --contain {req.source}"
    tail = ("" if req.observer_decay is None
            else f" --contain-observer-decay {req.observer_decay:g}")
    return head + f" --saturation-condition {req.condition}" + tail


def _law(st):
    from arm_testbed.synthesis import compensation
    from arm_testbed.synthesis.toml_out import rbf_grid

    law_name = st.adaptive_law or "theorem4"
    mu = st.leakage if law_name == "theorem2" and st.leakage is not None else 0.0
    grid = rbf_grid(2)
    axes = [np.linspace(lo, hi, int(k)) for lo, hi, k in grid]
    centres = np.array(np.meshgrid(*axes, indexing="ij")).reshape(len(axes), -1).T
    return compensation.NetworkLaw(uses_network=True, mu=float(mu), Q_cond=1.0,
                                   projection_bound=None,
                                   xi_bar=compensation.xi_norm_bound(centres, 0.5, False))


def design(sc, st, first, req: Request):
    """Stage two on the first stage's L; the result carries ``certified_set`` (provenance)."""
    from arm_testbed.synthesis import certified_design, invariant_set

    sy = sc.system
    spec = invariant_set.spec_of(sy, sc.disturbances, first.L, st.observer_input,
                                 req.condition)
    ao = (max(st.observer_decay, first.observer_decay) if req.observer_decay is None
          else req.observer_decay)
    ax = max(st.closed_loop_decay, first.closed_loop_decay)
    r, sr, _ = certified_design.design(
        sy, spec, _law(st), req.points, K_first=first.K, P1_first=np.linalg.inv(first.X1),
        gamma=st.gamma, mu_i=st.mu_i, alpha_x=ax, alpha_o=ao, max_gain=st.max_gain,
        max_observer_gain=st.max_observer_gain, eps=st.eps, solver=st.solver)
    r.decay_bracket = first.decay_bracket
    inside = sr.ok and sr.beta is not None and sr.beta >= 1.0
    d = sr.as_dict()
    d.update(contains_all=bool(inside), certificate=invariant_set.CERTIFICATE if sr.ok else None,
             compensation_bound_Nm=sr.compensation_bound)
    r.certified_set = {k: v for k, v in d.items() if v is not None and v != []}
    if sr.ok and not inside:
        r.failing = [*r.failing, f"certified set contains the requested state(s) only scaled "
                     f"by beta = {sr.beta:.4g} < 1"]
        r.detail = (f"the largest certified set reaches beta = {sr.beta:.4g} of the requested "
                    f"state(s) ({req.condition} condition, compensation bound "
                    f"{sr.compensation_bound:.4g} N*m of rho = {sy.torque_limit:g} N*m)")
    elif not sr.ok:
        r.failing = r.failing or ["certified set: " + (sr.detail or sr.status)]
        r.detail = sr.detail or f"set design status {sr.status}"
    return r


def json_keys(r) -> dict[str, Any]:
    """synth --json keys of a containment design."""
    cs = r.certified_set or {}
    return {"certified_set": cs or None,
            "compensation_bound_Nm": cs.get("compensation_bound_Nm"),
            "x0_in_certified_set": bool(cs.get("contains_all", False)),
            "certificate": cs.get("certificate")}
