"""What describes a run before it runs: :class:`RunInfo`, written once into the run's log
(metadata ``arm_testbed.run``) and its ``--json``, and read back from logs of any age."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

from arm_testbed import paths

#: Gain verdict of a run whose controller has no gains to check (a Gymnasium agent).
NOT_APPLICABLE = "not_applicable"


@dataclass(frozen=True)
class RunInfo:
    """The keys of ``run --json`` that describe the run (before it runs).

    Attributes
    ----------
    scenario : str
        The scenario's name.
    controller : str or None
        The controller file (a portable path), or a plug-in's spec.
    kind : str
        The law's kind (``composite``, ``dobc``, ``nn``, ``plugin``, ``gymnasium``, ...).
    seed : int
        The run's seed.
    duration_s, physics_dt, control_dt : float or None
        Horizon, physics step Δt and control period T_c (s).
    backend : str or None
        ``mujoco`` or ``ode``.
    torque_limit : float or None
        ρ (N·m).
    gain_verdict : str or None
        The gain checker's verdict (``verified``, ``rejected``, ...).
    gains_unverified : bool
        The run was allowed with gains the checker rejects.
    plugin : dict or None
        Which plug-in code ran (spec, sha256, source_path, params_file); additive.
    sweep_log : str or None
        The sweep episode log's name; additive.
    disturbance : dict or None
        A disturbance plug-in's record; additive.
    randomize : dict or None
        The distributions of the true plant (model/randomize.py), as JSON; additive.
    randomized : dict or None
        Per randomised parameter, its ``design`` and ``drawn`` values for this seed; additive.
    """

    scenario: str
    controller: str | None
    kind: str
    seed: int
    duration_s: float | None = None
    physics_dt: float | None = None
    control_dt: float | None = None
    backend: str | None = None
    torque_limit: float | None = None
    gain_verdict: str | None = None
    gains_unverified: bool = False
    plugin: dict | None = None
    sweep_log: str | None = None
    disturbance: dict | None = None
    randomize: dict | None = None
    randomized: dict | None = None

    def as_dict(self) -> dict:
        """The JSON object (``plugin``, ``sweep_log``, ``disturbance``, ``randomize`` and
        ``randomized`` only where set)."""
        d = dataclasses.asdict(self)
        for key in ("plugin", "sweep_log", "disturbance", "randomize", "randomized"):
            if d[key] is None:
                del d[key]
        return d

    @classmethod
    def of(cls, setup, verdict: dict, *, controller: str | None = None,
           kind: str | None = None, sweep_log: str | None = None) -> RunInfo:
        """The run's info from its :class:`~arm_testbed.harness.setup.Setup`.

        Parameters
        ----------
        setup : Setup
        verdict : dict
            :func:`arm_testbed.synthesis.gainguard.require_verified`'s answer (``verdict``).
        controller, kind : str, optional
            Instead of the law's file and kind (a Gymnasium agent).
        sweep_log : str, optional
            The sweep episode log's name.
        """
        sc, params = setup.scenario, setup.params
        spec = sc.randomize
        drawn = None
        if spec is not None:
            from arm_testbed.model.randomize import true_plant

            drawn = true_plant(spec, sc, setup.seed)[1]
        return cls(
            scenario=sc.name,
            controller=controller if controller is not None else paths.portable(params.path),
            kind=kind if kind is not None else params.kind, seed=setup.seed,
            duration_s=setup.duration_s, physics_dt=sc.physics_dt_s,
            control_dt=setup.period_s, backend=sc.backend,
            torque_limit=sc.system.torque_limit, gain_verdict=verdict["verdict"],
            gains_unverified=verdict["verdict"] == "rejected",
            plugin=setup.law.provenance(), sweep_log=sweep_log,
            disturbance=setup.disturbance.record() if setup.disturbance is not None else None,
            randomize=spec.as_dict() if spec is not None else None, randomized=drawn)


@dataclass(frozen=True)
class LoggedRun:
    """What a log says about its run, from its reproduction record (``arm_testbed.run``
    record, preferred) and its run info (logs written before either existed: the defaults).

    Attributes
    ----------
    scenario, controller : str
        The scenario's name and the controller's file (``""`` when the log has neither).
    seed : str or int
        The run's seed (``""`` unknown).
    torque_limit : float or None
        ρ (N·m); None when the log does not say.
    arm : bool
        The run stepped the MuJoCo arm.
    """

    scenario: str
    controller: str
    seed: object
    torque_limit: float | None
    arm: bool

    @classmethod
    def read(cls, record: dict | None, run_info: dict | None) -> LoggedRun:
        """From a log's record and run info (either may be missing or empty)."""
        rec, info = record or {}, run_info or {}
        rho = rec.get("torque_limit", info.get("torque_limit"))
        return cls(scenario=rec.get("scenario_name", info.get("scenario", "")),
                   controller=rec.get("controller_path", info.get("controller", "")),
                   seed=rec.get("seed", info.get("seed", "")),
                   torque_limit=None if rho is None else float(rho),
                   arm=bool(rec.get("mode_table_toml", "")) or info.get("backend") == "mujoco")

    def rho(self, default: float = math.inf) -> float:
        """ρ (N·m), or ``default`` when the log does not say."""
        return default if self.torque_limit is None else self.torque_limit

    @property
    def title(self) -> str:
        """``<scenario> — <controller file name>, seed <N>`` (the figures' title)."""
        return f"{self.scenario} — {Path(self.controller).name}, seed {self.seed}"
