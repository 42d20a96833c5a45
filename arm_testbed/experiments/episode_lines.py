"""How to rerun one episode of a table: the `arm-testbed run` line that reproduces it (its seed,
as `run --seed` takes it, its scenario, controller, overrides and horizon), and the table's
worst and best episodes by a metric.

Every study draws its episodes' seeds with ``episode_seeds(seed, n)`` (numpy's SeedSequence
spawned from the study's seed); the seed an episode ran with is the one `run --seed` takes, so
a printed seed reruns that episode alone, the same numbers.
"""

from __future__ import annotations

import math
import shlex
from pathlib import Path

from arm_testbed import paths

#: Overrides a `run` flag expresses: (ControllerParams field, flag).
FLAGS = (("kind", "--kind"), ("observer_input", "--observer-input"),
         ("adaptive_law", "--adaptive-law"), ("mu", "--leakage"))


def _rel(path: Path | str) -> str:
    p = Path(path)
    try:
        return str(p.resolve().relative_to(paths.ROOT.resolve()))
    except ValueError:
        return str(p)


def run_line(scenario: str, controller, overrides: dict | None, seed: int,
             duration_s: float, settled_from_s: float | None = None,
             controller_params: Path | None = None) -> str | None:
    """The `arm-testbed run` command for one episode, or None where an override has no `run`
    flag (a scalar adaptation gain Q of the ablation's adaptive-law rows)."""
    over = dict(overrides or {})
    argv = ["arm-testbed", "run", "--scenario", scenario]
    if controller is not None:
        spec = getattr(controller, "spec", None)
        argv += ["--controller", spec if spec else _rel(controller)]
    if controller_params is not None:
        argv += ["--controller-params", _rel(controller_params)]
    for key, flag in FLAGS:
        if key in over:
            v = over.pop(key)
            argv += [flag, f"{v:g}" if isinstance(v, float) else str(v)]
    if over.pop("paper_sign", False):
        argv.append("--paper-sign")
    if over:
        return None
    argv += ["--seed", str(int(seed)), "--duration", f"{duration_s:g}"]
    if settled_from_s is not None and settled_from_s != 10.0:
        argv += ["--settled-from", f"{settled_from_s:g}"]
    return shlex.join(argv)


def disturbance_flags(line: str | None, spec: str | None, params=None) -> str | None:
    """A run line with the command's ``--disturbance spec`` (and ``--disturbance-params
    params``) where it had them (a scenario's own ``[disturbance] plugin`` is in ``--scenario``
    already)."""
    if line is None or spec is None:
        return line
    line += f" --disturbance {shlex.quote(str(spec))}"
    return line if params is None else f"{line} --disturbance-params {shlex.quote(str(params))}"


def extremes(episodes: list[dict], key: str = "x_final") -> tuple[dict, dict] | None:
    """(worst, best) of ``episodes`` (dicts holding ``key``) by ``key``, smaller better; a
    failed episode (``failed`` true, or ``key`` None/non-finite) is the worst. None when
    there is no episode."""
    if not episodes:
        return None

    def score(e: dict) -> float:
        v = e.get(key)
        if e.get("failed") or v is None or not math.isfinite(v):
            return math.inf
        return float(v)

    ranked = sorted(episodes, key=score)
    return ranked[-1], ranked[0]


def describe(label: str, e: dict, key: str = "x_final") -> str:
    """One line: which episode, its metric, and its run line (or why there is none)."""
    v = e.get(key)
    value = "failed" if e.get("failed") or v is None else f"{key} {v:.3g}"
    line = e.get("run")
    how = f"`{line}`" if line else "no `run` line (an override `run` has no flag for)"
    return f"{label}: {e['row']}, seed {e['seed']} ({value}): {how}"
