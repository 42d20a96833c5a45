"""Does the network pay for itself on the arm? The measurement behind scenarios/example2_cogging.toml
(controllers/README.md, "The cogging design").

Every network runs beside DOBC alone (the same gains, observer fed sat(u)) on the same seeds
(spawned from ``--seed`` like the ablation's) and the same plant; only the unknown torque f(x)
(model/disturbance.py) and the network (layout, law, μ, Q) change. Per seed the ratio
network / DOBC of x_final (mean ‖x‖ over the last 5 s, rad) and of the settled peak (max ‖x‖
for t ≥ 10 s) is taken, then its mean and min–max over the seeds; x_rms (the transient) is
shown as the largest |ratio − 1|. ``resid`` is the RMS over t ≥ 10 s of the matched residual
(d0 + f) − (d̂0 + θ̂ᵀξ) (N·m): what the observer and the network leave of the lumped torque
together (the observer error d0 − d̂0 alone counts the network's share as an error).

    uv run python -m arm_testbed.experiments.cogging_study [--table torques|setpoint|realistic]
        [--episodes 4] [--duration 70] [--seed 1]

``torques``: the networks over cogging amplitudes, periods and phases, friction, and Example 2's
own f; ``setpoint``: the set-point centre's width, Q and μ on example2_cogging; ``realistic``:
the networks on example2_realistic's arm (encoder, delays, motor lag, joint friction) with
example2_cogging's torque. The grids are this study's choice (not the paper's numbers).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys

import numpy as np

from arm_testbed import paths
from arm_testbed.control.params import ControllerParams, RBFLayout
from arm_testbed.harness.setup import load_setup, resolve_controller
from arm_testbed.model import scenario
from arm_testbed.model.disturbance import Nonlinearity
from arm_testbed.model.scenario import Scenario
from arm_testbed.sim.episode import run_episode
from arm_testbed.sim.metrics import SETTLED_FROM_S
from arm_testbed.sim.montecarlo import episode_seeds

SCENARIO = "example2_cogging"
#: (label, f kind, parameters in model/disturbance.py PARAMETRIC order)
TORQUES: tuple[tuple[str, str, tuple[float, ...]], ...] = (
    *((f"cogging {a:g} N·m, {n:g}/rev, phase {p:g}", "cogging", (a, n, p))
      for a in (0.05, 0.1, 0.2) for n in (6.0, 20.0, 60.0) for p in (0.0, 1.0)),
    ("cogging 0.1 N·m, 60/rev, phase π/2", "cogging", (0.1, 60.0, math.pi / 2)),
    ("cogging 0.1 N·m, 60/rev, phase π", "cogging", (0.1, 60.0, math.pi)),
    ("friction 0.1 N·m, v = 0.01 rad/s", "friction", (0.1, 0.01)),
    ("friction 0.3 N·m, v = 0.01 rad/s", "friction", (0.3, 0.01)),
    ("Example 2: x1 sin x2", "x1_sin_x2", ()),
    ("offset: 1 N·m sin x1", "sin_x1", ()),
)
#: (label, controller file, replaced ControllerParams fields: rbf as (centres, width, normalize))
NETWORKS: tuple[tuple[str, str, dict], ...] = (
    ("Example-2 network (5×5, σ 0.5, σ-law μ 2)", "example2_design.toml", {}),
    ("shape-matched (77 along x1, σ-law μ 2)", "example2_cogging_shaped.toml", {}),
    ("set-point centre (σ 0.01, no leakage, Q 0.01)", "example2_cogging_design.toml", {}),
)
#: The set-point centre's parameters tried on example2_cogging: (width σ, Q, μ); μ = 0 is the
#: leakage-free (Theorem-4) law, μ > 0 the σ-law.
SETPOINT = tuple((s, q, 0.0) for s in (0.01, 0.02, 0.05, 0.1)
                 for q in (0.001, 0.003, 0.01, 0.03, 0.1)) \
    + ((0.01, 0.01, 0.001), (0.01, 0.01, 0.01), (0.01, 0.01, 2.0))


def with_torque(sc: Scenario, kind: str, params: tuple[float, ...]) -> Scenario:
    f = Nonlinearity(kind, tuple(params))
    return dataclasses.replace(sc, disturbances=dataclasses.replace(sc.disturbances, f=f))


def controller(sc: Scenario, file: str, kind: str = "composite", **fields) -> ControllerParams:
    p = resolve_controller(sc, paths.CONTROLLERS / file,
                           {"kind": kind, "observer_input": "applied"})
    if "rbf" in fields:
        centres, width, normalize = fields.pop("rbf")
        fields["rbf"] = RBFLayout(np.asarray(centres, dtype=float), float(width), normalize)
    if "Q" in fields:
        size = fields["rbf"].size if "rbf" in fields else p.rbf.size
        fields["Q"] = float(fields["Q"]) * np.eye(size)
    if fields.get("mu") == 0.0:
        fields["adaptive_law"] = "theorem4"
    elif "mu" in fields:
        fields["adaptive_law"] = "theorem2"
    return dataclasses.replace(p, **fields) if fields else p


def measure(sc: Scenario, params: ControllerParams, seeds: list[int], duration_s: float
            ) -> dict[str, np.ndarray]:
    """Per seed: x_rms, x_final, x_peak_settled, the settled matched residual RMS."""
    out: dict[str, list[float]] = {"x_rms": [], "x_final": [], "x_peak_settled": [], "resid": []}
    for s in seeds:
        r = run_episode(sc, params, seed=s, duration_s=duration_s, keep_columns=True)
        if r.stop_reason is not None:
            raise RuntimeError(f"seed {s}: episode stopped ({r.stop_reason})")
        c, m = r.columns, r.metrics
        late = c["t"] >= SETTLED_FROM_S
        resid = (c["d0"] + c["f"] - c["d0_hat"] - c["nn"])[late]
        for k in ("x_rms", "x_final", "x_peak_settled"):
            out[k].append(float(m[k]))
        out["resid"].append(float(np.sqrt(np.mean(resid**2))))
    return {k: np.array(v) for k, v in out.items()}


def _ratio(a: np.ndarray, b: np.ndarray) -> str:
    r = a / b
    return f"{r.mean():.3g} ({r.min():.3g}–{r.max():.3g})"


def _row(label: str, net: str, m: dict, base: dict) -> str:
    dx = float(np.max(np.abs(m["x_rms"] / base["x_rms"] - 1.0)))
    return (f"| {label} | {net} | {m['x_final'].mean():.2g} | {_ratio(m['x_final'], base['x_final'])}"
            f" | {_ratio(m['x_peak_settled'], base['x_peak_settled'])} | {dx:.1e}"
            f" | {m['resid'].mean():.2g} |")


HEAD = ("| f(x) | network | x_final (rad) | x_final / DOBC | settled peak / DOBC "
        "| max \\|x_rms / DOBC − 1\\| | resid (N·m) |\n|---|---|---|---|---|---|---|")


def torques_table(episodes: int, duration_s: float, seed: int, out=print,
                  base: str = SCENARIO, torques=TORQUES) -> None:
    base_sc, _ = load_setup(base, None)
    seeds = episode_seeds(seed, episodes)
    out(HEAD)
    for label, kind, fp in torques:
        sc = with_torque(base_sc, kind, fp)
        dobc = measure(sc, controller(sc, "example2_cogging_design.toml", "dobc"), seeds,
                       duration_s)
        out(_row(label, "DOBC, no network", dobc, dobc))
        for net, file, fields in NETWORKS:
            out(_row(label, net, measure(sc, controller(sc, file, **dict(fields)), seeds,
                                         duration_s), dobc))


def realistic_table(episodes: int, duration_s: float, seed: int, out=print) -> None:
    """example2_cogging's torque on example2_realistic's arm (4096-count encoder, delays, motor
    lag, MuJoCo frictionloss 0.05 N·m, a delayed mode detector)."""
    f = scenario.load(SCENARIO).disturbances.f
    torques_table(episodes, duration_s, seed, out, base="example2_realistic",
                  torques=((f"{SCENARIO}'s cogging on example2_realistic", f.kind, f.params),))


def setpoint_table(episodes: int, duration_s: float, seed: int, out=print) -> None:
    sc, _ = load_setup(SCENARIO, None)
    seeds = episode_seeds(seed, episodes)
    dobc = measure(sc, controller(sc, "example2_cogging_design.toml", "dobc"), seeds, duration_s)
    out(HEAD)
    out(_row("example2_cogging", "DOBC, no network", dobc, dobc))
    for width, q, mu in SETPOINT:
        p = controller(sc, "example2_cogging_design.toml", rbf=([[0.0, 0.0]], width, False),
                       Q=q, mu=mu)
        law = "no leakage" if mu == 0.0 else f"σ-law μ {mu:g}"
        out(_row("example2_cogging", f"one centre σ {width:g}, Q {q:g}, {law}",
                 measure(sc, p, seeds, duration_s), dobc))


TABLES = {"torques": torques_table, "setpoint": setpoint_table, "realistic": realistic_table}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--table", choices=tuple(TABLES), default="torques")
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--duration", type=float, default=70.0)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    print(f"{a.table}: {a.episodes} seeds spawned from {a.seed}, {a.duration:g} s each; "
          f"ratios per seed, mean (min–max)\n")
    TABLES[a.table](a.episodes, a.duration, a.seed, out=lambda s: print(s, flush=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
