"""The cyclic garbage collector during a command's start-up.

Start-up (importing numpy, numba, MuJoCo and the command's modules; numba's first call, which
loads its typing and lowering registries; Rerun's import) builds a few hundred thousand
long-lived objects and little garbage, and CPython's collector traverses them again and again
while they are made (≈ 0.3 s of a 0.01 s run, measured with ``gc.callbacks``). :func:`paused`
turns the collector off for such a stretch and then freezes what it built (``gc.freeze``: kept
out of every later collection). The garbage made meanwhile is frozen with it and never freed:
≈ 3·10^4 objects once per process, measured for `run`. Nothing computed depends on when the
collector runs.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager

#: Set by the CLI (:func:`own_process`), whose process is the testbed's alone. Elsewhere (the
#: API, the Gymnasium env inside a user's training loop) :func:`paused` changes nothing: a freeze
#: there would keep the caller's objects, and any cycles they later form, out of every
#: collection for the rest of the process.
_OWN_PROCESS = False


def own_process() -> None:
    """Let :func:`paused` pause and freeze: called by the CLI only."""
    global _OWN_PROCESS
    _OWN_PROCESS = True


@contextmanager
def paused() -> Iterator[None]:
    """The collector off inside; on leaving, the objects made so far frozen and the collector
    back on. A no-op outside the CLI's own process (:func:`own_process`), and where the
    collector is already off (nested, or turned off by the caller)."""
    if not _OWN_PROCESS or not gc.isenabled():
        yield
        return
    gc.disable()
    try:
        yield
    finally:
        gc.freeze()
        gc.enable()
