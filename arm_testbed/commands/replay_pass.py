"""One streamed pass over a log for `arm-testbed replay`: blocks of rows taken on demand (by
the metrics, the Rerun recording and --verify's comparison), so memory does not grow with the
log's length."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from arm_testbed.sim.metrics import MetricsStream


class LogPass:
    """One pass over a log, block by block (bounded memory): the metrics stream and, with
    ``rrd``, the Rerun recording (written as ``.part``, renamed by :meth:`finish`). The blocks
    are pulled by :meth:`drain` or, for --verify, row by row by :meth:`take` as the
    re-simulation produces its own; ``on_event`` sees every mode switch read."""

    def __init__(self, log, rho: float, settled_from_s: float, rrd: Path | None = None,
                 task=None) -> None:
        """``task``: the run's tracking / limit metrics (sim/task_metrics.py), or None."""
        self.log = log
        self.rho = rho
        self.metrics = MetricsStream(rho, settled_from_s, task)
        self.rrd_path = rrd
        self._rrd = None
        self._blocks = log.blocks()
        self._buf: list[dict[str, np.ndarray]] = []  # rows read but not yet taken
        self._have = 0
        self.ended = False
        self.on_event = None

    def _next(self) -> bool:
        """Read the next block; False at the end of the log."""
        if self.ended:
            return False
        b = next(self._blocks, None)
        if b is None:
            self.ended = True
            return False
        if b.ticks:
            self.metrics.update(b.columns)
            self._buf.append(b.columns)
            self._have += b.ticks
        if self.rrd_path is not None:
            self._rrd_log().write(b.columns, 0, b.ticks, b.events)
        if self.on_event is not None:
            for ev in b.events:
                self.on_event(ev)
        return True

    def take(self, n: int) -> dict[str, np.ndarray] | None:
        """The next ``n`` rows (fewer at the end of the log; None when none are left)."""
        while self._have < n and self._next():
            pass
        m = min(n, self._have)
        if m == 0:
            self._buf.clear()
            return None
        parts, need = [], m
        while need:
            blk = self._buf[0]
            k = len(blk["t"])
            if k <= need:
                parts.append(self._buf.pop(0))
                need -= k
            else:
                parts.append({c: v[:need] for c, v in blk.items()})
                self._buf[0] = {c: v[need:] for c, v in blk.items()}
                need = 0
        self._have -= m
        if len(parts) == 1:
            return parts[0]
        return {c: np.concatenate([p[c] for p in parts]) for c in parts[0] if all(c in p for p in parts)}

    def exhausted(self) -> bool:
        """Whether every row of the log has been taken (reads ahead to find out)."""
        while self._have == 0 and self._next():
            pass
        return self._have == 0

    def drain(self) -> None:
        """Read the rest of the log (rows not taken are dropped)."""
        while self._next():
            self._buf.clear()
            self._have = 0
        self._buf.clear()
        self._have = 0

    def _rrd_log(self):
        if self._rrd is None:
            from arm_testbed.telemetry.outputs import part_path
            from arm_testbed.telemetry.rerun_log import RerunLog

            self.rrd_path.parent.mkdir(parents=True, exist_ok=True)
            shape = self.log.shapes.get("x") or (2,)
            name = Path(self.log.path).name.removesuffix(".part").removesuffix(".mcap")
            self._rrd = RerunLog(part_path(self.rrd_path), geometry=self.log.geometry or {},
                                 rho=self.rho, n_states=int(shape[0]) if shape else 1,
                                 recording_name=name, reference="x_ref" in self.log.shapes)
        return self._rrd

    def finish(self) -> None:
        """Read what is left, end the recording (the run's stop, then close and rename)."""
        self.drain()
        if self.rrd_path is not None:
            from arm_testbed.telemetry.outputs import part_path

            rec = self._rrd_log()
            stop = self.log.stop_event()
            rec.write({}, 0, 0, [stop] if stop else [])
            rec.close()
            self._rrd = None
            part_path(self.rrd_path).replace(self.rrd_path)

    def abort(self) -> None:
        """Close a recording left open by an error (its .part is kept)."""
        if self._rrd is not None:
            rec, self._rrd = self._rrd, None
            rec.close()
