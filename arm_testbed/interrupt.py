"""SIGINT / SIGTERM handling in every phase of a command; exit 128 + signal number (130 for
SIGINT, 143 for SIGTERM).

Two ways a command reacts to a signal, chosen by where the main thread is:

* inside :func:`stop_on_signals` (the tick loop of an episode, a sweep's batches): the signal
  only sets a :class:`StopFlag`; the loop polls it, stops at the next tick and closes its files
  cleanly (valid, complete logs up to the stop time). A region that does not poll within
  :data:`GRACE_S` (still starting up: building plants, loading kernels) is stopped by raising;
* anywhere else (imports, reading the scenario, the gain check, LMI synthesis, writing the
  gain file, drawing figures): the handler raises :class:`Interrupted` right away, so
  ``finally`` blocks run (a ``.part`` log is finished as a valid prefix) and the CLI prints one
  line and exits with the code. Code that must not be torn in half (closing a log) runs inside
  :func:`deferred`, which holds the signal until it is done.

Long stretches that run in compiled code do their part: the mode path is sampled in chunks
with :func:`check` between them (arm_testbed.model.markov), and a cvxpy/Clarabel solve runs in a
worker thread while the main thread waits interruptibly (:func:`call_interruptibly`).

``ARM_TESTBED_PHASES=1`` prints a line on stderr when a phase begins (``arm-testbed: phase:
...``), for seeing where a slow command spends its time; the signal tests synchronise on it.
"""

from __future__ import annotations

import _thread
import contextlib
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, TypeVar

T = TypeVar("T")

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(BaseException):
    """Raised by the handler outside the polled regions (a BaseException, like
    KeyboardInterrupt, so that ``except Exception`` does not swallow it)."""

    def __init__(self, signum: int, phase: str) -> None:
        self.signum = int(signum)
        self.phase = phase
        super().__init__(f"interrupted by signal {self.signum} during {phase}")

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


class StopFlag:
    """Set by the first SIGINT/SIGTERM inside :func:`stop_on_signals`; episodes poll it once
    per tick."""

    def __init__(self, *, deferred: bool = False) -> None:
        self.signum: int | None = None
        self.events: list = []
        self.deferred = deferred  # a deferred() region: raises at its end, never polled
        self.acknowledged = False  # polled after the signal: the loop is stopping
        self.polls = 0  # a loop that has polled is running: it gets longer to reach its next poll

    def attach(self, event) -> None:
        """Also set ``event`` (a multiprocessing Event) when a signal arrives."""
        self.events.append(event)
        if self.signum is not None:
            event.set()

    def set(self, signum: int) -> None:
        if self.signum is None:
            self.signum = signum
        for e in self.events:
            e.set()

    def __call__(self) -> bool:
        self.polls += 1
        if self.signum is not None:
            self.acknowledged = True
            return True
        return False

    @property
    def exit_code(self) -> int:
        return 128 + (self.signum or 0)


class _State:
    """Process-wide: the signal received (if any), the regions that poll or defer, the phase."""

    def __init__(self) -> None:
        self.pending: int | None = None
        self.flags: list[StopFlag] = []  # innermost last
        self.phase = "setup"
        self.installed = 0  # nesting depth of installs
        self.count = 0  # signals received in this session


_STATE = _State()


#: A polled region whose loop has not started polling yet (start-up: building plants, loading
#: kernels, drawing paths) and does not poll within GRACE_S of a signal is stopped by raising,
#: as outside the polled regions; a loop that is already polling gets RUNNING_GRACE_S to reach
#: its next poll (a slow block: a block of 1 s of simulated time takes milliseconds), then the
#: same. Both leave the command time to exit within a second of the signal.
GRACE_S = 0.25
RUNNING_GRACE_S = 0.5


def _unraisable(hook: Any) -> Any:
    """A ``sys.unraisablehook`` that catches an Interrupted the interpreter dropped (raised
    while a ctypes callback, a ``__del__`` or a weakref callback ran: llvmlite's, MuJoCo's)
    and delivers the signal again a moment later, silently; anything else goes to ``hook``."""

    def hook_(unraisable: Any) -> None:
        if isinstance(unraisable.exc_value, Interrupted):
            _redeliver(unraisable.exc_value.signum, 0.02)
            return
        hook(unraisable)

    return hook_


def _handler(signum: int, _frame: Any) -> None:
    if _STATE.pending is None:
        _STATE.pending = signum
    _STATE.count += 1
    if not _STATE.flags:
        raise Interrupted(signum, _STATE.phase)
    inner = _STATE.flags[-1]
    if inner.signum is not None and not inner.deferred and not inner.acknowledged:
        raise Interrupted(signum, _STATE.phase)  # the grace period passed without a poll
    for f in _STATE.flags:
        f.set(signum)
    if not inner.deferred:
        _watch(inner, signum)


def _redeliver(signum: int, after_s: float) -> None:
    t = threading.Timer(after_s, _thread.interrupt_main, args=(signum,))
    t.daemon = True
    t.start()


def _watch(flag: StopFlag, signum: int, after_s: float | None = None) -> None:
    """After GRACE_S, deliver the signal again unless ``flag`` was polled meanwhile (the handler
    then raises). A deferred region on top postpones the check."""

    def check_later() -> None:
        if flag.acknowledged or flag not in _STATE.flags:
            return
        if _STATE.flags[-1].deferred:
            _watch(flag, signum)
            return
        _thread.interrupt_main(signum)

    if after_s is None:
        after_s = RUNNING_GRACE_S if flag.polls else GRACE_S
    t = threading.Timer(after_s, check_later)
    t.daemon = True
    t.start()


@contextmanager
def _installed() -> Iterator[None]:
    """Our handler on SIGINT/SIGTERM for the duration (only the main thread can install)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, _handler) for s in SIGNALS}
    old_hook = sys.unraisablehook
    sys.unraisablehook = _unraisable(old_hook)
    _STATE.installed += 1
    try:
        yield
    finally:
        _STATE.installed -= 1
        sys.unraisablehook = old_hook
        for s, h in old.items():
            signal.signal(s, h)


@contextmanager
def session() -> Iterator[None]:
    """One command's lifetime (cli.main): handlers installed, no signal pending, phase "setup"."""
    saved = (_STATE.pending, list(_STATE.flags), _STATE.phase, _STATE.count)
    _STATE.pending, _STATE.flags, _STATE.phase, _STATE.count = None, [], "setup", 0
    try:
        with _installed():
            _announce("setup")
            yield
    finally:
        _STATE.pending, _STATE.flags, _STATE.phase, _STATE.count = saved


def pending() -> int | None:
    """The signal received in this session, or None."""
    return _STATE.pending


def check() -> None:
    """Raise :class:`Interrupted` if a signal has arrived (for compiled loops run in chunks)."""
    if _STATE.pending is not None:
        raise Interrupted(_STATE.pending, _STATE.phase)


@contextmanager
def chunk_checks(name: str) -> Iterator[Callable[[int], None]]:
    """A stop check for pure code that computes in chunks (``callback(chunks_done)`` between
    chunks): from the first call on, the phase is ``name`` (until the body ends), and a signal
    that has arrived raises :class:`Interrupted`."""
    with contextlib.ExitStack() as stack:
        def between(chunks_done: int) -> None:
            if chunks_done == 1:  # more than one chunk: a phase of its own
                stack.enter_context(phase(name))
            check()

        yield between


def _announce(name: str) -> None:
    if os.environ.get("ARM_TESTBED_PHASES"):
        print(f"arm-testbed: phase: {name}", file=sys.stderr, flush=True)


@contextmanager
def phase(name: str) -> Iterator[None]:
    """Name the phase the command is in (for the interrupted message and ARM_TESTBED_PHASES)."""
    before = _STATE.phase
    _STATE.phase = name
    _announce(name)
    try:
        yield
    finally:
        _STATE.phase = before


def enter_phase(name: str) -> None:
    """Name the phase from here on (a command of consecutive stages); the enclosing
    :func:`phase` restores its own name's predecessor when it ends."""
    _STATE.phase = name
    _announce(name)


@contextmanager
def stop_on_signals(event=None) -> Iterator[StopFlag]:
    """A polled region: a signal sets the yielded StopFlag instead of raising.

    ``event`` (a multiprocessing Event) is also set, so worker processes can stop too.
    Installs the handlers when no :func:`session` has (library use).
    """
    flag = StopFlag()
    if event is not None:
        flag.attach(event)
    if _STATE.pending is not None:  # arrived just before the region: honour it
        flag.set(_STATE.pending)
    with _registered(flag):
        yield flag


@contextmanager
def _registered(flag: StopFlag) -> Iterator[None]:
    """``flag`` receives the signals while the body runs (the handlers installed if no
    :func:`session` has)."""
    _STATE.flags.append(flag)
    try:
        if _STATE.installed:
            yield
        else:
            with _installed():
                yield
    finally:
        _STATE.flags.remove(flag)


@contextmanager
def deferred() -> Iterator[StopFlag]:
    """Hold signals while the body runs (closing a log must not be torn in half); a signal that
    arrived meanwhile raises :class:`Interrupted` at the end, unless an enclosing polled region
    takes care of it."""
    outer = bool(_STATE.flags)
    flag = StopFlag(deferred=True)  # only signals that arrive while the body runs
    with _registered(flag):
        yield flag
    if flag.signum is not None and not outer:
        raise Interrupted(flag.signum, _STATE.phase)


def call_interruptibly(fn: Callable[..., T], *args: Any, poll_s: float = 0.05, **kw: Any) -> T:
    """``fn(*args, **kw)`` in a daemon worker thread while the main thread waits, so that a
    signal is handled within ``poll_s`` even while ``fn`` runs in native code that releases the
    GIL (Clarabel's solve does). On :class:`Interrupted` the worker is abandoned (it dies with
    the process). Called off the main thread, or with no session installed, it just calls
    ``fn``."""
    if threading.current_thread() is not threading.main_thread() or not _STATE.installed:
        return fn(*args, **kw)
    th, out = _worker(lambda: fn(*args, **kw), "arm-testbed-solve")
    while th.is_alive():
        th.join(poll_s)
        check()
    return _outcome(out)


def call_bounded(fn: Callable[[], Any], limit_s: float, name: str) -> bool:
    """Call ``fn()`` on a daemon worker thread and wait at most ``limit_s`` seconds for it;
    False where it had not returned by then (it is left running: a daemon thread does not hold
    the process up). For a call into a library that releases the GIL while it waits and may
    wait for ever (Rerun's disconnect after a failed write). Unlike
    :func:`call_interruptibly` it does not poll for signals (it serves closing files, where
    they are deferred), from any thread; what ``fn`` raises is raised here."""
    th, out = _worker(fn, name)
    th.join(limit_s)
    if th.is_alive():
        return False
    _outcome(out)
    return True


def _worker(fn: Callable[[], Any], name: str) -> tuple[threading.Thread, dict[str, Any]]:
    """``fn()`` started on a daemon thread; its value or exception lands in the dict."""
    out: dict[str, Any] = {}

    def work() -> None:
        try:
            out["value"] = fn()
        except BaseException as exc:  # handed to the waiting thread
            out["error"] = exc

    th = threading.Thread(target=work, name=name, daemon=True)
    th.start()
    return th, out


def _outcome(out: dict[str, Any]) -> Any:
    """A finished worker's value, or its exception raised."""
    if "error" in out:
        raise out["error"]
    return out["value"]


def interruptible(fn: Callable[[], T], name: str = "LMI solve") -> T:
    """``fn()`` under the phase ``name`` through :func:`call_interruptibly`: the runner the
    command line gives the LMI solves (:mod:`arm_testbed.synthesis.solve_runner`)."""
    with phase(name):
        return call_interruptibly(fn)


def ignore_signals_in_worker(event=None) -> None:
    """Pool initializer: workers leave signals to the parent and poll ``event`` instead."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    global _WORKER_EVENT
    _WORKER_EVENT = event


_WORKER_EVENT = None


def worker_should_stop() -> bool:
    return _WORKER_EVENT is not None and _WORKER_EVENT.is_set()
