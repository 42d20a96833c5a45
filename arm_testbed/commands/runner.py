"""Shared plumbing of the commands that run episodes: loading a scenario with its controller,
applying command-line overrides, and naming output files."""

from __future__ import annotations

import dataclasses
import math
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
    p.add_argument("--controller", type=Path, default=None,
                   help="controller file (default: the scenario's)")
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


def load_setup(scenario_arg: str, controller: Path | None, overrides: dict | None = None
               ) -> tuple[Scenario, ControllerParams]:
    sc = scenario.load(scenario_arg)
    path = controller or sc.controller_path
    if path is None:
        raise InputError(str(sc.path), "scenario.controller",
                         "no controller file: give --controller or set scenario.controller")
    params = load_controller(Path(path), sc.system, sc.physics_dt_s)
    if overrides:
        params = dataclasses.replace(params, **overrides)
    return sc, params


def setup_from_args(args) -> tuple[Scenario, ControllerParams, int, float, dict]:
    """(scenario, controller, seed, duration, overrides) from the common flags."""
    overrides = overrides_from_args(args)
    sc, params = load_setup(args.scenario, args.controller, overrides)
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
    if name:
        return name
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
    stem = params.path.stem if params.path else "controller"
    return f"{sc.name}_{stem}_seed{seed}_{stamp}"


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
