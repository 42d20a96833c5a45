"""How an LMI solve is run: the native solver call is handed to a runner the caller chose, so
the synthesis code holds no stop check of its own. The default runner calls the solver
directly (never stops); the command line installs one that runs it off the main thread and
checks for a signal while it waits (:func:`arm_testbed.interrupt.interruptible`), around the
whole command (:func:`solves_run_by`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from typing import Any

#: A runner: ``runner(fn)`` calls ``fn()`` (the solve) and returns its value or raises.
Runner = Callable[[Callable[[], Any]], Any]

_RUNNER: ContextVar[Runner | None] = ContextVar("arm_testbed_solve_runner", default=None)


@contextmanager
def solves_run_by(runner: Runner | None) -> Iterator[None]:
    """Run the LMI solves in the body through ``runner`` (None: directly).

    Parameters
    ----------
    runner : callable or None
        ``runner(fn)`` calls ``fn()``; it may raise to stop (a signal), which the solve passes
        on unchanged.
    """
    token = _RUNNER.set(runner)
    try:
        yield
    finally:
        _RUNNER.reset(token)


def run_solve(fn: Callable[[], Any]) -> Any:
    """``fn()`` through the runner in force (see :func:`solves_run_by`)."""
    runner = _RUNNER.get()
    return fn() if runner is None else runner(fn)
