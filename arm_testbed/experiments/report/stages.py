"""What the reproduction report computes, as typed results: the gain verdicts, the Example-2
and Example-1 runs, the Monte Carlo sweep, the ablation, the realistic-against-ideal
comparison, the network variants (`example2_offset`, `example2_cogging`) and the robustness
study. Nothing here writes text; :mod:`.render` and :mod:`.readme` do."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from arm_testbed import interrupt, paths
from arm_testbed.experiments.ablation import ablate
from arm_testbed.harness.setup import load_setup
from arm_testbed.model.disturbance import Signal
from arm_testbed.sim.episode import run_episode
from arm_testbed.sim.metrics import episode_metrics
from arm_testbed.sim.montecarlo import sweep
from arm_testbed.synthesis import gainguard

#: The gain files checked, with the scenario each is checked on.
GAIN_FILES = (("paper_eq53.toml", "example2"), ("example2_thm4.toml", "example2"),
              ("example2_design.toml", "example2"), ("paper_eq49.toml", "example1"),
              ("paper_eq50.toml", "example1"), ("example1_thm4.toml", "example1"),
              ("example1_thm2.toml", "example1"))
#: Example 2's designs, side by side: (label, file); the first is the main job's.
DESIGNS2 = (("designed (`example2_design.toml`, the default)", "example2_design.toml"),
            ("feasibility point (`example2_thm4.toml`)", "example2_thm4.toml"),
            ("paper's printed gains, eq. (53), correct sign", "paper_eq53.toml"))
#: Example 1's designs.
DESIGNS1 = ("example1_thm4.toml", "example1_thm2.toml")
#: The realistic-against-ideal comparison: (scenario, controller file, controller's label).
REALISTIC = (("example2", "example2_thm4.toml", "feasibility"),
             ("example2_realistic", "example2_thm4.toml", "feasibility"),
             ("example2", "example2_design.toml", "designed"),
             ("example2_realistic", "example2_design.toml", "designed"))


@dataclass(frozen=True)
class Horizons:
    """The report's sizes: None is the scenario's own horizon (70 s for Example 2)."""

    example2_s: float | None = None
    example1_s: float | None = None
    sweep_episodes: int = 20
    ablation_episodes: int = 8
    robustness_s: float = 30.0
    robustness_episodes: int = 4
    #: The robustness study's imperfections and controllers: None for all of them; the quick
    #: report keeps the first imperfection and the two built-in controllers.
    robustness_imperfections: int | None = None
    robustness_controllers: tuple[str, ...] | None = None

    @classmethod
    def quick(cls) -> Horizons:
        return cls(example2_s=5.0, example1_s=3.0, sweep_episodes=4, ablation_episodes=2,
                   robustness_s=3.0, robustness_episodes=1, robustness_imperfections=1,
                   robustness_controllers=("composite", "DOBC"))


@dataclass(frozen=True)
class GainVerdict:
    """The checker's verdict on one shipped gain file."""

    file: str
    scenario: str
    K: np.ndarray
    L: np.ndarray
    verdict: str
    certified_gamma: float | None
    reason: str


@dataclass(frozen=True)
class DesignRun:
    """One Example-2 episode of a design: its streamed metrics (as `run --json` prints them)
    and its certificate (decay rates in 1/s, ellipsoid levels)."""

    label: str
    file: str
    seed: int
    duration_s: float
    stop_reason: str | None
    metrics: dict[str, Any]
    certificate: dict[str, Any]
    columns: dict[str, np.ndarray] = field(repr=False)
    K: np.ndarray = field(repr=False)
    P1: np.ndarray = field(repr=False)
    certified_set: Any = field(repr=False)  # the saturation-aware set, or None


@dataclass(frozen=True)
class Example2:
    runs: tuple[DesignRun, ...]
    torque_limit: float
    x0: np.ndarray


@dataclass(frozen=True)
class Example1Run:
    file: str
    label: str  # "without disturbances" / "with disturbances"
    metrics: dict[str, Any]
    stop_reason: str | None
    columns: dict[str, np.ndarray] = field(repr=False)


@dataclass(frozen=True)
class Example1:
    paper_torque_limit: float
    torque_limit: float
    omega0: list[float]
    runs: tuple[Example1Run, ...]


@dataclass(frozen=True)
class MonteCarlo:
    episodes: int
    summary: dict[str, Any]
    sweep: Any = field(repr=False)  # the SweepResult: the figure's band


@dataclass(frozen=True)
class Ablation:
    episodes: int
    duration_s: float
    table: list[dict]
    scenario: str = "example2"
    row_set: str = "components"

    @property
    def seeds(self) -> list[int]:
        """The episode seeds, the same in every row (as `run --seed` takes them)."""
        return [e["seed"] for e in self.table[0]["per_episode"]] if self.table else []


@dataclass(frozen=True)
class Robustness:
    """`arm-testbed robustness` on `example2` (seed 1): the study's JSON-ready result."""

    episodes: int
    duration_s: float
    result: dict[str, Any]


@dataclass(frozen=True)
class RealisticRun:
    """One cell of the realistic-against-ideal comparison (`run --scenario S --controller C`,
    the scenario's seed and horizon)."""

    scenario: str
    controller: str
    controller_kind: str
    seed: int
    duration_s: float
    x_final: float
    saturation_fraction: float
    switches: int


def _stage(log, text: str) -> None:
    """Say which stage the report is in (stderr) and name it as the phase: a signal's message
    says where it stopped."""
    log(text)
    interrupt.enter_phase(text.removeprefix("report: "))


def certificate(sc, params) -> dict:
    """Decay rates (−max real part over the modes, 1/s) and the certified ellipsoids of a gain
    set."""
    from arm_testbed.synthesis import ellipsoid
    from arm_testbed.synthesis.lmi import hurwitz_report

    h = hurwitz_report(sc.system, params.K, params.L)
    lv = ellipsoid.levels(params.K, params.P1, sc.system.torque_limit)
    return {
        "observer_decay": -max(float(e.real.max()) for e in h["observer_eig"]),
        "closed_loop_decay": -max(float(e.real.max()) for e in h["closed_loop_eig"]),
        "levels": [float(c) for c in lv],
        "x0_in_certified_set": bool(ellipsoid.inside(sc.system.x0, sc.system.initial_mode,
                                                     params.P1, lv)),
    }


def gain_verdicts() -> list[GainVerdict]:
    """The checker on every shipped gain file of :data:`GAIN_FILES`."""
    out = []
    for f, scen in GAIN_FILES:
        sc, params = load_setup(scen, paths.CONTROLLERS / f)
        v = gainguard.verdict(sc, params)
        out.append(GainVerdict(f, scen, np.asarray(params.K), np.asarray(params.L),
                               v["verdict"], v.get("certified_gamma"),
                               v["reasons"][0] if v["reasons"] else ""))
    return out


def example2(duration_s: float | None) -> Example2:
    """Each design of :data:`DESIGNS2` on `example2` (the scenario's seed; its horizon unless
    ``duration_s``)."""
    from arm_testbed.synthesis.ellipsoid import certified_set_X

    runs = []
    for label, f in DESIGNS2:
        sc, params = load_setup("example2", paths.CONTROLLERS / f)
        res = run_episode(sc, params, duration_s=duration_s, keep_columns=True)
        runs.append(DesignRun(label, f, res.seed, res.duration_s, res.stop_reason, res.metrics,
                              certificate(sc, params), res.columns, params.K, params.P1,
                              certified_set_X(params)))
    return Example2(tuple(runs), sc.system.torque_limit, sc.system.x0)


def example1(duration_s: float | None, paper_torque_limit: float) -> Example1:
    """Each design of :data:`DESIGNS1` on `example1` (ODE backend), without and with the
    disturbances."""
    sc1, _ = load_setup("example1", None)
    runs = []
    for f in DESIGNS1:
        sc, params = load_setup("example1", paths.CONTROLLERS / f)
        quiet = dataclasses.replace(
            sc, disturbances=dataclasses.replace(sc.disturbances, d1=Signal(), d2=Signal()),
            system=dataclasses.replace(sc.system, omega0=np.zeros(sc.system.r)))
        for label, s in (("without disturbances", quiet), ("with disturbances", sc)):
            res = run_episode(s, params, duration_s=duration_s, keep_columns=True)
            runs.append(Example1Run(f, label, episode_metrics(res.columns, s.system.torque_limit),
                                    res.stop_reason, res.columns))
    return Example1(paper_torque_limit, sc1.system.torque_limit, sc1.system.omega0.tolist(),
                    tuple(runs))


def monte_carlo(episodes: int, duration_s: float, workers: int | None) -> MonteCarlo:
    """The `example2` sweep (seed 1) with its default (designed) controller."""
    sw = sweep("example2", None, {}, episodes=episodes, seed=1, duration_s=duration_s,
               workers=workers)
    return MonteCarlo(episodes, sw.summary(), sw)


def ablation(episodes: int, duration_s: float, workers: int | None,
             scenario: str = "example2", row_set: str = "components") -> Ablation:
    """A row set of the ablation on ``scenario`` with its own controller (seed 1, the same
    seeds in every row): what `arm-testbed ablate --scenario S --rows R --episodes N` gives."""
    table = ablate(scenario, None, episodes=episodes, seed=1, duration_s=duration_s,
                   workers=workers, row_set=row_set)
    return Ablation(episodes, duration_s, table, scenario, row_set)


def robustness(z: Horizons, workers: int | None) -> Robustness:
    """The robustness study on `example2` (seed 1): what `arm-testbed robustness --episodes N
    --duration S` gives (the quick report: fewer cells, :class:`Horizons`)."""
    from arm_testbed.experiments import robustness as study

    imps = study.IMPERFECTIONS[:z.robustness_imperfections]
    labels = None if z.robustness_controllers is None else list(z.robustness_controllers)
    res = study.study("example2", None, episodes=z.robustness_episodes, seed=1,
                      duration_s=z.robustness_s, workers=workers, imperfections=imps,
                      labels=labels)
    return Robustness(z.robustness_episodes, z.robustness_s, res)


def realistic_vs_ideal(duration_s: float | None) -> list[RealisticRun]:
    """Each (scenario, controller) of :data:`REALISTIC`: the scenario's seed, its horizon
    unless ``duration_s``; what `run --scenario S --controller C` gives."""
    out = []
    for scen, f, kind in REALISTIC:
        sc, params = load_setup(scen, paths.CONTROLLERS / f)
        res = run_episode(sc, params, duration_s=duration_s)
        m = res.metrics
        out.append(RealisticRun(scen, f, kind, res.seed, res.duration_s, float(m["x_final"]),
                                float(m["saturation_fraction"]), int(m["mode_switches"])))
    return out


@dataclass(frozen=True)
class Report:
    """Everything `arm-testbed report` computes, before any of it is written."""

    quick: bool
    generated_utc: str
    versions: dict[str, str]
    claims: dict[str, Any]
    gains: list[GainVerdict]
    example2: Example2
    example1: Example1
    montecarlo: MonteCarlo
    ablation: Ablation
    realistic: list[RealisticRun]
    offset: Ablation  # `ablate --scenario example2_offset --rows network`
    cogging: Ablation  # `ablate --scenario example2_cogging --rows network-layout`
    robustness: Robustness


def compute(*, quick: bool = False, episodes: int = 20, workers: int | None = None,
            log=print) -> Report:
    """Run every stage of the report (``quick``: the short horizons of a smoke test)."""
    from datetime import UTC, datetime

    from arm_testbed.model.config import load_toml
    from arm_testbed.telemetry import provenance

    z = Horizons.quick() if quick else dataclasses.replace(Horizons(), sweep_episodes=episodes)
    claims = load_toml(paths.MODELS / "paper_claims.toml")
    _stage(log, "report: gain verdicts")
    gains = gain_verdicts()
    _stage(log, "report: example 2 runs")
    ex2 = example2(z.example2_s)
    _stage(log, "report: example 1 runs")
    ex1 = example1(z.example1_s, claims["example1"]["torque_limit"])
    _stage(log, f"report: sweep of {z.sweep_episodes} episodes")
    mc = monte_carlo(z.sweep_episodes, z.example2_s or 70.0, workers)
    _stage(log, f"report: ablation, {z.ablation_episodes} seeds per row")
    abl = ablation(z.ablation_episodes, z.example2_s or 70.0, workers)
    _stage(log, "report: realistic against ideal arm")
    real = realistic_vs_ideal(z.example2_s)
    horizon = z.example2_s or 70.0
    _stage(log, f"report: network rows on example2_offset, {z.ablation_episodes} seeds per row")
    offset = ablation(z.ablation_episodes, horizon, workers, "example2_offset", "network")
    _stage(log, f"report: network layouts on example2_cogging, {z.ablation_episodes} seeds "
                "per row")
    cogging = ablation(z.ablation_episodes, horizon, workers, "example2_cogging",
                       "network-layout")
    _stage(log, f"report: robustness study, {z.robustness_episodes} seeds per cell")
    rob = robustness(z, workers)
    return Report(quick, datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"), provenance.versions(),
                  claims, gains, ex2, ex1, mc, abl, real, offset, cogging, rob)
