"""`arm-testbed <command>`: the command-line contract.

Each command's flags live in a light module of arm_testbed.flags exposing
``register(subparsers)``, which adds its parser and sets ``func`` (taking the parsed args,
returning an exit code); ``func`` imports the command's body (arm_testbed.commands.<name>) only
when the command runs, so that building the parser imports nothing heavy. Bad input becomes
one line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import importlib
import os
import sys

from arm_testbed import interrupt
from arm_testbed.errors import InputError, OutputError, SynthesisError
from arm_testbed.synthesis.solve_runner import solves_run_by
from arm_testbed.version import __version__

#: Modules that register commands' flags, in the order `--help` lists them.
COMMAND_MODULES = (
    "arm_testbed.flags.run",
    "arm_testbed.flags.synth",
    "arm_testbed.flags.check_gains",
    "arm_testbed.flags.replay",
    "arm_testbed.flags.view",
    "arm_testbed.flags.figures",
    "arm_testbed.flags.sweep",
    "arm_testbed.flags.ablate",
    "arm_testbed.flags.robustness",
    "arm_testbed.flags.score",
    "arm_testbed.flags.report",
    "arm_testbed.flags.bench",
)


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs) -> None:
        from arm_testbed.flags.common import HelpFormatter

        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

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
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    saved = sys.stdout
    if not isinstance(saved, _NamedStdout):
        sys.stdout = _NamedStdout(saved)
    try:
        return _signalled_main(argv)
    finally:
        sys.stdout = saved


def _signalled_main(argv: list[str] | None) -> int:
    try:
        # SIGINT/SIGTERM act in every phase, imports included, and while an LMI solve runs
        with interrupt.session(), solves_run_by(interrupt.interruptible):
            code = _main(argv)
            signalled = interrupt.pending() is not None
        if signalled and argv is None:  # stopped cleanly at a tick: files closed, summary out
            _exit_now(code)
        if argv is None:  # the real command line: done, files closed
            _exit_done(code)
        return code
    except BaseException as exc:  # re-raised unless a signal caused it
        exc = _signal_cause(exc)
        print(f"arm-testbed: {exc}; stopped (a log being written is kept as <name>.part, "
              "readable by replay)", file=sys.stderr)
        if argv is None:  # the real command line: be gone within a second of the signal
            _exit_now(exc.exit_code)
        return exc.exit_code


def _signal_cause(exc: BaseException) -> interrupt.Interrupted:
    """The :class:`~arm_testbed.interrupt.Interrupted` behind ``exc``: itself, or the cause an
    extension module's import wraps it in (a signal during a C initialisation surfaces as
    ``ImportError: initialization failed`` raised from it); re-raises ``exc`` otherwise."""
    seen = exc
    while seen is not None:
        if isinstance(seen, interrupt.Interrupted):
            return seen
        seen = seen.__cause__ or seen.__context__
    raise exc


def _exit_now(code: int) -> None:
    """Exit without the interpreter's teardown. Our files are closed by then (``finally``
    blocks); what is skipped is the libraries' module teardown (cvxpy and Rerun alone take
    ~0.5 s), which would push the exit past a second after the signal."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code)


def _exit_done(code: int) -> None:
    """Exit a finished command without the interpreter's module teardown (numba's, MuJoCo's,
    matplotlib's and Rerun's modules and their objects: ≈ 0.4 s of CPU, measured, after every
    command). The command's files are closed by then; the ``atexit`` handlers still run (the
    libraries' own flushes), and a command that left a non-daemon thread running exits the
    usual way, which waits for it, and so does a process under a profiler or a tracer
    (``python -m cProfile``, coverage), which write their results after the command returns."""
    import atexit
    import threading

    main = threading.main_thread()
    if any(t is not main and not t.daemon for t in threading.enumerate()):
        return
    if sys.getprofile() is not None or sys.gettrace() is not None:
        return
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:  # noqa: BLE001 - the usual exit would fail the same way: let it
            return
    with contextlib.suppress(Exception):  # C libraries' buffered stdio, as exit() would
        import ctypes

        ctypes.CDLL(None).fflush(None)
    os._exit(code)


@functools.lru_cache(maxsize=1)
def _parser() -> argparse.ArgumentParser:
    """Built once per process (parsing does not change it): in-process callers such as the
    fuzz tests run thousands of commands."""
    return build_parser()


def _main(argv: list[str] | None) -> int:
    parser = _parser()  # imports no command's body (rerun: only where a .rrd is written or viewed)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, usage errors (exit 2)
        return int(exc.code or 0)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    # No command draws with MuJoCo's OpenGL (the Gymnasium env's rgb_array rendering is not a
    # command): without a MUJOCO_GL of the user's, skip loading GLFW with mujoco (~0.1 s).
    os.environ.setdefault("MUJOCO_GL", "disable")
    from arm_testbed import numba_cache_load, numba_scipy, startup_gc

    numba_cache_load.install()  # cached kernels load without numba's registries (~1 s)
    numba_scipy.install()  # numba's registries load without importing scipy.linalg (~0.35 s)
    startup_gc.own_process()  # the collector paused over start-up (not in an API caller's process)
    try:
        # the command's body imports the compiled kernel, and with it the check of libmujoco
        # (plant/mj_ctypes.py), which raises InputError on a mismatch
        code = int(args.func(args) or 0)
        sys.stdout.flush()  # stdout's own failure (a full device) is reported here, named
        return code
    except InputError as exc:
        print(f"arm-testbed: {exc.one_line()}", file=sys.stderr)
        return exc.exit_code
    except (SynthesisError, OutputError) as exc:
        print(f"arm-testbed: {exc}", file=sys.stderr)
        return exc.exit_code
    except MemoryError:
        print("arm-testbed: out of memory (the run's estimate was overridden with --force, or "
              "memory is short)", file=sys.stderr)
        return 1
    except BrokenPipeError:
        _drop_stdout()
        return 0
    except OSError as exc:  # a file the command writes or reads (full disk, permissions, ...)
        from arm_testbed.telemetry.outputs import describe

        where = exc.filename if exc.filename is not None else "an output file"
        if where == STDOUT:
            _drop_stdout()
        print(f"arm-testbed: {where}: {describe(exc)}", file=sys.stderr)
        return 1


#: How a failed write to standard output is named in the one-line error.
STDOUT = "stdout"


class _NamedStdout:
    """``sys.stdout`` whose failed writes say so: an OSError from ``print`` carries no file
    name, and "an output file: No space left on device" would not tell stdout from a log."""

    def __init__(self, stream) -> None:
        self._stream = stream

    def write(self, text: str) -> int:
        try:
            return self._stream.write(text)
        except OSError as exc:
            raise _named(exc) from None

    def flush(self) -> None:
        try:
            self._stream.flush()
        except OSError as exc:
            raise _named(exc) from None

    def __getattr__(self, name: str):
        return getattr(self._stream, name)


def _named(exc: OSError) -> OSError:
    if exc.filename is None:
        exc.filename = STDOUT
    return exc


def _drop_stdout() -> None:
    """After stdout failed: what is still buffered goes nowhere (the interpreter's own flush
    at exit would fail again and print a second error)."""
    stream = getattr(sys.stdout, "_stream", sys.stdout)
    with contextlib.suppress(Exception):
        if stream.fileno() == 1:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)
            os.close(devnull)

if __name__ == "__main__":
    sys.exit(main())
