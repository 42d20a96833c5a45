"""A run's output files and the telemetry session that fills them while the episode runs.

Files are written under a temporary name (``<name>.mcap.part``, ``<name>.rrd.part``) and renamed
to ``<name>.mcap`` / ``<name>.rrd`` only when the run ends normally, so a complete-looking name
is never a half-written file. The ``.part`` MCAP is a valid MCAP prefix at every flush (every
second of simulated time), which ``replay`` reads after a crash. An existing target is never
overwritten without ``force``.

Names are claimed: :meth:`RunOutputs.claim` takes an exclusive ``flock`` on ``.<name>.lock``
in the output folder, held until the run ends (the kernel drops it when a process dies, so a
killed run never leaves a stale claim). Every process that writes a name holds its lock, so the
existence checks made under it and the final renames cannot race: a second live run of that
name is refused (exit 2, nothing written) whatever ``--force`` says, and ``<name>.mcap.part``
belongs to the one process holding the name.

A write that fails (full disk, file-size limit, I/O error) stops the run with
:class:`~arm_testbed.errors.OutputError` (one line naming the file, exit 1): the MCAP is cut
back to its last complete chunk, so the ``.part`` left behind is a valid prefix for ``replay``.
Rerun writes the ``.rrd`` from its own (Rust) thread and reports a failed write only when the
recording is flushed: ``close`` flushes and turns that into the same one-line error (the
``.rrd.part`` is kept as far as it got). An ``--out`` folder that cannot be written is found
before the run starts (:meth:`RunOutputs.check`).

Overlap: each writer (MCAP, Rerun) encodes on a thread of its own (:class:`BlockWriter`) while
the episode kernel, which releases the GIL, simulates the next block; a writer is at most
:data:`QUEUE_BLOCKS` blocks behind (bounded memory), and gets its blocks in order, so the bytes
it writes are those of a synchronous run. A writer's failure is reported by the next block (or
``close``) in the main thread.
"""

from __future__ import annotations

import errno
import fcntl
import math
import os
import queue
import tempfile
import threading
from pathlib import Path

import numpy as np

from arm_testbed import interrupt
from arm_testbed.errors import InputError, OutputError

PART_SUFFIX = ".part"
#: Blocks a writer thread may hold queued before the episode waits for it.
QUEUE_BLOCKS = 2
#: Whether a Telemetry runs its writers on threads of their own unless told
#: (``ARM_TESTBED_WRITER_THREADS=0`` writes from the episode's thread; the bench compares both).
OVERLAP = os.environ.get("ARM_TESTBED_WRITER_THREADS", "1") != "0"


class BlockWriter:
    """Calls ``write(*item)`` on a thread of its own for each ``put(*item)``, in order.

    The first exception a write raises is kept in ``error`` (later items are dropped, never
    written past a failure); :meth:`drain` waits until every queued item is written."""

    def __init__(self, name: str, write) -> None:
        self._write = write
        self._queue: queue.Queue = queue.Queue(maxsize=QUEUE_BLOCKS)
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=f"arm-testbed-{name}-writer",
                                        daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            try:
                if item is None:
                    return
                if self.error is None:
                    self._write(*item)
            except BaseException as exc:  # noqa: BLE001 - handed to the main thread
                self.error = exc
            finally:
                self._queue.task_done()

    def put(self, *item) -> None:
        """Queue one item; waits (in steps of 0.1 s, so signals are handled) while the queue is
        full."""
        self._enqueue(item)

    def _enqueue(self, item: tuple | None) -> None:
        while True:
            try:
                self._queue.put(item, timeout=0.1)
                return
            except queue.Full:
                if not self._thread.is_alive():
                    return

    def drain(self) -> None:
        """Wait until every queued item is written (or dropped after an error)."""
        while self._thread.is_alive() and self._queue.unfinished_tasks:
            with self._queue.all_tasks_done:
                if self._queue.unfinished_tasks:
                    self._queue.all_tasks_done.wait(0.1)

    def stop(self) -> None:
        """Drain, then end the thread."""
        self.drain()
        if self._thread.is_alive():
            self._enqueue(None)
            self._thread.join(5.0)


def part_path(path: Path) -> Path:
    return path.with_name(path.name + PART_SUFFIX)


def describe(exc: BaseException) -> str:
    """An OSError in words: 'no space left on device (ENOSPC)'."""
    if isinstance(exc, OSError) and exc.errno is not None:
        name = errno.errorcode.get(exc.errno, str(exc.errno))
        return f"{exc.strerror or exc} ({name})"
    return str(exc)


def existing_ancestor(folder: Path) -> Path:
    """``folder`` itself if it exists, else its nearest existing parent."""
    p = Path(os.path.abspath(folder))
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_writable(folder: Path) -> None:
    """OutputError (exit 1) unless a file can be created in ``folder`` (or, when it does not
    exist yet, in its nearest existing parent, where it would be made). Leaves nothing behind.
    Creating a file is the test: permission bits say nothing for root or a read-only mount."""
    base = existing_ancestor(folder)
    if not base.is_dir():
        raise OutputError(str(folder), f"cannot be created: {base} is not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".arm-testbed-probe-", dir=base)
    except OSError as exc:
        where = "" if base == Path(os.path.abspath(folder)) else f" (in {base})"
        raise OutputError(str(folder), f"cannot write there{where}: {describe(exc)}") from None
    os.close(fd)
    os.unlink(probe)


class RunOutputs:
    """The target paths of one run (None where an output is off)."""

    def __init__(self, out_dir: Path, name: str, *, mcap: bool = True, rrd: bool = True,
                 force: bool = False) -> None:
        if (not name or "/" in name or "\\" in name or "\x00" in name or name in (".", "..")
                or len(name.encode("utf-8", "replace")) > 200):
            raise InputError("--name", None, f"not a valid file base name: {name!r}")
        self.dir = Path(out_dir)
        self.name = name
        self.force = force
        self.mcap = self.dir / f"{name}.mcap" if mcap else None
        self.rrd = self.dir / f"{name}.rrd" if rrd else None

        self._lock_fd: int | None = None
        self._also: list[Path] = []

    def targets(self) -> list[Path]:
        return [p for p in (self.mcap, self.rrd) if p is not None]

    @property
    def lock_path(self) -> Path:
        """The file whose ``flock`` claims the name in its folder (hidden, removed at release)."""
        return self.dir / f".{self.name}.lock"

    def check(self) -> None:
        """InputError (exit 2, nothing written) when a target exists and ``force`` is off.
        A check before the run starts; :meth:`claim` repeats it under the name's lock."""
        if self.dir.exists() and not self.dir.is_dir():
            raise InputError(str(self.dir), None, "output path exists and is not a folder")
        # a .part here may be a live run's (its claim decides, under the lock): not checked yet
        self._check_existing(self.targets(), parts=False)
        if self.targets():
            check_writable(self.dir)

    def _check_existing(self, paths: list[Path], parts: bool = True) -> None:
        if self.force:
            return
        for p in paths:
            if p.exists():
                raise InputError(str(p), None, "exists; pass --force to overwrite it")
        for p in self.targets() if parts else ():  # a killed run's prefix is not lost silently
            if part_path(p).exists():
                raise InputError(str(part_path(p)), None, "exists (left by a run that did not "
                                 "finish; arm-testbed replay reads it); pass --force to "
                                 "overwrite it")

    def claim(self, also: list[Path] | tuple[Path, ...] = ()) -> None:
        """Hold the name until :meth:`release` (or the process's end): creates the folder, takes
        an exclusive non-blocking ``flock`` on :attr:`lock_path`, then checks under it that no
        target (nor one of ``also``, e.g. the run's PNG) exists unless ``force``. InputError
        (exit 2, nothing else written) when another live process holds the name."""
        if self._lock_fd is not None:
            return
        self.prepare()
        path = self.lock_path
        while True:
            try:
                fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            except OSError as exc:
                raise OutputError(str(path), f"cannot claim the run's name: {describe(exc)}"
                                  ) from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _read_pid(fd)
                os.close(fd)
                who = f" (pid {holder})" if holder else ""
                raise InputError(str(self.dir / self.name), None, f"another run{who} is "
                                 "writing files of this name now; wait for it or choose "
                                 "another --name") from None
            except OSError as exc:
                os.close(fd)
                raise OutputError(str(path), f"cannot lock the run's name: {describe(exc)}"
                                  ) from None
            try:  # the holder before us may have removed the file it locked: lock the new one
                st, now = os.fstat(fd), os.stat(path)
                same = (st.st_dev, st.st_ino) == (now.st_dev, now.st_ino)
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._lock_fd = fd
        self._also = [Path(p) for p in also]
        try:
            self._check_existing(self.targets() + self._also)
        except BaseException:
            self.release()
            raise

    def release(self) -> None:
        """Give the name back (idempotent): the lock file is removed while still locked, so a
        process waiting on it retries on a fresh file."""
        fd, self._lock_fd = self._lock_fd, None
        if fd is None:
            return
        try:
            os.unlink(self.lock_path)
        except OSError:
            pass
        os.close(fd)

    def prepare(self) -> None:
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(str(self.dir), f"cannot create the output folder: {describe(exc)}"
                              ) from None

    @staticmethod
    def commit(path: Path) -> None:
        os.replace(part_path(path), path)


def _read_pid(fd: int) -> int | None:
    """The pid a lock file's holder wrote into it (None when unreadable)."""
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
        return int(text) if text.isdigit() else None
    except OSError:
        return None


def arm_geometry(sc) -> dict:
    """Sizes to draw the arm: link length, per-mode payload radius (as the MuJoCo plant sets
    the payload sphere: r · (m_i / max m)^(1/3), arm_testbed/plant/mujoco_arm.py)."""
    arm = sc.system.arm
    if arm is None:
        return {"link_length_m": 0.0, "link_radius_m": 0.0, "payload_radius_m": [0.05] * sc.system.s}
    m_max = max(arm.payload_mass_kg)
    radii = [arm.payload_radius_m * (m / m_max) ** (1.0 / 3.0) for m in arm.payload_mass_kg]
    return {"link_length_m": float(arm.payload_distance_m), "link_radius_m": 0.012,
            "payload_radius_m": [float(r) for r in radii]}


class Telemetry:
    """Feeds the episode's blocks of rows to the MCAP and Rerun writers every ``flush_every_s``
    of simulated time (``on_block``); ``close`` finishes and renames, ``abort`` finishes what was
    written and keeps the ``.part`` names. Both are idempotent; one of them must run (``finally``).
    """

    def __init__(self, outputs: RunOutputs, *, sc, params, seed: int, duration_s: float,
                 overrides: dict | None = None, run_info: dict | None = None, spawn: bool = False,
                 flush_every_s: float = 1.0, overlap: bool | None = None) -> None:
        self.outputs = outputs
        # the writers on threads of their own (False: in this thread)
        self.overlap = OVERLAP if overlap is None else overlap
        self.sc, self.params = sc, params
        self.seed, self.duration_s = seed, duration_s
        self.overrides = overrides or {}
        self.run_info = run_info or {}
        self.spawn = spawn
        self.Tc = params.period_s
        self.block = max(1, int(round(flush_every_s / self.Tc)))
        self.geometry = arm_geometry(sc)
        self.mcap = None
        self.rrd = None
        self._live = None
        self._opened = False
        self._done = False
        self.written = 0  # rows handed to the writers
        self._ev = 0  # events handed to the writers
        self.failed: dict[str, str] = {}  # "mcap"/"rrd" -> what went wrong
        self._held: dict | None = None  # a short last block, written by close()
        self._last_t: float | None = None
        self._events_src: list[dict] = []
        self._threads: dict[str, BlockWriter] = {}  # "mcap"/"rrd" -> its writer thread
        self._good = 0  # MCAP bytes known complete (the writer thread's last flushed size)
        self._kept_t = 0.0  # simulated time up to which the MCAP is complete (s)
        # import the writers now, so that the episode's wall time does not include it
        if outputs.mcap is not None:
            import arm_testbed.telemetry.mcap_log  # noqa: F401
        if outputs.rrd is not None or spawn:
            from arm_testbed.telemetry.rerun_log import (
                check_can_spawn,
                import_rerun_quietly,
                spawn_viewer,
            )

            import_rerun_quietly()  # its sink's errors are reported by close(), as one line
            import rerun  # noqa: F401
            import rerun.blueprint  # noqa: F401

            if spawn:  # start the viewer now, so that its start-up is not in the episode's time
                check_can_spawn()
                self._live = spawn_viewer(outputs.name, sc.system.n)

    # -- opening ---------------------------------------------------------------------------------
    def _open(self, result, cols: dict | None = None) -> None:
        from arm_testbed.telemetry.provenance import run_record

        self._opened = True
        out = self.outputs
        exo = result.exogenous
        self.record = run_record(self.sc, self.params, self.seed, self.duration_s, exo.generator,
                                 exo.rates_drawn, self.overrides)
        self._events_src = result.recorder.events
        # the columns the log carries (the kernel's y, sigma, u_applied_cmd have no topic yet)
        from arm_testbed.telemetry.recorder import UNLOGGED_COLUMNS

        shapes = {k: v for k, v in result.recorder.shapes.items() if k not in UNLOGGED_COLUMNS}
        if not (self.sc.disturbances.load_posed or result.disturbance):  # logs as before
            shapes.pop("d_load", None)
        shapes.update({k: () for k in (cols or {}) if k.startswith("signals/")})  # plug-in (#14)
        if out.mcap is not None or out.rrd is not None:
            out.prepare()
        if out.mcap is not None:
            from arm_testbed.telemetry.mcap_log import McapLog

            try:
                self.mcap = McapLog(part_path(out.mcap), record=self.record,
                                    run_info=self.run_info, shapes=shapes, geometry=self.geometry)
            except OSError as exc:
                self._fail("mcap", exc, 0.0)
        if out.rrd is not None or self.spawn:
            from arm_testbed.telemetry.rerun_log import RerunLog

            n = shapes["x"][0] if shapes.get("x") else 1
            self.rrd = RerunLog(part_path(out.rrd) if out.rrd is not None else None,
                                geometry=self.geometry, rho=self.sc.system.torque_limit,
                                n_states=n, recording_name=out.name, live=self._live)
        if self.mcap is not None:
            self._good = self.mcap.flushed_size()
            if self.overlap:
                self._threads["mcap"] = BlockWriter("mcap", self._write_mcap)
        if self.rrd is not None and self.overlap:
            self._threads["rrd"] = BlockWriter("rrd", self.rrd.write)

    # -- streaming -------------------------------------------------------------------------------
    def start(self, result) -> None:
        """Open the files (``run_episode(on_start=...)``: before the episode's clock starts)."""
        if not self._opened:
            self._open(result)

    def on_block(self, result, cols: dict) -> None:
        """The episode's next block of rows (``run_episode(on_block=...)``). Whole blocks of
        ``flush_every_s`` are written at once (one MCAP chunk each); a shorter block (the last
        one) is held and written by ``close`` with the run's last events, so the files have the
        same bytes whatever the episode's own block size."""
        if not self._opened:
            self._open(result, cols)
        n = len(cols["t"])
        if n == 0:
            return
        if self._held is not None:
            held, self._held = self._held, None
            self._write(held, len(held["t"]))
        if n >= self.block:
            self._write(cols, n)
        else:
            self._held = {k: np.array(v) for k, v in cols.items()}

    def on_tick(self, result, k: int) -> None:
        """Older per-tick hook: flushes the recorder's current block when it has rows."""
        self.on_block(result, result.recorder.view())

    def _write(self, cols: dict, n: int, final: bool = False, summary: dict | None = None) -> None:
        evs = self._events_src  # the mode switches of the whole path (in time order), then any stop
        b = self.written + n
        t_end = b * self.Tc  # start time of the next block
        events = []
        while self._ev < len(evs) and evs[self._ev]["t"] < t_end - 1e-12 * max(1.0, t_end):
            events.append(evs[self._ev])
            self._ev += 1
        if final:  # the rest up to the end; switches past the end of a stopped run are left out
            events += [ev for ev in evs[self._ev:] if ev["kind"] == "stop" or ev["t"] <= t_end + 1e-9]
            self._ev = len(evs)
        if n:
            self._last_t = float(cols["t"][n - 1])
        if self.mcap is not None:
            msgs = []
            if self.written == 0 and n > 0:
                m0 = int(cols["mode"][0])
                msgs += [self.mcap.mode_message(0.0, 0, m0), self.mcap.scene_message(0.0, m0),
                         self.mcap.log_message(0.0, self._start_text())]
            for ev in events:
                msgs += self._event_messages(ev)
            if final and summary is not None:
                from foxglove_schemas_protobuf.Log_pb2 import Log

                t_last = max([self._last_t if self._last_t is not None else 0.0]
                             + [ev["t"] for ev in events])
                msgs.append(self.mcap.log_message(t_last, _end_text(summary), Log.INFO))
            self._put("mcap", cols, n, msgs, self.written * self.Tc, b * self.Tc)
        if self.rrd is not None:
            self._put("rrd", cols, 0, n, events)
        self.written = b
        if final:
            for w in self._threads.values():
                w.stop()
            self._check_writers()

    def _put(self, which: str, *item) -> None:
        """Hand a block to its writer thread (or write it here when there is none)."""
        w = self._threads.get(which)
        if w is not None:
            w.put(*item)
        elif which == "mcap":
            try:
                self._write_mcap(*item)
            except OSError as exc:
                self._fail("mcap", exc, self._kept_t)
        else:
            self.rrd.write(*item)
        self._check_writers()

    def _write_mcap(self, cols: dict, n: int, msgs: list, t0: float, t1: float) -> None:
        """One block into the MCAP (the writer thread); on a failed write the file is cut back
        to its last complete chunk, and the error raised for the main thread."""
        try:
            self.mcap.write(cols, 0, n, msgs)
            good = self.mcap.flushed_size()  # the block reaches the OS now, errors included
        except OSError:
            self.mcap.abandon(self._good)
            raise
        self._good, self._kept_t = good, t1

    def _check_writers(self) -> None:
        """Raise (in the main thread) the first failure of a writer thread."""
        w = self._threads.get("mcap")
        if w is not None and w.error is not None:
            exc = w.error
            if not isinstance(exc, OSError):
                raise exc
            self._fail("mcap", exc, self._kept_t)
        w = self._threads.get("rrd")
        if w is not None and w.error is not None:
            raise w.error

    def _fail(self, which: str, exc: BaseException, t_kept: float) -> None:
        """A writer failed: record it, finish the other files, raise the one-line error."""
        path = part_path(self.outputs.mcap if which == "mcap" else self.outputs.rrd)
        self.failed[which] = _write_failed(which, exc, t_kept)
        if which == "mcap":
            self.mcap = None  # abandoned: nothing more goes into it
            self._threads.pop("mcap", None)
        self.abort()
        raise OutputError(str(path), self.failed[which])

    def _event_messages(self, ev: dict) -> list:
        from foxglove_schemas_protobuf.Log_pb2 import Log

        m = self.mcap
        t = float(ev["t"])
        if ev.get("kind") == "mode_switch":
            return [m.mode_message(t, int(ev["from"]), int(ev["to"])), m.scene_message(t, int(ev["to"])),
                    m.log_message(t, f"mode {ev['from']} -> {ev['to']}")]
        if ev.get("kind") == "stop":
            return [m.log_message(t, f"stopped: {ev.get('reason')} ({ev.get('detail', '')})", Log.WARNING)]
        return []

    def _start_text(self) -> str:
        i = self.run_info
        return (f"arm-testbed run: scenario {i.get('scenario', self.sc.name)}, controller "
                f"{i.get('controller', '')} [{i.get('kind', self.params.kind)}], seed {self.seed}, "
                f"{self.duration_s:g} s")

    # -- ending ----------------------------------------------------------------------------------
    def close(self, result, summary: dict | None = None) -> dict[str, str | None]:
        """Write the rest, finish both files and rename them; returns the final paths.

        A failed write raises OutputError naming the file (kept as ``.part``); the files that
        were written completely are still finished and renamed."""
        if self._done:
            return self.paths()
        with interrupt.deferred():  # a signal now waits until the files are whole
            if not self._opened:
                self._open(result)
            stop = {}
            if result.stop_reason:
                stop = {"reason": result.stop_reason, "t": result.stop_time_s,
                        "detail": result.stop_detail}
            try:
                held, self._held = self._held, None
                if held is None:
                    held = {k: result.recorder.column(k, 0) for k in result.recorder.shapes}
                self._write(held, len(held["t"]), final=True, summary=summary)
            finally:
                if not self._done:
                    self._finish(summary, stop)
            self._done = True
            for which, p in (("mcap", self.outputs.mcap), ("rrd", self.outputs.rrd)):
                if p is not None and which not in self.failed:
                    self.outputs.commit(p)
        self._raise_failure()
        return self.paths()

    def abort(self) -> None:
        """Finish what was written (a readable MCAP without a summary); keep the .part names.
        Never raises for a failed write (the error that stopped the run is the one reported)."""
        if self._done:
            return
        self._done = True
        with interrupt.deferred():
            self._finish(None)

    def _finish(self, summary: dict | None, stop: dict | None = None) -> None:
        for which, w in list(self._threads.items()):  # every queued block written first
            w.stop()
            if which == "mcap" and w.error is not None and self.mcap is not None:
                self.mcap = None  # abandoned by its thread (cut back to its last chunk)
                self.failed.setdefault("mcap", _write_failed("mcap", w.error, self._kept_t))
        self._threads.clear()
        try:
            if self.mcap is not None:
                try:
                    self.mcap.close(summary, stop)
                except OSError as exc:
                    self.failed["mcap"] = (f"write failed while closing: {describe(exc)}; the "
                                           "chunks before it are readable by arm-testbed replay")
        finally:
            if self.rrd is not None:
                try:
                    self.rrd.close()
                except (OSError, RuntimeError) as exc:  # Rerun's sink reports at flush
                    self.failed["rrd"] = (f"write failed: {describe(exc)}; the recording is "
                                          "kept as far as it got")
            elif self._live is not None:  # spawned, but the episode never ticked
                self._live.disconnect()

    def _raise_failure(self) -> None:
        for which in ("mcap", "rrd"):
            if which in self.failed:
                target = self.outputs.mcap if which == "mcap" else self.outputs.rrd
                others = [str(p) for w, p in (("mcap", self.outputs.mcap),
                                              ("rrd", self.outputs.rrd))
                          if p is not None and w not in self.failed]
                extra = f" ({', '.join(others)} complete)" if others else ""
                raise OutputError(str(part_path(target)), self.failed[which] + extra)

    def paths(self) -> dict[str, str | None]:
        o = self.outputs
        return {"mcap": str(o.mcap) if o.mcap is not None else None,
                "rrd": str(o.rrd) if o.rrd is not None else None}


def _write_failed(which: str, exc: BaseException, t_kept: float) -> str:
    """The one-line account of a failed write: what failed and what is kept."""
    kept = (f"the log up to t = {t_kept:g} s is kept in this file (arm-testbed replay reads it)"
            if which == "mcap" else "the recording is kept as far as it got")
    return f"write failed: {describe(exc)}; {kept}"


def _end_text(s: dict) -> str:
    def f(v):
        return f"{v:.4g}" if isinstance(v, float) and math.isfinite(v) else str(v)

    return (f"finished: status {s.get('status')}, x_rms {f(s.get('x_rms'))}, dob_err_rms "
            f"{f(s.get('dob_err_rms'))}, nn_err_rms {f(s.get('nn_err_rms'))}, saturation "
            f"{f(s.get('saturation_fraction'))}")
