"""Refuse to run with gains the checker rejects, unless the user says so.

`run` and `sweep` ask the gain checker (arm_testbed.synthesis.checker) for a verdict on the
controller file against the scenario's system. The verdict is cached on disk, keyed by the
controller file's text and the scenario's hash, so only the first run of a gain set pays for
the LMI solves.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from arm_testbed.control.params import ControllerParams
from arm_testbed.errors import InputError
from arm_testbed.model.scenario import Scenario

#: Bump when the checker's conditions change, so stale verdicts are not reused.
CHECKER_VERSION = "1"


def cache_dir() -> Path:
    base = os.environ.get("ARM_TESTBED_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "arm-testbed")
    return Path(base) / "gaincheck"


def verdict(sc: Scenario, params: ControllerParams) -> dict:
    """{"verdict": certified | weaker | rejected, "reasons": [...]} for this gain set."""
    key = hashlib.sha256(
        f"{CHECKER_VERSION}\n{sc.sha256}\n{params.text}".encode()).hexdigest()[:32]
    path = cache_dir() / f"{key}.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        pass
    from arm_testbed.synthesis import checker  # imports cvxpy: only when not cached

    mu_i = sc.synthesis.get("mu", 1.0)  # validated by the scenario reader (finite, > 0)
    mu_i = mu_i if isinstance(mu_i, list) and len(mu_i) == sc.system.s else (
        [float(mu_i[0] if isinstance(mu_i, list) else mu_i)] * sc.system.s)
    gf = checker.read_gain_file(params.path, sc.system)
    result = checker.check(sc.system, gf, mu_i=[float(m) for m in mu_i], probes=False)
    out = {"verdict": result.verdict, "reasons": list(result.reasons),
           "certified_gamma": result.certified_gamma}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(out))
        tmp.replace(path)
    except OSError:
        pass  # a read-only cache only costs time
    return out


def require_verified(sc: Scenario, params: ControllerParams, allow_unverified: bool) -> dict:
    """The verdict; InputError (exit 2) when it is 'rejected' and not explicitly allowed."""
    v = verdict(sc, params)
    if v["verdict"] == "rejected" and not allow_unverified:
        reason = v["reasons"][0] if v["reasons"] else "conditions not met"
        raise InputError(str(params.path), "gains",
                         f"the gain checker rejects these gains ({reason}); "
                         "run `arm-testbed check-gains` for details or pass --allow-unverified")
    return v
