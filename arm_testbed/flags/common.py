"""What every command's flags share: the help formatter, the lazy command entry, argument types,
the scenario/controller flags and the lists of shipped scenarios and controllers (read from the
scenarios/ and controllers/ folders, so that they cannot go stale)."""

from __future__ import annotations

import argparse
import importlib
import math
from pathlib import Path

from arm_testbed import paths

#: Start of the settled window of the *_settled metrics, s (sim.metrics.SETTLED_FROM_S; a test
#: checks that they agree).
SETTLED_FROM_S = 10.0
#: Controller kinds of the built-in law (control.params.KINDS).
KINDS = ("composite", "dobc", "nn", "state_feedback")
#: What the observer is fed (control.params.OBSERVER_INPUTS).
OBSERVER_INPUTS = ("command", "applied")
#: Adaptive laws (control.params.LAWS).
LAWS = ("theorem4", "theorem2")


class HelpFormatter(argparse.HelpFormatter):
    """argparse's help with each flag's default appended, ``(default: X)``, unless the help
    already says its default or there is none to show (``None``, a switch)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "default" in text or "%(default)" in text:
            return text
        if action.default in (None, False, argparse.SUPPRESS) or not action.option_strings:
            return text
        if isinstance(action, argparse._StoreConstAction | argparse._StoreTrueAction
                      | argparse._StoreFalseAction | argparse._VersionAction
                      | argparse._HelpAction):
            return text
        return f"{text} (default: %(default)s)"


class Command:
    """A parser's ``func``: imports ``arm_testbed.commands.<name>`` when the command runs and
    calls its ``main(args)``."""

    def __init__(self, module: str) -> None:
        self.module = module

    def __call__(self, args: argparse.Namespace) -> int:
        from arm_testbed.startup_gc import paused

        with paused():  # the command's imports: long-lived objects only
            module = importlib.import_module(self.module)
        return module.main(args)


def add_parser(sub, name: str, **kw) -> argparse.ArgumentParser:
    """A command's parser with the project's help formatter and a lazy ``func``."""
    p = sub.add_parser(name, formatter_class=HelpFormatter, **kw)
    p.set_defaults(func=Command(f"arm_testbed.commands.{name.replace('-', '_')}"))
    return p


def shipped(folder: Path) -> list[str]:
    """Names of the shipped TOML files in ``folder`` (without .toml), sorted."""
    try:
        return sorted(f.stem for f in folder.glob("*.toml"))
    except OSError:
        return []


def shipped_scenarios() -> str:
    return ", ".join(shipped(paths.SCENARIOS)) or "none found"


def shipped_controllers() -> str:
    return ", ".join(f"{n}.toml" for n in shipped(paths.CONTROLLERS)) or "none found"


def scenario_help(extra: str = "") -> str:
    return (f"shipped scenario name ({shipped_scenarios()}) or a scenario TOML path{extra}; "
            "default: %(default)s")


# -- argument types ------------------------------------------------------------------------------
def positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text!r}")
    return v


def non_negative_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return v


def seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"seed must be a non-negative integer, got {text!r}"
                                         ) from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"seed must be a non-negative integer, got {text!r}")
    return v


def positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return v


def controller_arg(text: str) -> str | Path:
    from arm_testbed.control.plugin import is_plugin_spec

    return text if is_plugin_spec(text) else Path(text)


# -- flags shared by the commands that run episodes ----------------------------------------------
def add_scenario_args(p: argparse.ArgumentParser, *, duration: bool = True) -> None:
    p.add_argument("--scenario", default="example2", metavar="NAME|PATH", help=scenario_help())
    add_controller_args(p)
    if duration:
        p.add_argument("--duration", type=positive_float, default=None, metavar="S",
                       help="horizon in seconds (default: the scenario's)")
    p.add_argument("--seed", type=seed, default=None, metavar="N",
                   help="seed of the run's random Generator (default: the scenario's)")
    add_randomize_arg(p)
    p.add_argument("--kind", choices=KINDS, default=None,
                   help="override the controller kind (baselines for ablation; default: the "
                   "controller file's)")
    p.add_argument("--observer-input", choices=OBSERVER_INPUTS, default=None,
                   help="feed the observer the command u (paper) or the applied sat(u) "
                   "(default: the controller file's)")
    p.add_argument("--adaptive-law", choices=LAWS, default=None,
                   help="override the adaptive law: theorem4 (no leakage) or theorem2 "
                   "(sigma-modified; default: the controller file's)")
    p.add_argument("--leakage", type=non_negative_float, default=None, metavar="MU",
                   help="override the sigma-modification leakage mu (0: none; default: the "
                   "controller file's)")
    p.add_argument("--paper-sign", action="store_true",
                   help="use the paper's printed (wrong) adaptive-law sign, for comparison")


def add_randomize_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--randomize", type=Path, default=None, metavar="FILE",
                   help="TOML of distributions of the true plant, drawn per episode from its "
                   "seed (payload_mass_kg = { kind = \"relative\", fraction = 0.3 }, ...; "
                   "replaces the scenario's [randomize]; README 'Randomised plants'; "
                   "default: the scenario's [randomize], none when it has none)")


def add_disturbance_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--disturbance", default=None, metavar="SPEC",
                   help="a disturbance plug-in, file.py:ClassName or package.module:ClassName "
                   "(reset(seed, x0, mode), torque(t, x, mode) -> N·m at the joint, added to the "
                   "scenario's load; a fresh instance per episode; imported because it is named "
                   "here; replaces the scenario's [disturbance] plugin; default: the scenario's, "
                   "none when it has none)")
    p.add_argument("--disturbance-params", type=Path, default=None, metavar="FILE",
                   help="constructor arguments of --disturbance: the [params] table of a TOML "
                   "file (default: none)")


def add_controller_args(p: argparse.ArgumentParser, default_help: str = "the scenario's") -> None:
    p.add_argument("--controller", type=controller_arg, default=None, metavar="FILE|SPEC",
                   help=f"controller: a gain/parameter TOML (default: {default_help}; shipped in "
                   f"controllers/: {shipped_controllers()}), or a plug-in: path/to/file.py:ClassName "
                   "or package.module:ClassName (a class with period_s, reset(x0, mode), "
                   "step(t, x, mode) -> torque N·m; README 'Writing a controller')")
    p.add_argument("--controller-params", type=Path, default=None, metavar="FILE",
                   help="TOML whose [params] table gives the plug-in's constructor keyword "
                   "arguments (default: none, or the plug-in TOML's own)")
