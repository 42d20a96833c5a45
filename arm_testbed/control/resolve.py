"""A controller argument as the episode takes it: the built-in law's ControllerParams or a
plug-in's PluginSpec (from a controller TOML, ``file.py:Class``, ``module:Class``, a plug-in
TOML, a PluginSpec, ControllerParams or a ready object)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from arm_testbed.control.params import ControllerParams, load_controller
from arm_testbed.errors import InputError


def resolve_controller(sc, controller, overrides: dict | None = None,
                       controller_params: Path | None = None):
    """The built-in law's ControllerParams or a plug-in's PluginSpec.

    Parameters
    ----------
    sc : Scenario
        The scenario (its controller file is the default; its physics step Δt (s) checks a
        plug-in's period).
    controller : None, str, Path, ControllerParams, PluginSpec or object
        None (the scenario's controller file), a controller TOML, a plug-in (``file.py:Class``,
        ``module:Class``, a plug-in TOML, a PluginSpec) or a ready controller object.
    overrides : dict, optional
        ControllerParams fields to replace (``kind``, ``observer_input``, ``adaptive_law``,
        ``mu``, ``paper_sign``); the built-in law only.
    controller_params : Path, optional
        A plug-in's ``[params]`` TOML.

    Returns
    -------
    ControllerParams or PluginSpec

    Raises
    ------
    InputError
        Naming the file (or flag) and the field on bad input.
    """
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
