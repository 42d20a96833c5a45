"""Shared plumbing of the commands that run episodes: loading a scenario with its controller,
applying command-line overrides, and naming output files."""

from __future__ import annotations

import dataclasses
import math
import secrets
from datetime import UTC, datetime
from pathlib import Path

from arm_testbed import paths
from arm_testbed.control.params import KINDS, OBSERVER_INPUTS, ControllerParams, load_controller
from arm_testbed.errors import InputError
from arm_testbed.model import scenario
from arm_testbed.model.scenario import Scenario


def add_scenario_args(p, *, duration: bool = True) -> None:
    p.add_argument("--scenario", default="example2",
                   help="shipped scenario name (example2, example1) or a scenario TOML path")
    add_controller_args(p)
    if duration:
        p.add_argument("--duration", type=_positive_float, default=None, metavar="S",
                       help="horizon in seconds (default: the scenario's)")
    p.add_argument("--seed", type=_seed, default=None, metavar="N",
                   help="seed of the run's random Generator (default: the scenario's)")
    p.add_argument("--kind", choices=KINDS, default=None,
                   help="override the controller kind (baselines for ablation)")
    p.add_argument("--observer-input", choices=OBSERVER_INPUTS, default=None,
                   help="feed the observer the command u (paper) or the applied sat(u)")
    p.add_argument("--paper-sign", action="store_true",
                   help="use the paper's printed (wrong) adaptive-law sign, for comparison")


def add_controller_args(p, default_help: str = "the scenario's") -> None:
    p.add_argument("--controller", type=_controller_arg, default=None, metavar="FILE|SPEC",
                   help=f"controller: a gain/parameter TOML (default: {default_help}), or a "
                   "plug-in: path/to/file.py:ClassName or package.module:ClassName (a class with "
                   "period_s, reset(x0, mode), step(t, x, mode) -> torque N·m; README 'Writing a "
                   "controller')")
    p.add_argument("--controller-params", type=Path, default=None, metavar="FILE",
                   help="TOML whose [params] table gives the plug-in's constructor keyword "
                   "arguments")


def _controller_arg(text: str) -> str | Path:
    from arm_testbed.control.plugin import is_plugin_spec

    return text if is_plugin_spec(text) else Path(text)


def _positive_float(text: str) -> float:
    import argparse
    import math

    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text!r}")
    return v


def _seed(text: str) -> int:
    import argparse

    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"seed must be a non-negative integer, got {text!r}"
                                         ) from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"seed must be a non-negative integer, got {text!r}")
    return v


def overrides_from_args(args) -> dict:
    out = {}
    if getattr(args, "kind", None):
        out["kind"] = args.kind
    if getattr(args, "observer_input", None):
        out["observer_input"] = args.observer_input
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


def positive_int(text: str) -> int:
    import argparse

    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return v
