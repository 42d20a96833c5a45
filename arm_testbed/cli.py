"""`arm-testbed <command>`: the command-line contract.

Each command lives in its own module exposing ``register(subparsers)``, which adds its parser
and sets ``func`` (taking the parsed args, returning an exit code). Bad input becomes one line
on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from arm_testbed import __version__
from arm_testbed.errors import InputError, SynthesisError

#: Modules that register commands, in the order `--help` lists them.
COMMAND_MODULES = (
    "arm_testbed.commands.run",
    "arm_testbed.commands.synth",
    "arm_testbed.commands.check_gains",
    "arm_testbed.commands.replay",
    "arm_testbed.commands.view",
    "arm_testbed.commands.figures",
    "arm_testbed.commands.sweep",
    "arm_testbed.commands.ablate",
    "arm_testbed.commands.robustness",
    "arm_testbed.commands.report",
    "arm_testbed.commands.bench",
)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="arm-testbed",
        description="MuJoCo testbed for composite anti-disturbance control of Markovian jump "
        "systems (Wei, Liu, Zong, Shen, J. Franklin Inst. 2019).",
    )
    parser.add_argument("--version", action="version", version=f"arm-testbed {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="<command>", parser_class=_Parser)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue  # command not built yet
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, usage errors (exit 2)
        return int(exc.code or 0)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        print(f"arm-testbed: {exc.one_line()}", file=sys.stderr)
        return exc.exit_code
    except SynthesisError as exc:
        print(f"arm-testbed: {exc}", file=sys.stderr)
        return exc.exit_code
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
