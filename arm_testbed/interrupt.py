"""SIGINT / SIGTERM handling for long runs: stop at the next control tick, close files cleanly,
exit 128 + signal number (130 for SIGINT, 143 for SIGTERM)."""

from __future__ import annotations

import signal
from contextlib import contextmanager


class StopFlag:
    """Set by the first SIGINT/SIGTERM; episodes poll it once per tick."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self.events: list = []

    def attach(self, event) -> None:
        """Also set ``event`` (a multiprocessing Event) when a signal arrives."""
        self.events.append(event)
        if self.signum is not None:
            event.set()

    def __call__(self) -> bool:
        return self.signum is not None

    @property
    def exit_code(self) -> int:
        return 128 + (self.signum or 0)


@contextmanager
def stop_on_signals(event=None):
    """Install handlers for SIGINT and SIGTERM for the duration; yields the StopFlag.

    ``event`` (a multiprocessing Event) is also set, so worker processes can stop too.
    """
    flag = StopFlag()

    if event is not None:
        flag.attach(event)

    def handler(signum, _frame) -> None:
        flag.signum = signum
        for e in flag.events:
            e.set()

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield flag
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def ignore_signals_in_worker(event=None) -> None:
    """Pool initializer: workers leave signals to the parent and poll ``event`` instead."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    global _WORKER_EVENT
    _WORKER_EVENT = event


_WORKER_EVENT = None


def worker_should_stop() -> bool:
    return _WORKER_EVENT is not None and _WORKER_EVENT.is_set()
