"""Sweeps on Dask distributed: the work units of :mod:`arm_testbed.sim.montecarlo` as tasks.

Where (``--cluster``):
- ``local:N``: a LocalCluster of N single-thread worker processes on 127.0.0.1 (dashboard on
  127.0.0.1 too), closed at the end;
- ``tcp://HOST:PORT`` (any ``scheme://``), or the flag without a value and the address in
  ``DASK_SCHEDULER_ADDRESS``: an existing scheduler, left running;
- ``slurm`` / ``pbs``: dask-jobqueue's SLURMCluster / PBSCluster, sized from Dask's jobqueue
  configuration (``~/.config/dask/jobqueue.yaml``), ``--jobs N`` jobs, closed at the end.

How: every task is one work unit, named by (sweep hash, batch) — ``arm-testbed-unit-<hash>-<b>``
— so submitting the same sweep twice is idempotent; the spec travels as content (no shared
filesystem); each future is released as soon as its result arrives (so a worker lost later
costs only the unit it was running, never results it held) and the units are folded in batch
order (:class:`~arm_testbed.sim.montecarlo.Merger`), so the statistics equal the local sweep's
bit for bit, whatever the number of workers, their placement or the retries.

Before submitting, every worker's code fingerprint (arm_testbed source hash and version,
MuJoCo, NumPy, numba, Python) and the fields of its platform that can change a result
(:data:`arm_testbed.platform_fingerprint.RESULT_FIELDS`: machine, libc, python, numpy, numba,
llvmlite, mujoco) must equal the client's, or the worker is refused; a worker that joins later
checks both in the task. The CPU model and its ISA features may differ (they are not result
fields: see arm_testbed/platform_fingerprint.py). A stop (SIGINT/SIGTERM through ``stop``)
sets a Dask Event the running units poll every half second, collects the partial units for up
to a second, cancels the rest.

Dask is imported only here, and this module only when a cluster is asked for.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
import time
from dataclasses import dataclass

import distributed
from distributed.utils import sync

from arm_testbed.errors import ClusterError, InputError
from arm_testbed.sim.sweep_spec import SweepSpec, check_portable
from arm_testbed.sim.sweep_stats import Merger, UnitStats
from arm_testbed.sim.sweep_units import run_unit

#: The environment variable Dask itself reads for the scheduler's address.
ENV_ADDRESS = "DASK_SCHEDULER_ADDRESS"
#: Dask's own variable for the level of the ``distributed`` loggers, read at import.
WORKER_LOG_LEVEL_ENV = "DASK_LOGGING__DISTRIBUTED"
JOBQUEUE = {"slurm": "SLURMCluster", "pbs": "PBSCluster"}
#: How often the client looks for finished units and for a stop (s).
POLL_S = 0.1
#: How often a running unit asks the scheduler whether the sweep was stopped (s).
STOP_POLL_S = 0.2
#: After a stop: how long the partial statistics of running units are waited for (s); with
#: the workers of a local cluster killed right after, the command is gone within a second.
GRACE_S = 0.6
#: Without --cluster-started workers (an existing scheduler): how long to wait for one (s).
WORKER_WAIT_S = 10.0


class WorkerMismatch(RuntimeError):
    """Raised in a task on a worker whose code fingerprint differs from the client's."""


@dataclass
class Connection:
    client: distributed.Client
    cluster: object | None  # a cluster this command started (closed at the end), else None
    where: str  # for messages: "local:2", "tcp://…", "slurm"

    def close(self) -> None:
        try:
            self.client.close(timeout=5)
        finally:
            if self.cluster is not None:
                self.cluster.close(timeout=10)


def parse_target(arg: str | None) -> tuple[str, object]:
    """``("local", N)``, ``("scheduler", address)`` or ``("jobqueue", "slurm" | "pbs")``."""
    text = (arg or "").strip()
    if not text:
        text = os.environ.get(ENV_ADDRESS, "").strip()
        if not text:
            raise InputError("--cluster", None, f"no address given and {ENV_ADDRESS} is not set "
                             "(use local:N, tcp://HOST:PORT, slurm or pbs)")
    if text.startswith("local:"):
        n = text.split(":", 1)[1]
        if not n.isdigit() or int(n) < 1:
            raise InputError("--cluster", None, f"{text!r}: local:N needs a positive number of "
                             "worker processes")
        return "local", int(n)
    if text in JOBQUEUE:
        return "jobqueue", text
    if "://" in text:
        return "scheduler", text
    raise InputError("--cluster", None, f"{text!r} is not local:N, tcp://HOST:PORT, slurm or pbs")


def connect(arg: str | None, *, connect_timeout_s: float = 10.0, jobs: int | None = None
            ) -> Connection:
    """A client on the target of ``--cluster``, starting the cluster when it is ours to start."""
    kind, what = parse_target(arg)
    if kind == "local":
        # The worker processes configure their logging from the environment when they import
        # distributed (the nanny's silence_logs quiets only its own logger there): without this
        # a worker whose scheduler went away on a stop logs a CommClosedError traceback at INFO.
        os.environ.setdefault(WORKER_LOG_LEVEL_ENV, "error")
        cluster = distributed.LocalCluster(
            n_workers=int(what), threads_per_worker=1, processes=True, host="127.0.0.1",
            dashboard_address="127.0.0.1:0", scheduler_port=0, silence_logs=logging.ERROR)
        try:
            client = distributed.Client(cluster, timeout=connect_timeout_s)
        except BaseException:
            cluster.close()
            raise
        return Connection(client, cluster, f"local:{what}")
    if kind == "jobqueue":
        try:
            import dask_jobqueue
        except ImportError:
            raise InputError("--cluster", None, f"{what} needs dask-jobqueue: install the "
                             "'jobqueue' extra (uv sync --extra jobqueue, or pip install "
                             "'arm-testbed[jobqueue]')") from None
        try:
            cluster = getattr(dask_jobqueue, JOBQUEUE[what])()
        except (ValueError, KeyError, TypeError) as exc:
            raise InputError(f"dask config jobqueue.{what}", None,
                             " ".join(str(exc).split())) from None
        cluster.scale(jobs=jobs or 1)
        return Connection(distributed.Client(cluster, timeout=connect_timeout_s), cluster, what)
    try:
        client = distributed.Client(str(what), timeout=connect_timeout_s)
    except (OSError, TimeoutError) as exc:
        raise InputError(str(what), None, f"no Dask scheduler reachable within "
                         f"{connect_timeout_s:g} s ({' '.join(str(exc).split())[:200]})") from None
    return Connection(client, None, str(what))


def _probe():
    """The fingerprint probe sent to the workers. Built as a closure so that cloudpickle sends
    it by value: it runs (and reports) even where arm_testbed cannot be imported."""

    def probe():
        try:
            from arm_testbed.sim.sweep_spec import code_fingerprint, result_platform
        except Exception as exc:  # noqa: BLE001 - reported to the user, not handled
            return {"error": f"cannot import arm_testbed ({type(exc).__name__}: {exc})"}
        return {"code": code_fingerprint(), "platform": result_platform()}

    return probe


def describe(fp: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(fp.items()))


def check_workers(client: distributed.Client, spec: SweepSpec, where: str) -> int:
    """Raise InputError naming the first worker whose code differs from the client's; return
    the number of workers checked."""
    expected = dict(spec.code)
    found = client.run(_probe(), on_error="return")
    for addr, fp in sorted(found.items()):
        if isinstance(fp, BaseException):
            fp = {"error": f"{type(fp).__name__}: {fp}"}
        if "error" in fp or fp.get("code") != expected:
            why = fp["error"] if "error" in fp else describe(fp.get("code") or {})
            raise InputError(where, None, f"worker {addr} refused: {why}; this client has "
                             f"{describe(expected)} (install the same arm-testbed, e.g. "
                             "uv sync --locked at the same commit, where the workers run)")
        why = platform_mismatch(spec, fp.get("platform") or {})
        if why:
            raise InputError(where, None, f"worker {addr} refused: its platform could change "
                             f"the results ({why}); run the workers on the same machine type, "
                             "C library and package versions as this client")
    return len(found)


def platform_mismatch(spec: SweepSpec, theirs: dict) -> str:
    """The result-relevant platform fields in which a worker differs from the client
    (``field worker 'X', client 'Y'; …``), or "" when they match (or the spec has none)."""
    from arm_testbed import platform_fingerprint as pf

    ours = dict(spec.platform)
    if not ours:
        return ""
    order = [k for k in pf.RESULT_FIELDS if k in ours] + [k for k in ours if k not in pf.RESULT_FIELDS]
    return "; ".join(f"{k} worker {theirs.get(k, 'unknown')!r}, client {ours[k]!r}"
                     for k in pf.differences(ours, theirs, fields=order))


def unit_key(spec: SweepSpec, b: int) -> str:
    """The task's name: the same sweep's unit b has the same key (idempotent resubmission)."""
    return f"arm-testbed-unit-{spec.sha256[:16]}-{b}"


def _unit_task(spec: SweepSpec, b: int, stop_event: str) -> UnitStats:
    """What a worker runs: unit b, after checking its own code against the client's."""
    from arm_testbed.sim.sweep_spec import code_fingerprint, result_platform

    mine = code_fingerprint()
    if mine != dict(spec.code):
        raise WorkerMismatch(f"{describe(mine)}; the client has {describe(dict(spec.code))}")
    why = platform_mismatch(spec, result_platform())
    if why:
        raise WorkerMismatch(f"its platform could change the results: {why}")
    worker = distributed.get_worker()
    state = {"next": 0.0, "set": False}

    def should_stop() -> bool:  # asks the scheduler at most every STOP_POLL_S
        now = time.monotonic()
        if not state["set"] and now >= state["next"]:
            state["next"] = now + STOP_POLL_S
            try:  # the Event's own call, through the worker's connection (no Client made)
                state["set"] = bool(sync(worker.loop, worker.scheduler.event_is_set,
                                         name=stop_event))
            except Exception:  # noqa: BLE001 - scheduler gone: stop, the client is gone too
                state["set"] = True
        return state["set"]

    return run_unit(spec, b, should_stop, nthread=1)


def _wait_for_workers(conn: Connection, stop, timeout_s: float | None) -> None:
    t0 = time.monotonic()
    while not conn.client.scheduler_info(n_workers=-1)["workers"]:
        if stop():
            return
        if timeout_s is not None and time.monotonic() - t0 > timeout_s:
            raise InputError(conn.where, None, f"the scheduler has no workers after {timeout_s:g} s "
                             "(start some: dask worker ADDRESS)")
        time.sleep(POLL_S)


def run_units(spec: SweepSpec, *, address: str | None = None, client=None, progress=None,
              stop=None, connect_timeout_s: float = 10.0, jobs: int | None = None) -> Merger:
    """Run the sweep's units on Dask; return them folded in batch order.

    ``client`` (a ``distributed.Client``) is used as is and left open; otherwise ``address``
    (the ``--cluster`` text) is connected to, and a cluster started here is closed at the end.
    ``stop`` ends it early: running units return their partial statistics, the rest is
    cancelled."""
    stop = stop or (lambda: False)
    check_portable(spec)
    conn = (Connection(client, None, str(getattr(client.scheduler, "address", "dask client")))
            if client is not None else
            connect(address, connect_timeout_s=connect_timeout_s, jobs=jobs))
    try:
        kind = "given" if client is not None else parse_target(address)[0]
        _wait_for_workers(conn, stop, None if kind == "jobqueue" else
                          max(WORKER_WAIT_S, connect_timeout_s))
        merger = Merger(spec)
        if stop():
            return merger
        check_workers(conn.client, spec, conn.where)
        _submit_and_collect(conn.client, spec, merger, progress, stop)
        return merger
    finally:
        if client is None:
            if stop() and conn.cluster is not None and parse_target(address)[0] == "local":
                _kill_workers(conn.cluster)  # told to stop: not waited for
                threading.Thread(target=_close_quietly, args=(conn,), daemon=True).start()
            else:
                conn.close()


def _kill_workers(cluster) -> None:
    """SIGKILL the worker processes of a LocalCluster this command started (their units were
    told to stop; what they had is in, or lost with them)."""
    for nanny in list(getattr(cluster, "workers", {}).values()):
        pid = getattr(getattr(getattr(nanny, "process", None), "process", None), "pid", None)
        if pid:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)


def _close_quietly(conn: Connection) -> None:
    with contextlib.suppress(Exception):
        conn.close()


def _submit_and_collect(client, spec: SweepSpec, merger: Merger, progress, stop) -> None:
    event = distributed.Event(f"arm-testbed-stop-{spec.sha256[:16]}-{os.getpid()}-"
                              f"{time.time_ns()}", client=client)
    keys = {unit_key(spec, b): b for b in range(spec.n_units)}
    # with_results: the client's loop fetches each result the moment its unit finishes, so
    # it stays on a worker (where a lost worker would cost it) for the transfer time only
    ac = distributed.as_completed(
        [client.submit(_unit_task, spec, b, event.name, key=k, pure=False)
         for k, b in keys.items()], loop=client.loop,  # not default_client()'s loop
        with_results=True, raise_errors=False)
    deadline = None
    try:
        while not ac.is_empty():
            if deadline is None and stop():
                event.set()  # running units stop at their next poll and return partial sums
                deadline = time.monotonic() + GRACE_S
            if deadline is not None and time.monotonic() > deadline:
                break
            ready = ac.next_batch(block=False)
            if not ready:
                time.sleep(POLL_S)
                continue
            for f, u in ready:
                b, status = keys[f.key], f.status
                f.release()  # the result is ours now: a worker lost later cannot cost it
                if status == "cancelled" and deadline is not None:
                    continue
                if status != "finished":
                    exc = u[1] if isinstance(u, tuple) and len(u) == 3 else u
                    raise _unit_error(spec, b, exc) from None
                merger.add(u)
                if progress:
                    progress(u.done)
            ready = f = u = None  # no reference to a finished future survives the loop
    finally:
        left = list(ac.futures)
        ac.clear()
        if left:
            client.cancel(left, force=True)
        try:
            event.clear()
        except Exception:  # noqa: BLE001 - the scheduler may already be gone
            pass


def _unit_error(spec: SweepSpec, b: int, exc: BaseException) -> Exception:
    text = " ".join(str(exc).split())[:300]
    if isinstance(exc, WorkerMismatch):
        return InputError(spec.scenario_file, None, f"a worker refused work unit {b}: {text} "
                          "(install the same arm-testbed where the workers run)")
    return ClusterError(f"work unit {b} failed on the cluster: {type(exc).__name__}: {text}")
