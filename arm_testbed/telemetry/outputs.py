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

Overlap: each sink (MCAP, Rerun: telemetry/sinks.py) encodes on a thread of its own while the
episode kernel, which releases the GIL, simulates the next block; a writer is at most
``sinks.QUEUE_BLOCKS`` blocks behind (bounded memory), and gets its blocks in order, so the
bytes it writes are those of a synchronous run. A writer's failure is reported by the next
block (or ``close``) in the main thread.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from pathlib import Path

import numpy as np

from arm_testbed import interrupt
from arm_testbed.errors import InputError, OutputError
from arm_testbed.telemetry import log_rate
from arm_testbed.telemetry.sinks import (
    McapSink,
    RerunSink,
    Sink,
    SinkFailed,
    TelemetryBlock,
    describe,
)

PART_SUFFIX = ".part"


def part_path(path: Path) -> Path:
    return path.with_name(path.name + PART_SUFFIX)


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


def writer_threads_default() -> bool:
    """Whether a Telemetry runs its writers on threads of their own unless told:
    ``ARM_TESTBED_WRITER_THREADS=0`` in the environment writes from the episode's thread (the
    bench compares both), read when the Telemetry is made."""
    return os.environ.get("ARM_TESTBED_WRITER_THREADS", "1") != "0"


class Telemetry:
    """Feeds the episode's blocks of rows to the run's sinks (telemetry/sinks.py: the MCAP log,
    the Rerun recording) every ``flush_every_s`` of simulated time (``on_block``); ``close``
    finishes and renames, ``abort`` finishes what was written and keeps the ``.part`` names.
    Both are idempotent; one of them must run (``finally``). ``overlap``: the sinks write on
    threads of their own (None: :func:`writer_threads_default`).
    """

    def __init__(self, outputs: RunOutputs, *, sc, params, seed: int, duration_s: float,
                 overrides: dict | None = None, run_info: dict | None = None, spawn: bool = False,
                 flush_every_s: float = 1.0, overlap: bool | None = None,
                 log_stride: int = 1) -> None:
        self.outputs = outputs
        self.log_stride = max(1, int(log_stride))  # control ticks per logged tick (log_rate.py)
        self.overlap = writer_threads_default() if overlap is None else overlap
        self.sc, self.params = sc, params
        self.seed, self.duration_s = seed, duration_s
        self.overrides = overrides or {}
        self.run_info = run_info or {}
        self.spawn = spawn
        self.Tc = params.period_s
        self.block = max(1, int(round(flush_every_s / self.Tc)))
        self.geometry = arm_geometry(sc)
        self.sinks: list[Sink] = []  # the open sinks, in the order their failures are told
        self._all: list[Sink] = []  # every sink opened (the failed ones included)
        self._live = None
        self._opened = False
        self._done = False
        self.written = 0  # rows handed to the sinks
        self._ev = 0  # events handed to the sinks
        self.failed: dict[str, str] = {}  # sink name -> what went wrong
        self._parts: dict[str, Path] = {}  # sink name -> the file it wrote
        self._held: dict | None = None  # a short last block, written by close()
        self._last_t: float | None = None
        self._events_src: list[dict] = []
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
        from arm_testbed.telemetry.recorder import UNLOGGED_COLUMNS

        self._opened = True
        out = self.outputs
        exo = result.exogenous
        # the provenance only the MCAP carries (versions, platform: ~0.1 s to gather)
        self.record = run_record(self.sc, self.params, self.seed, self.duration_s, exo.generator,
                                 exo.rates_drawn, self.overrides) if out.mcap is not None else None
        self._events_src = result.recorder.events
        # the columns the log carries (the kernel's y, sigma, u_applied_cmd have no topic yet)
        shapes = {k: v for k, v in result.recorder.shapes.items() if k not in UNLOGGED_COLUMNS}
        if not (self.sc.disturbances.load_posed or result.disturbance):  # logs as before
            shapes.pop("d_load", None)
        if not self.sc.reference.posed:  # no reference: no x_ref topic, logs as before
            shapes.pop("x_ref", None)
        shapes.update({k: () for k in (cols or {}) if k.startswith("signals/")})  # a plug-in's
        if out.mcap is not None or out.rrd is not None:
            out.prepare()
        if out.mcap is not None:
            try:
                self._add(McapSink(part_path(out.mcap), out.mcap, record=self.record,
                                   run_info=self.run_info, shapes=shapes, geometry=self.geometry,
                                   overlap=self.overlap, log_stride=self.log_stride,
                                   figure=self._figure_series(shapes)))
            except SinkFailed as f:
                self._fail(McapSink.name, part_path(out.mcap), f.message)
        if out.rrd is not None or self.spawn:
            n = shapes["x"][0] if shapes.get("x") else 1
            part = part_path(out.rrd) if out.rrd is not None else None
            self._add(RerunSink(part, out.rrd, geometry=self.geometry,
                                rho=self.sc.system.torque_limit, n_states=n,
                                recording_name=out.name, live=self._live, overlap=self.overlap,
                                reference=self.sc.reference.posed))

    def _figure_series(self, shapes: dict):
        """The figure's series the log will carry (telemetry/figure_store.py), for a log of at
        least ``figure_store.MIN_TICKS`` logged ticks; None for a shorter one."""
        from arm_testbed.telemetry import figure_store

        try:
            logged = float(self.duration_s) / self.Tc / self.log_stride
        except (TypeError, ValueError, ZeroDivisionError):
            return None
        if not logged >= figure_store.MIN_TICKS:  # also NaN
            return None
        return figure_store.FigureSeries(reference="x_ref" in shapes)

    def _add(self, sink: Sink) -> None:
        self.sinks.append(sink)
        self._all.append(sink)
        if sink.part is not None:
            self._parts[sink.name] = sink.part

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
        # the sinks get the logged ticks only (telemetry/log_rate.py: sampled, not averaged);
        # the events all
        logged, m = log_rate.sample(cols, self.written, n, self.log_stride)
        block = TelemetryBlock(logged, m, events, self.written * self.Tc, b * self.Tc,
                               first=self.written == 0 and n > 0, start_text=self._start_text(),
                               final=final, end_summary=summary if final else None,
                               last_t=self._last_t)
        for sink in list(self.sinks):
            try:
                sink.put(block)
            except SinkFailed as f:
                self._fail(sink.name, sink.part, f.message, sink)
            self._check_sinks()
        self.written = b
        if final:
            for sink in self.sinks:
                sink.drain()
            self._check_sinks()

    def _check_sinks(self) -> None:
        """Raise (in the main thread) the first failure of a sink's thread."""
        for sink in list(self.sinks):
            try:
                sink.check()
            except SinkFailed as f:
                self._fail(sink.name, sink.part, f.message, sink)

    def _fail(self, name: str, part: Path | None, message: str, sink: Sink | None = None) -> None:
        """A sink failed and stopped: record it, finish the other files, raise the one-line
        error."""
        self.failed[name] = message
        if sink is not None and sink in self.sinks:
            self.sinks.remove(sink)
        if part is not None:
            self._parts[name] = part
        self.abort()
        raise OutputError(str(part), message)

    def _start_text(self) -> str:
        i = self.run_info
        return (f"arm-testbed run: scenario {i.get('scenario', self.sc.name)}, controller "
                f"{i.get('controller', '')} [{i.get('kind', self.params.kind)}], seed {self.seed}, "
                f"{self.duration_s:g} s")

    # -- ending ----------------------------------------------------------------------------------
    def close(self, result, summary: dict | None = None) -> dict[str, str | None]:
        """Write the rest, finish every file and rename it; returns the final paths.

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
            for sink in self._all:
                if sink.target is not None and sink.name not in self.failed:
                    self.outputs.commit(sink.target)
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
        sinks, self.sinks = self.sinks, []
        try:
            for sink in sinks:
                failed = sink.finish(summary, stop)
                if failed is not None:
                    self.failed.setdefault(sink.name, failed)
        finally:
            if self._live is not None and not any(isinstance(s, RerunSink) for s in self._all):
                self._live.disconnect()  # spawned, but the episode never ticked

    def _raise_failure(self) -> None:
        for sink in self._all:
            if sink.name in self.failed:
                others = [str(s.target) for s in self._all
                          if s.target is not None and s.name not in self.failed]
                extra = f" ({', '.join(others)} complete)" if others else ""
                raise OutputError(str(self._parts.get(sink.name)), self.failed[sink.name] + extra)

    def paths(self) -> dict[str, str | None]:
        o = self.outputs
        return {"mcap": str(o.mcap) if o.mcap is not None else None,
                "rrd": str(o.rrd) if o.rrd is not None else None}


