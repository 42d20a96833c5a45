"""Does the run stay in its certified set? Boundary starts and searched worst mode paths.

The set ε(X⁻¹, 1) in z = (x, e_ω) (e_ω = ω − ω̂; arm_testbed.synthesis.invariant_set) is
certified for every mode path, in continuous time, for the linear model with its sectors. Here
it is tested on the plant the testbed runs (MuJoCo arm, 1 kHz zero-order hold):

- **initial states on the boundary**: e(0) uniform in the ball ‖e‖ ≤ ‖ω(0)‖ of the scenario
  (the compensation bound d̄0 assumes ‖ω(0)‖ no larger, and ω̂(0) = 0 so e_ω(0) = ω(0)), a
  uniform direction d for x, and x(0) = t·d with z(0)ᵀX⁻¹z(0) = 1 exactly (a quadratic in t);
  the initial mode drawn too;
- **worst mode paths by search**: per start, ``paths`` random paths (switches with uniform
  times on [0, T], modes uniform among the other ones), then ``refine`` rounds of greedy local
  search on the worst: one switch time moved by a Gaussian step, or one mode changed, kept when
  it raises the peak;
- the measure: the peak of V(z) = zᵀX⁻¹z over every control tick (1 is the boundary). The
  certificate allows none above 1 (``left_fraction``: starts
  whose peak exceeds 1 + :data:`LEFT_TOL`); the sampled, MuJoCo-modelled loop may overshoot, and the
  excess ``max_V − 1`` is what this measures. ``in_set_after`` is V at the last tick.

    uv run python -m arm_testbed.experiments.certified_set [--controller FILE] [--starts 8]
        [--paths 4] [--refine 4] [--duration 5] [--seed 1]

All draws come from one numpy Generator seeded by ``--seed``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

from arm_testbed import paths
from arm_testbed.harness.setup import load_setup
from arm_testbed.model import markov
from arm_testbed.sim.episode import Exogenous, run_episode
from arm_testbed.synthesis.ellipsoid import certified_set_X

CONTROLLER = paths.CONTROLLERS / "example2_certified.toml"
#: V above 1 + this counts as having left the set (round-off of V(z(0)) = 1 is ~1e-16).
LEFT_TOL = 1e-9


def boundary_start(Xinv: np.ndarray, n: int, e_radius: float,
                   rng: np.random.Generator) -> np.ndarray:
    """z(0) with z(0)ᵀ X⁻¹ z(0) = 1, ‖e(0)‖ ≤ e_radius (module docstring)."""
    m = Xinv.shape[0]
    while True:
        e = rng.standard_normal(m - n)
        e *= e_radius * rng.uniform() ** (1.0 / (m - n)) / np.linalg.norm(e)
        d = rng.standard_normal(n)
        d /= np.linalg.norm(d)
        a = float(d @ Xinv[:n, :n] @ d)
        b = float(d @ Xinv[:n, n:] @ e)
        c = float(e @ Xinv[n:, n:] @ e)
        if c < 1.0:
            t = (-b + math.sqrt(b * b + a * (1.0 - c))) / a
            return np.concatenate([t * d, e])


def random_path(s: int, duration_s: float, switches: int,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(times, modes) with times[0] = 0, ``switches`` switch times uniform on (0, T)."""
    times = np.concatenate([[0.0], np.sort(rng.uniform(0.0, duration_s, switches))])
    modes = [int(rng.integers(s))]
    for _ in range(switches):
        modes.append(int((modes[-1] + rng.integers(1, s)) % s))
    return times, np.array(modes, dtype=np.int64)


def perturb(times: np.ndarray, modes: np.ndarray, s: int, duration_s: float,
            rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One local move: a switch time shifted (σ = T/10), or one segment's mode changed."""
    times, modes = times.copy(), modes.copy()
    if len(times) > 1 and rng.uniform() < 0.5:
        k = int(rng.integers(1, len(times)))
        times[k] = float(np.clip(times[k] + rng.normal(0.0, duration_s / 10), 1e-3,
                                 duration_s - 1e-3))
        order = np.argsort(times[1:]) + 1
        times[1:], modes[1:] = times[order], modes[order]
    else:
        k = int(rng.integers(len(modes)))
        modes[k] = int((modes[k] + rng.integers(1, s)) % s)
    keep = [0] + [k for k in range(1, len(modes)) if modes[k] != modes[k - 1]]
    return times[keep], modes[keep]


def peak_V(sc, params, z0: np.ndarray, times: np.ndarray, modes: np.ndarray,
           Xinv: np.ndarray, duration_s: float) -> tuple[float, float]:
    """(max over ticks, last tick) of zᵀX⁻¹z for one episode from z0 on the given path."""
    n = sc.system.n
    system = dataclasses.replace(sc.system, x0=z0[:n].copy(), omega0=z0[n:].copy(),
                                 initial_mode=int(modes[0]))
    s2 = dataclasses.replace(sc, system=system)
    path = markov.ModePath(times=np.asarray(times, dtype=float), modes=np.asarray(modes))
    exo = Exogenous(seed=0, generator=np.zeros((system.s, system.s)), rates_drawn=False,
                    path=path)
    state = {"max": 0.0, "last": math.nan}

    def on_block(_res, cols) -> None:
        z = np.hstack([cols["x"], cols["omega"] - cols["omega_hat"]])
        v = np.einsum("ka,ab,kb->k", z, Xinv, z)
        state["max"] = max(state["max"], float(np.max(v)) if len(v) else 0.0)
        if len(v):
            state["last"] = float(v[-1])

    run_episode(s2, params, duration_s=duration_s, exogenous=exo, on_block=on_block)
    return state["max"], state["last"]


def adversarial(controller: str | Path = CONTROLLER, *, scenario: str = "example2",
                starts: int = 8, paths_per_start: int = 4, refine: int = 4,
                switches: int = 6, duration_s: float = 5.0, seed: int = 1) -> dict:
    """The search of the module docstring; returns the worst V over everything tried and one
    row per start (its z(0), worst path's switch count, peak V, V at the end)."""
    sc, params = load_setup(scenario, Path(controller))
    X = certified_set_X(params)
    if X is None:
        raise ValueError(f"{controller}: the file carries no certified set "
                         "([provenance.certified_set], from synth --contain-x0/--contain)")
    Xinv = np.linalg.inv(0.5 * (X + X.T))
    rng = np.random.default_rng(seed)
    sy = sc.system
    radius = float(np.linalg.norm(sy.omega0))
    rows = []
    for _ in range(starts):
        z0 = boundary_start(Xinv, sy.n, radius, rng)
        best = None
        for _ in range(paths_per_start):
            t, m = random_path(sy.s, duration_s, int(rng.integers(0, switches + 1)), rng)
            v = peak_V(sc, params, z0, t, m, Xinv, duration_s)
            if best is None or v[0] > best[0][0]:
                best = (v, t, m)
        for _ in range(refine):
            t, m = perturb(best[1], best[2], sy.s, duration_s, rng)
            v = peak_V(sc, params, z0, t, m, Xinv, duration_s)
            if v[0] > best[0][0]:
                best = (v, t, m)
        rows.append({"z0": z0.tolist(), "V0": float(z0 @ Xinv @ z0), "switches":
                     len(best[1]) - 1, "switch_times": best[1][1:].tolist(),
                     "modes": (best[2] + 1).tolist(), "max_V": best[0][0],
                     "V_end": best[0][1]})
    worst = max(r["max_V"] for r in rows)
    return {"controller": str(controller), "starts": starts, "paths_per_start":
            paths_per_start, "refine": refine, "duration_s": duration_s, "seed": seed,
            "episodes": starts * (paths_per_start + refine), "max_V": worst,
            "excess_over_boundary": worst - 1.0,
            "left_fraction": float(np.mean([r["max_V"] > 1.0 + LEFT_TOL for r in rows])),
            "rows": rows}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--controller", default=str(CONTROLLER))
    p.add_argument("--starts", type=int, default=8)
    p.add_argument("--paths", type=int, default=4)
    p.add_argument("--refine", type=int, default=4)
    p.add_argument("--duration", type=float, default=5.0)
    p.add_argument("--seed", type=int, default=1)
    a = p.parse_args(argv)
    out = adversarial(a.controller, starts=a.starts, paths_per_start=a.paths, refine=a.refine,
                      duration_s=a.duration, seed=a.seed)
    json.dump({k: v for k, v in out.items() if k != "rows"}, sys.stdout)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
