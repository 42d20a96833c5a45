"""Where a run's telemetry goes: one sink per file, behind one protocol (:class:`Sink`).

:class:`~arm_testbed.telemetry.outputs.Telemetry` cuts the episode's rows into blocks and hands
each sink the same :class:`TelemetryBlock` (the rows, the events that fall in them, what the
first and the last block carry). A sink writes it on a thread of its own (:class:`BlockWriter`,
when ``overlap``) or in the caller's thread, and owns its failure: how a failed write is told in
one line and what of the file is kept. The MCAP sink (:class:`McapSink`) builds its own event
messages (mode switches, scene, /run/log); the Rerun sink (:class:`RerunSink`) takes the events
as they are.
"""

from __future__ import annotations

import errno
import math
import queue
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

#: Blocks a writer thread may hold queued before the episode waits for it.
QUEUE_BLOCKS = 2


class SinkFailed(Exception):
    """A sink's write failed and the sink has stopped (its file cut back to what is whole);
    ``message`` is the one-line account: what failed, what is kept."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


@dataclass
class TelemetryBlock:
    """One block for the sinks: rows [0, n) of ``cols`` (simulated time ``t0`` .. ``t1``, s),
    the events (dicts: ``t``, ``kind`` "mode_switch" or "stop", …) in them, ``first`` for the
    run's first rows, ``start_text`` (the run's opening log line), and on the last block
    ``end_summary`` (the run's summary, None for an aborted run) and ``last_t`` (the last
    row's time, s, None without rows)."""

    cols: dict
    n: int
    events: list[dict]
    t0: float
    t1: float
    first: bool
    start_text: str
    final: bool = False
    end_summary: dict | None = None
    last_t: float | None = None


class Sink(Protocol):
    """A telemetry file being written.

    Attributes
    ----------
    name : str
        Short name ("mcap", "rrd"): the key of ``Telemetry.failed``.
    part, target : Path or None
        The file as named while written (``.part``), and its final name.
    """

    #: Short name ("mcap", "rrd"): the key of ``Telemetry.failed``.
    name: str
    #: The file as named while written (``.part``), and its final name; None for none.
    part: Path | None
    target: Path | None

    def put(self, block: TelemetryBlock) -> None:
        """Write (or queue) a block.

        Parameters
        ----------
        block : TelemetryBlock
            The rows and events to write.

        Raises
        ------
        SinkFailed
            Where a write failed (the sink has stopped).
        """

    def drain(self) -> None:
        """Wait until every queued block is written (or dropped after a failure)."""

    def check(self) -> None:
        """Raise what the sink's thread met, if anything.

        Raises
        ------
        SinkFailed
            For a failed write.
        """

    def finish(self, summary: dict | None, stop: dict | None) -> str | None:
        """Write every queued block, finish and close the file.

        Parameters
        ----------
        summary : dict or None
            The run's summary (None for an aborted run).
        stop : dict or None
            The stop event (``t`` s, ``reason``, ``detail``), None when the run ran to its end.

        Returns
        -------
        str or None
            A failed write's one-line account (never raised); None: the file is whole.
        """


def describe(exc: BaseException) -> str:
    """An OSError in words: 'no space left on device (ENOSPC)'."""
    if isinstance(exc, OSError) and exc.errno is not None:
        name = errno.errorcode.get(exc.errno, str(exc.errno))
        return f"{exc.strerror or exc} ({name})"
    return str(exc)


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


class McapSink:
    """The run's MCAP log (:class:`~arm_testbed.telemetry.mcap_log.McapLog`). A failed write
    cuts the file back to its last complete chunk (a valid prefix that ``replay`` reads) and
    stops the sink; the account names the simulated time the kept prefix reaches."""

    name = "mcap"

    def __init__(self, part: Path, target: Path, *, record: dict, run_info: dict,
                 shapes: dict, geometry: dict, overlap: bool, log_stride: int = 1,
                 figure=None) -> None:
        from arm_testbed.telemetry.mcap_log import McapLog

        self.part, self.target = part, target
        from arm_testbed.telemetry.figure_store import COLUMNS

        # the figure's series of the logged ticks (telemetry/figure_store.py), stored at the end
        self.figure = figure
        self._figure_cols = tuple(k for k in COLUMNS if k in shapes)
        self._logged = 0  # logged ticks written
        self._kept_t = 0.0  # simulated time up to which the file is complete (s)
        try:
            self.log: McapLog | None = McapLog(part, record=record, run_info=run_info,
                                               shapes=shapes, geometry=geometry,
                                               log_stride=log_stride)
        except OSError as exc:
            self.log = None
            raise SinkFailed(write_failed(exc, 0.0)) from None
        self._good = self.log.flushed_size()  # bytes known complete
        self._thread = BlockWriter(self.name, self._write) if overlap else None

    def put(self, block: TelemetryBlock) -> None:
        """See :meth:`Sink.put` (``block``: the rows and events to write)."""
        if self.log is None:
            return
        if self._thread is not None:
            self._thread.put(block)
            return
        try:
            self._write(block)
        except OSError as exc:
            raise self._stopped(exc) from None

    def drain(self) -> None:
        """See :meth:`Sink.drain`."""
        if self._thread is not None:
            self._thread.drain()

    def check(self) -> None:
        """See :meth:`Sink.check` (raises SinkFailed for a failed write)."""
        w = self._thread
        if w is not None and w.error is not None and self.log is not None:
            if not isinstance(w.error, OSError):
                raise w.error
            raise self._stopped(w.error)

    def _stopped(self, exc: BaseException) -> SinkFailed:
        self.log = None  # abandoned (cut back by _write): nothing more goes into it
        if self._thread is not None:
            self._thread.stop()
        return SinkFailed(write_failed(exc, self._kept_t))

    def _write(self, block: TelemetryBlock) -> None:
        """One block into the file (the writer thread); on a failed write the file is cut back
        to its last complete chunk, and the error raised."""
        log = self.log
        try:
            log.write(block.cols, 0, block.n, self._messages(block))
            good = log.flushed_size()  # the block reaches the OS now, errors included
        except OSError:
            log.abandon(self._good)
            raise
        self._good, self._kept_t = good, block.t1
        if self.figure is not None and block.n:
            self.figure.update(self._logged, {k: block.cols[k][:block.n] for k in self._figure_cols})
        self._logged += block.n

    def _messages(self, block: TelemetryBlock) -> list[tuple[str, int, bytes]]:
        """The block's event messages: the initial mode, scene and start line with the first
        rows, each mode switch (mode, scene, log line) and stop (log line), the end line."""
        from foxglove_schemas_protobuf.Log_pb2 import Log

        m = self.log
        msgs = []
        if block.first:
            m0 = int(block.cols["mode"][0])
            msgs += [m.mode_message(0.0, 0, m0), m.scene_message(0.0, m0),
                     m.log_message(0.0, block.start_text)]
        for ev in block.events:
            t = float(ev["t"])
            if ev.get("kind") == "mode_switch":
                msgs += [m.mode_message(t, int(ev["from"]), int(ev["to"])),
                         m.scene_message(t, int(ev["to"])),
                         m.log_message(t, f"mode {ev['from']} -> {ev['to']}")]
            elif ev.get("kind") == "stop":
                msgs.append(m.log_message(t, f"stopped: {ev.get('reason')} "
                                             f"({ev.get('detail', '')})", Log.WARNING))
        if block.final and block.end_summary is not None:
            t_last = max([block.last_t if block.last_t is not None else 0.0]
                         + [ev["t"] for ev in block.events])
            msgs.append(m.log_message(t_last, end_text(block.end_summary), Log.INFO))
        return msgs

    def finish(self, summary: dict | None, stop: dict | None) -> str | None:
        """See :meth:`Sink.finish` (``summary``, ``stop``; returns a failed write's account or None)."""
        failed = None
        w, self._thread = self._thread, None
        if w is not None:
            w.stop()
            if w.error is not None and self.log is not None:
                self.log = None  # abandoned by its thread (cut back to its last chunk)
                failed = write_failed(w.error, self._kept_t)
        if self.log is not None:
            try:
                self.log.close(summary, stop, attachments=self._attachments(summary))
            except OSError as exc:
                failed = (f"write failed while closing: {describe(exc)}; the chunks before it "
                          "are readable by arm-testbed replay")
        return failed


    def _attachments(self, summary: dict | None) -> list[tuple[str, str, bytes]]:
        """The figure's series (telemetry/figure_store.py), for a log that ends with a summary."""
        if self.figure is None or summary is None:
            return []
        from arm_testbed.telemetry import figure_store

        return [(figure_store.ATTACHMENT, figure_store.MEDIA_TYPE, figure_store.encode(self.figure))]



class RerunSink:
    """The run's Rerun recording (:class:`~arm_testbed.telemetry.rerun_log.RerunLog`), to a
    ``.rrd`` and/or a live viewer. Rerun writes from its own (Rust) thread and reports a failed
    write only when the recording is flushed: :meth:`finish` tells it in one line, the file
    kept as far as it got."""

    name = "rrd"

    def __init__(self, part: Path | None, target: Path | None, *, geometry: dict, rho: float,
                 n_states: int, recording_name: str, live, overlap: bool,
                 reference: bool = False) -> None:
        from arm_testbed.telemetry.rerun_log import RerunLog

        self.part, self.target = part, target
        self.log = RerunLog(part, geometry=geometry, rho=rho, n_states=n_states,
                            recording_name=recording_name, live=live, reference=reference)
        self._thread = BlockWriter(self.name, self.log.write) if overlap else None

    def put(self, block: TelemetryBlock) -> None:
        """See :meth:`Sink.put` (``block``: the rows and events to write)."""
        if self._thread is not None:
            self._thread.put(block.cols, 0, block.n, block.events)
        else:
            self.log.write(block.cols, 0, block.n, block.events)

    def drain(self) -> None:
        """See :meth:`Sink.drain`."""
        if self._thread is not None:
            self._thread.drain()

    def check(self) -> None:
        """See :meth:`Sink.check` (raises SinkFailed for a failed write)."""
        if self._thread is not None and self._thread.error is not None:
            raise self._thread.error

    def finish(self, summary: dict | None, stop: dict | None) -> str | None:
        """See :meth:`Sink.finish` (``summary``, ``stop``; returns a failed write's account or None)."""
        w, self._thread = self._thread, None
        if w is not None:
            w.stop()
        try:
            self.log.close()
        except (OSError, RuntimeError) as exc:  # Rerun's sink reports at flush
            return f"write failed: {describe(exc)}; the recording is kept as far as it got"
        return None


def write_failed(exc: BaseException, t_kept: float) -> str:
    """The one-line account of a failed MCAP write: what failed and what is kept."""
    return (f"write failed: {describe(exc)}; the log up to t = {t_kept:g} s is kept in this file "
            "(arm-testbed replay reads it)")


def end_text(s: dict) -> str:
    """The run's closing /run/log line, from its summary."""
    def f(v):
        return f"{v:.4g}" if isinstance(v, float) and math.isfinite(v) else str(v)

    return (f"finished: status {s.get('status')}, x_rms {f(s.get('x_rms'))}, dob_err_rms "
            f"{f(s.get('dob_err_rms'))}, nn_err_rms {f(s.get('nn_err_rms'))}, saturation "
            f"{f(s.get('saturation_fraction'))}")
