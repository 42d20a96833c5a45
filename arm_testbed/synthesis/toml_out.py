"""Writing a synthesized controller file (format: controllers/README.md).

A small TOML writer for what controller files hold (nested tables, strings, booleans, numbers
and nested numeric arrays); no extra dependency. Files are written atomically (a temporary file
in the same folder, validated by :func:`~arm_testbed.control.params.load_controller`, then
``os.replace``), so a failed or interrupted write never leaves a half-written gain file.
"""

from __future__ import annotations

import datetime as _dt
import itertools
import json
import math
import os
import re
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from arm_testbed import paths
from arm_testbed.control.params import load_controller
from arm_testbed.errors import InputError
from arm_testbed.model.scenario import Scenario
from arm_testbed.synthesis.lmi import SynthesisResult
from arm_testbed.version import __version__

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE.match(k) else json.dumps(k, ensure_ascii=False)


def _value(v: Any, indent: int = 0) -> str:
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"cannot write non-finite number {v} to a controller file")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list | tuple):
        items = list(v)
        if items and all(isinstance(x, list | tuple | np.ndarray) for x in items) and any(
            isinstance(y, list | tuple | np.ndarray) for x in items for y in x
        ):  # 3-D (e.g. X1): one matrix per line
            pad = " " * (indent + 4)
            inner = ",\n".join(pad + _value(x, indent + 4) for x in items)
            return "[\n" + inner + ",\n" + " " * indent + "]"
        return "[" + ", ".join(_value(x, indent) for x in items) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dumps(doc: dict[str, Any], header: str = "") -> str:
    """TOML text for ``doc`` (a dict of tables; sub-dicts become [a.b] tables)."""
    lines: list[str] = [f"# {h}" if h else "#" for h in header.splitlines()]

    def emit(table: dict[str, Any], prefix: str) -> None:
        if prefix:
            if lines:
                lines.append("")
            lines.append(f"[{prefix}]")
        subs = []
        for k, v in table.items():
            if v is None:
                continue
            if isinstance(v, dict):
                subs.append((k, v))
            else:
                lines.append(f"{_key(k)} = {_value(v)}")
        for k, v in subs:
            emit(v, f"{prefix}.{_key(k)}" if prefix else _key(k))

    emit(doc, "")
    return "\n".join(lines) + "\n"


def rbf_grid(n: int) -> list[list[float | int]]:
    """Default RBF layout: 5 centres per state on [−1, 1] (σ = 0.5)."""
    return [[-1.0, 1.0, 5] for _ in range(n)]


def xi_sq_max(n: int, width: float = 0.5, points: int = 41) -> float | None:
    """max ‖ξ(x)‖² of the default (unnormalised) RBF layout, sampled on [−1.5, 1.5]^n (n ≤ 3;
    else None). The paper's λ (Assumption 1; γ² = λ in eq. 43) is meant to bound it."""
    if n > 3:
        return None
    axis = np.linspace(-1.0, 1.0, 5)
    centres = np.array(list(itertools.product(*[axis] * n)))
    grid = np.array(list(itertools.product(*[np.linspace(-1.5, 1.5, points)] * n)))
    d2 = ((grid[:, None, :] - centres[None, :, :]) ** 2).sum(-1)
    xi = np.exp(-d2 / (2 * width**2))
    return float((xi**2).sum(1).max())


def relative(path: Path | str) -> str:
    """``path`` relative to the repository root when it lies inside it (portable files)."""
    p = Path(path).resolve()
    try:
        return str(p.relative_to(paths.ROOT.resolve()))
    except ValueError:
        return str(path)


def decay_provenance(result: SynthesisResult, sc: Scenario) -> dict[str, Any] | None:
    """The decay regions imposed and their numpy re-check on the written gains: the largest real
    part of the observer poles (must be < −α_o) and of A_i + B_i K_i, per mode."""
    if not (result.observer_decay or result.closed_loop_decay or result.decay_bracket):
        return None
    from arm_testbed.synthesis.lmi import hurwitz_report

    h = hurwitz_report(sc.system, result.K, result.L)
    out: dict[str, Any] = {
        "observer_decay": float(result.observer_decay),
        "closed_loop_decay": float(result.closed_loop_decay),
        "region": "half-plane Re(s) < -alpha (Chilali-Gahinet): Psi_i + diag(2 alpha_x X1i, "
                  "2 alpha_o P2, 0, ...) < 0",
        "observer_poles_max_real": [float(e.real.max()) for e in h["observer_eig"]],
        "closed_loop_poles_max_real": [float(e.real.max()) for e in h["closed_loop_eig"]],
        "observer_poles_left_of_region": bool(all(
            float(e.real.max()) < -result.observer_decay for e in h["observer_eig"])),
    }
    if result.decay_bracket is not None:
        out["bisection_feasible"] = float(result.decay_bracket[0])
        out["bisection_infeasible"] = float(result.decay_bracket[1])
    return out


def controller_document(result: SynthesisResult, sc: Scenario, command: str = "",
                        law: dict[str, Any] | None = None) -> dict:
    """The controller file's tables for a certified result; ``law`` overrides the observer
    input, adaptive law, μ and Q the theorem would write (keys observer_input, adaptive_law,
    mu, Q; None values keep the default)."""
    assert result.ok and result.K is not None and result.L is not None
    system = sc.system
    thm2 = result.theorem == 2
    gains: dict[str, Any] = {"K": result.K, "L": result.L, "X1": result.X1}
    if not thm2:
        gains["gamma"] = float(result.gamma)
    adaptation = ({"Q": float(result.Q), "mu": float(result.mu)} if thm2
                  else {"Q": 1.0, "mu": 0.0})
    law = {k: v for k, v in (law or {}).items() if v is not None}
    adaptive_law = law.get("adaptive_law", "theorem2" if thm2 else "theorem4")
    if "Q" in law:
        adaptation["Q"] = float(law["Q"])
    if "mu" in law:
        adaptation["mu"] = float(law["mu"])
    if adaptive_law == "theorem4":
        adaptation["mu"] = 0.0
    created = _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z")
    prov: dict[str, Any] = {
        "source": f"arm-testbed synth, Theorem {result.theorem} "
                  f"({'eqs. 33-35' if thm2 else 'eqs. 44-46'})",
        "theorem": result.theorem,
        "gamma": None if thm2 else float(result.gamma),
        "objective": result.objective_kind,
        "status": result.status,
        "solver": result.solver,
        "solve_s": round(float(result.solve_s), 4),
        "min_margin": float(result.min_margin),
        "epsilon": float(result.epsilon),
        "mu_i": [float(x) for x in result.mu_i],
        "lambda": result.lam,
        "q": result.q,
        "max_gain": "none" if result.max_gain is None else float(result.max_gain),
        "max_observer_gain": ("none" if result.max_observer_gain is None
                              else float(result.max_observer_gain)),
        "scenario": sc.name,
        "scenario_path": relative(sc.path),
        "scenario_sha256": sc.sha256,
        "created_utc": created,
        "arm_testbed_version": __version__,
        "command": command or None,
        "P2": result.P2,
        "tau": result.tau if thm2 else None,
        "rbf_xi_sq_max": xi_sq_max(system.n),
        "margins": {k: float(v) for k, v in result.margins.items()},
        "decay": decay_provenance(result, sc),
    }
    if result.certified_set is not None:
        prov["certified_set"] = result.certified_set
    return {
        "controller": {
            "kind": "composite",
            "period_s": 0.001,
            "observer_input": law.get("observer_input", "command"),
            "adaptive_law": adaptive_law,
            "scenario": sc.name,
        },
        "gains": gains,
        "adaptation": adaptation,
        "rbf": {"grid": rbf_grid(system.n), "width": 0.5, "normalize": False},
        "provenance": prov,
    }


def write_atomic(path: Path, text: str, sc: Scenario) -> Path:
    """Write ``text`` to ``path`` atomically after checking that it loads as a controller."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise InputError(str(path), None, f"output folder {folder} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        load_controller(Path(tmp), sc.system)  # must be usable by `arm-testbed run`
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_controller(path: Path, result: SynthesisResult, sc: Scenario, command: str = "",
                     law: dict[str, Any] | None = None) -> Path:
    thm = result.theorem
    header = (
        f"Synthesized by `arm-testbed synth` (Theorem {thm}) for scenario {sc.name}.\n"
        "K_i = R1i X1i^-1, L = P2^-1 R2; every LMI block re-checked in numpy (see provenance).\n"
        "Regenerate rather than edit (the numbers belong together):"
        + (f"\n{command} --force" if command else "")
    )
    if result.certified_set is not None:
        header += ("\nTwo certificates for these gains: Theorem 4 (provenance) and the "
                   "certified set\n(provenance.certified_set).")
    return write_atomic(path, dumps(controller_document(result, sc, command, law), header), sc)
