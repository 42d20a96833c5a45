"""Shared plumbing of the commands that run episodes: loading a scenario with its controller,
applying command-line overrides, and naming output files."""

from __future__ import annotations

import dataclasses
import math
import secrets
from datetime import UTC, datetime
from pathlib import Path

from arm_testbed import paths
from arm_testbed.control.params import ControllerParams, load_controller
from arm_testbed.errors import InputError
from arm_testbed.flags.common import (  # noqa: F401  (the flags' types, by their old names)
    add_controller_args,
    add_scenario_args,
    positive_int,
)
from arm_testbed.flags.common import controller_arg as _controller_arg  # noqa: F401
from arm_testbed.flags.common import positive_float as _positive_float  # noqa: F401
from arm_testbed.flags.common import seed as _seed  # noqa: F401
from arm_testbed.model import scenario
from arm_testbed.model.scenario import Scenario


def overrides_from_args(args) -> dict:
    out = {}
    if getattr(args, "kind", None):
        out["kind"] = args.kind
    if getattr(args, "observer_input", None):
        out["observer_input"] = args.observer_input
    if getattr(args, "adaptive_law", None):
        out["adaptive_law"] = args.adaptive_law
    if getattr(args, "leakage", None) is not None:
        out["mu"] = float(args.leakage)
    if getattr(args, "paper_sign", False):
        out["paper_sign"] = True
    return out


def load_setup(scenario_arg: str, controller, overrides: dict | None = None,
               controller_params: Path | None = None) -> tuple[Scenario, ControllerParams]:
    """The scenario and its controller (see :func:`resolve_controller`)."""
    sc = scenario.load(scenario_arg)
    return sc, resolve_controller(sc, controller, overrides, controller_params)


def resolve_controller(sc: Scenario, controller, overrides: dict | None = None,
                       controller_params: Path | None = None):
    """The built-in law's ControllerParams (a controller TOML, default the scenario's), or for a
    plug-in (``file.py:Class``, ``module:Class``, a plug-in TOML, a PluginSpec or a ready
    controller object) a :class:`~arm_testbed.control.plugin.PluginSpec`."""
    from arm_testbed.control import plugin

    found = None
    if isinstance(controller, plugin.PluginSpec):
        found = controller
    elif isinstance(controller, ControllerParams):
        params = controller
        return dataclasses.replace(params, **overrides) if overrides else params
    elif controller is not None and not isinstance(controller, str | Path):
        found = plugin.from_instance(controller, sc.physics_dt_s)  # the API's ready object
    elif controller is not None and plugin.is_plugin_spec(str(controller)) \
            and not Path(controller).exists():
        found = plugin.load_plugin(str(controller), controller_params, physics_dt_s=sc.physics_dt_s)
    elif controller is not None and Path(controller).is_file() \
            and plugin.is_plugin_toml(Path(controller)):
        found = plugin.load_plugin_toml(Path(controller), controller_params,
                                        physics_dt_s=sc.physics_dt_s)
    if found is not None:
        _no_overrides(overrides)
        return found
    if controller_params is not None:
        raise InputError("--controller-params", None, "applies to a plug-in controller only "
                         "(--controller path/to/file.py:ClassName)")
    path = controller or sc.controller_path
    if path is None:
        raise InputError(str(sc.path), "scenario.controller",
                         "no controller file: give --controller or set scenario.controller")
    params = load_controller(Path(path), sc.system, sc.physics_dt_s)
    if overrides:
        params = dataclasses.replace(params, **overrides)
    return params


def _no_overrides(overrides: dict | None) -> None:
    flags = {"kind": "--kind", "observer_input": "--observer-input", "paper_sign": "--paper-sign"}
    for key in overrides or {}:
        raise InputError(flags.get(key, key), None, "applies to the built-in composite law only, "
                         "not to a plug-in controller")


def setup_from_args(args) -> tuple[Scenario, ControllerParams, int, float, dict]:
    """(scenario, controller, seed, duration, overrides) from the common flags."""
    overrides = overrides_from_args(args)
    sc, params = load_setup(args.scenario, args.controller, overrides,
                            getattr(args, "controller_params", None))
    seed = sc.seed if args.seed is None else args.seed
    from_cli = getattr(args, "duration", None) is not None
    duration = args.duration if from_cli else sc.duration_s
    if math.floor(duration / params.period_s + 1e-9) < 1:  # the episode's tick count
        raise InputError(*(("command line", "--duration") if from_cli
                           else (str(sc.path), "scenario.duration_s")),
                         f"horizon {duration:g} s is shorter than one control period "
                         f"({params.period_s:g} s): the run would have no tick")
    return sc, params, seed, duration, overrides


def run_name(sc: Scenario, params: ControllerParams, seed: int, name: str | None) -> str:
    """``name``, or the default ``<scenario>_<controller>_seed<N>_<UTC time>_<4 hex>``: the
    random suffix (not from the run's Generator) keeps runs started in the same second apart;
    the claim (RunOutputs.claim) settles what a suffix alone cannot."""
    if name:
        return name
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
    stem = params.path.stem if params.path else "controller"
    return f"{sc.name}_{stem}_seed{seed}_{stamp}_{secrets.token_hex(2)}"


def out_dir(arg: Path | None) -> Path:
    d = Path(arg) if arg else paths.LOGS
    if d.exists() and not d.is_dir():
        raise InputError(str(d), None, "output path exists and is not a folder")
    return d


