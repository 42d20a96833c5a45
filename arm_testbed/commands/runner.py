"""Shared plumbing of the commands that run episodes: the setup from the command line's flags,
and the output folder. The setup itself is resolved by :mod:`arm_testbed.harness.setup`."""

from __future__ import annotations

from pathlib import Path

from arm_testbed import paths
from arm_testbed.errors import InputError
from arm_testbed.flags.common import (  # noqa: F401  (the flags' types, by their old names)
    add_controller_args,
    add_scenario_args,
    positive_int,
)
from arm_testbed.flags.common import controller_arg as _controller_arg  # noqa: F401
from arm_testbed.flags.common import positive_float as _positive_float  # noqa: F401
from arm_testbed.flags.common import seed as _seed  # noqa: F401
from arm_testbed.harness import setup as _setup
from arm_testbed.harness.setup import (  # noqa: F401  (the commands' and tests' old names)
    Setup,
    load_setup,
    resolve_controller,
    run_name,
)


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


def setup_from_args(args) -> Setup:
    """The run's Setup from the common flags (--scenario, --controller, --controller-params,
    --seed, --duration, the law's overrides, --randomize, --disturbance); exit 2 when the
    horizon has no tick."""
    from_cli = getattr(args, "duration", None) is not None
    setup = _setup.resolve(args.scenario, args.controller, overrides=overrides_from_args(args),
                           controller_params=getattr(args, "controller_params", None),
                           seed=args.seed, duration_s=args.duration if from_cli else None,
                           randomize=getattr(args, "randomize", None),
                           disturbance=_setup.disturbance_from_args(args))
    _setup.require_ticks(setup, from_cli)
    return setup


def out_dir(arg: Path | None) -> Path:
    d = Path(arg) if arg else paths.LOGS
    if d.exists() and not d.is_dir():
        raise InputError(str(d), None, "output path exists and is not a folder")
    return d
