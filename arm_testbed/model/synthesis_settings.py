"""The scenario's [synthesis] table (settings of `arm-testbed synth`, `check-gains` and the
gain check of `run`/`sweep`), validated when the scenario is read, so that no non-finite or
negative μ_i, γ, λ, q reaches cvxpy. The table is kept as a dict of the same keys (the
commands read it again with their flags on top); only validated values are in it.
"""

from __future__ import annotations

from typing import Any

from arm_testbed.model.config import Table

THEOREMS = (2, 4)
SOLVER_NAMES = ("clarabel", "scs")


def read_synthesis(t: Table, s: int) -> dict[str, Any]:
    """Validate [synthesis] for a system of ``s`` modes; returns the table's values."""
    out: dict[str, Any] = {}
    if t.has("theorem"):
        out["theorem"] = t.int("theorem")
        if out["theorem"] not in THEOREMS:
            raise t.error("theorem", f"must be 2 or 4, got {out['theorem']}")
    for key in ("gamma", "lambda", "q", "epsilon", "max_gain", "max_observer_gain"):
        if t.has(key):
            out[key] = t.float(key, positive=True)
    if t.has("minimize_gamma"):
        out["minimize_gamma"] = t.bool("minimize_gamma")
    if t.has("mu"):  # μ_i of Lemma 3: one value for every mode, or one per mode
        raw = t.data["mu"]
        mu = t.array("mu", (None,))
        if len(mu) not in (1, s):
            raise t.error("mu", f"needs 1 or {s} values (one per mode), got {len(mu)}")
        if (mu <= 0).any():
            raise t.error("mu", f"must be > 0, got {raw}")
        out["mu"] = raw if isinstance(raw, list) else float(raw)
    if t.has("solver"):
        out["solver"] = t.str("solver", choices=SOLVER_NAMES)
    t.done()
    return out
