"""Worker processes that are told to stop, not waited for.

:func:`process_pool` is a ``ProcessPoolExecutor`` whose workers leave SIGINT/SIGTERM to the
parent (:func:`arm_testbed.interrupt.ignore_signals_in_worker`) and are killed when the body
leaves with an exception (a signal's :class:`~arm_testbed.interrupt.Interrupted`, an error) or
calls :func:`kill` (a polled stop): ``shutdown(cancel_futures=True)`` alone cancels only the
queued work and then waits for the running episodes, which may take minutes.
:func:`in_order` waits for futures in submission order (a deterministic reduction) in steps
short enough that a stop is seen within :data:`POLL_S`.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures import wait as wait_futures

from arm_testbed.interrupt import ignore_signals_in_worker

#: How often a wait for a worker's result looks at the stop flag (s).
POLL_S = 0.05


@contextlib.contextmanager
def process_pool(max_workers: int, event=None) -> Iterator[ProcessPoolExecutor]:
    """A process pool for the body; its workers are killed if the body raises (and by
    :func:`kill`), otherwise shut down normally. ``event`` (a multiprocessing Event) is what
    the workers poll (:func:`arm_testbed.interrupt.worker_should_stop`)."""
    pool = ProcessPoolExecutor(max_workers=max_workers, initializer=ignore_signals_in_worker,
                               initargs=(event,))
    try:
        yield pool
    except BaseException:
        kill(pool)
        raise
    pool.shutdown(wait=True, cancel_futures=True)


def kill(pool: ProcessPoolExecutor) -> None:
    """Kill the pool's worker processes now (SIGKILL), cancel what is queued, reap them."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for p in procs:
        with contextlib.suppress(Exception):
            p.kill()
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        with contextlib.suppress(Exception):
            p.join(1.0)


def in_order(futures: Iterable[Future], stop: Callable[[], bool] = lambda: False
             ) -> Iterator[Future]:
    """Each future once it is done, in the given order; ends (without waiting for the rest) at
    the first one not done when ``stop()`` is true."""
    for f in futures:
        while not f.done():
            if stop():
                return
            wait_futures([f], timeout=POLL_S)
        yield f
