"""A run's setup, resolved once from user input: the scenario, the control law (the built-in
composite law or a plug-in), the seed, the horizon and the command-line overrides."""

from __future__ import annotations

import math
import secrets
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import ClassVar

from arm_testbed import paths
from arm_testbed.control.params import ControllerParams
from arm_testbed.control.resolve import resolve_controller
from arm_testbed.errors import InputError
from arm_testbed.model import scenario
from arm_testbed.model.scenario import Scenario


def load_setup(scenario_arg: str | Path, controller, overrides: dict | None = None,
               controller_params: Path | None = None) -> tuple[Scenario, ControllerParams]:
    """The scenario and its controller.

    Parameters
    ----------
    scenario_arg : str or Path
        A shipped scenario's name or a scenario TOML path.
    controller, overrides, controller_params
        As :func:`resolve_controller` takes them.

    Returns
    -------
    (Scenario, ControllerParams or PluginSpec)
    """
    sc = scenario.load(scenario_arg)
    return sc, resolve_controller(sc, controller, overrides, controller_params)


@dataclass(frozen=True)
class BuiltinLaw:
    """The built-in composite law (compiled into the episode kernel), from a controller TOML."""

    params: ControllerParams
    is_plugin: ClassVar[bool] = False

    @property
    def period_s(self) -> float:
        """Control period T_c (s)."""
        return self.params.period_s

    def settings(self, sc: Scenario) -> ControllerParams:
        """The ControllerParams the episode runs under (the kernel's bundles, the columns).

        Parameters
        ----------
        sc : Scenario
            The scenario (unused: the built-in law's file is its own settings).
        """
        return self.params

    def make(self) -> ControllerParams:
        """What the episode runs: the compiled law is built by the kernel from these gains."""
        return self.params

    def certificate(self, torque_limit: float):
        """(P1 (s, n, n), c (s,)) of the certified invariant ellipsoids ε(P1i, c_i), or None.

        Parameters
        ----------
        torque_limit : float
            ρ (N·m).
        """
        from arm_testbed.synthesis.ellipsoid import certificate

        return certificate(self.params, torque_limit)

    def provenance(self) -> dict | None:
        """Which code ran, for the run's JSON and log: nothing beyond the controller file."""
        return None

    def identity(self) -> dict | None:
        """The sweep summary's additive ``plugin`` key: none for the built-in law."""
        return None


@dataclass(frozen=True)
class PluginLaw:
    """A Python controller (``file.py:Class``, ``module:Class``, a plug-in TOML or an object):
    its ``step`` runs between the kernel's compiled sensing and actuation stages."""

    params: object  # arm_testbed.control.plugin.PluginSpec
    is_plugin: ClassVar[bool] = True

    @property
    def period_s(self) -> float:
        """Control period T_c (s), read from a first instance."""
        return self.params.period_s

    def settings(self, sc: Scenario) -> ControllerParams:
        """The scenario's controller file with the plug-in's period: the episode's settings.

        Parameters
        ----------
        sc : Scenario
            The scenario whose controller file gives the kernel's bundles and the columns.
        """
        from arm_testbed.control.plugin import settings_params

        return settings_params(sc, self.params.period_s)

    def make(self):
        """A fresh controller instance for one episode (the API's ready object as it is)."""
        return self.params.make()

    def certificate(self, torque_limit: float):
        """None: a plug-in has no certificate."""
        return None

    def provenance(self) -> dict:
        """The run's additive ``plugin`` key: spec, file's SHA-256, source and params files
        (portable paths)."""
        from arm_testbed.telemetry.provenance import portable_spec

        p = self.params
        return {"spec": portable_spec(p.spec), "sha256": p.sha256,
                "source_path": paths.portable(p.source_path) or None,
                "params_file": paths.portable(p.params_path) or None}

    def identity(self) -> dict:
        """The sweep summary's additive ``plugin`` key (the spec as given)."""
        return {"spec": self.params.spec, "sha256": self.params.sha256}


ControlLaw = BuiltinLaw | PluginLaw


def law_of(params) -> ControlLaw:
    """The ControlLaw case of a resolved controller.

    Parameters
    ----------
    params : ControllerParams or PluginSpec
        As :func:`resolve_controller` returns it.

    Returns
    -------
    BuiltinLaw or PluginLaw
    """
    return BuiltinLaw(params) if isinstance(params, ControllerParams) else PluginLaw(params)


@dataclass(frozen=True)
class Setup:
    """Everything a run is resolved from, once.

    Attributes
    ----------
    scenario : Scenario
        The scenario as loaded (``Scenario.text`` holds its file's text).
    law : BuiltinLaw or PluginLaw
        The control law.
    seed : int
        The run's seed (the mode path's Generator).
    duration_s : float
        The horizon (s).
    overrides : dict
        The built-in law's overridden fields (empty for a plug-in).
    disturbance : DisturbanceSpec, optional
        A disturbance plug-in's loaded code (:mod:`arm_testbed.plant.disturbance_plugin`): a
        torque (N·m) added at the joint, unknown to the law.
    """

    scenario: Scenario
    law: ControlLaw
    seed: int
    duration_s: float
    overrides: dict = field(default_factory=dict)
    disturbance: object | None = None

    @property
    def params(self):
        """What the episode takes as its controller (ControllerParams or PluginSpec)."""
        return self.law.params

    @property
    def period_s(self) -> float:
        """Control period T_c (s)."""
        return self.law.period_s

    @property
    def n(self) -> int:
        """State width n (2 for the single-link arm: angle rad, rate rad/s)."""
        return self.scenario.system.n

    @property
    def m(self) -> int:
        """Input width m (1 for the single-link arm: the torque, N·m)."""
        return int(self.scenario.system.m)

    def settings(self) -> ControllerParams:
        """The ControllerParams the episode runs under (sizes, columns, kernel bundles)."""
        return self.law.settings(self.scenario)


def resolve(scenario_arg: Scenario | str | Path, controller=None, *,
            overrides: dict | None = None, controller_params: Path | None = None,
            seed: int | None = None, duration_s: float | None = None,
            randomize=None, disturbance=None) -> Setup:
    """The run's :class:`Setup` from user input.

    Parameters
    ----------
    scenario_arg : Scenario, str or Path
        A loaded scenario (used as it is, in-memory changes included), a shipped scenario's
        name or a scenario TOML path.
    controller, overrides, controller_params
        As :func:`resolve_controller` takes them.
    seed : int, optional
        Default the scenario's seed.
    duration_s : float, optional
        Horizon (s); default the scenario's ``duration_s``.
    randomize : Path, dict or RandomizeSpec, optional
        Distributions of the true plant (``--randomize FILE``): replace the scenario's
        ``[randomize]`` (:mod:`arm_testbed.model.randomize`).
    disturbance : DisturbanceSpec, optional
        A disturbance plug-in loaded from ``--disturbance``: replaces the scenario's
        ``[disturbance] plugin`` (which is then not imported).
    """
    sc = scenario_arg if isinstance(scenario_arg, Scenario) else scenario.load(scenario_arg)
    if randomize is not None:
        from arm_testbed.model.randomize import from_dict

        sc = scenario.with_randomize(sc, from_dict(randomize))
    params = resolve_controller(sc, controller, overrides, controller_params)
    return Setup(sc, law_of(params), sc.seed if seed is None else int(seed),
                 sc.duration_s if duration_s is None else float(duration_s),
                 dict(overrides or {}),
                 disturbance if disturbance is not None else scenario_disturbance(sc))


def scenario_disturbance(sc: Scenario):
    """The disturbance plug-in the scenario names (``[disturbance] plugin``), loaded: its code
    is imported because the scenario names it; None without one."""
    if sc.disturbance_plugin is None:
        return None
    from arm_testbed.plant.disturbance_plugin import load_disturbance

    return load_disturbance(*sc.disturbance_plugin)


def disturbance_from_args(args):
    """The ``--disturbance`` plug-in (with ``--disturbance-params``), loaded (imported) because
    the user named it; None without the flag (InputError for --disturbance-params alone)."""
    spec = getattr(args, "disturbance", None)
    if spec is None:
        if getattr(args, "disturbance_params", None) is not None:
            raise InputError("--disturbance-params", None, "needs --disturbance")
        return None
    from arm_testbed.plant.disturbance_plugin import load_disturbance

    return load_disturbance(spec, args.disturbance_params)


def command_disturbance(sc: Scenario, args):
    """The disturbance plug-in of a command's episodes: ``--disturbance`` when given, else the
    scenario's ``[disturbance] plugin`` (the user named that scenario), else None."""
    given = disturbance_from_args(args)
    return given if given is not None else scenario_disturbance(sc)


def require_ticks(setup: Setup, from_cli: bool) -> None:
    """Raise InputError when the horizon is shorter than one control period (no tick).

    Parameters
    ----------
    setup : Setup
    from_cli : bool
        The horizon came from ``--duration`` (named so in the message), else from the scenario.
    """
    duration, period = setup.duration_s, setup.period_s
    if math.floor(duration / period + 1e-9) < 1:  # the episode's tick count
        raise InputError(*(("command line", "--duration") if from_cli
                           else (str(setup.scenario.path), "scenario.duration_s")),
                         f"horizon {duration:g} s is shorter than one control period "
                         f"({period:g} s): the run would have no tick")


def run_name(sc: Scenario, params, seed: int, name: str | None) -> str:
    """The run's output name.

    Parameters
    ----------
    sc : Scenario
    params : ControllerParams or PluginSpec
        Its file's stem names the run.
    seed : int
    name : str or None
        The name given (returned as it is).

    Returns
    -------
    str
        ``name``, or the default ``<scenario>_<controller>_seed<N>_<UTC time>_<4 hex>``: the
        random suffix (not from the run's Generator) keeps runs started in the same second
        apart; the claim (RunOutputs.claim) settles what a suffix alone cannot.
    """
    if name:
        return name
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
    stem = params.path.stem if params.path else "controller"
    return f"{sc.name}_{stem}_seed{seed}_{stamp}_{secrets.token_hex(2)}"
