"""Metrics of one episode, computed from the per-tick columns alone (so a replayed log gives
exactly the numbers the run printed).

The columns arrive in blocks of any size (a run's blocks of ticks, a log's chunks):
:class:`MetricsStream` regroups them into fixed groups of ``GROUP`` ticks aligned on the tick
index before reducing, so the result does not depend on how the rows were split, and its memory
is O(GROUP + final window), whatever the horizon.
"""

from __future__ import annotations

import math

import numpy as np

from arm_testbed.model.portable_linalg import row_norms

#: Window at the end of an episode over which x_final averages ‖x‖ (s).
FINAL_WINDOW_S = 5.0
#: Rows reduced together (sums of squares, maxima); fixed so that results are reproducible.
GROUP = 1000
#: Start of the settled window (s): the paper's Fig. 8 errors are read after the transient.
SETTLED_FROM_S = 10.0
#: ‖x‖ level that settle_time_s refers to (the time after which ‖x‖ stays below it).
SETTLE_LEVEL = 0.1

#: Metrics of the settled window (added after logs existed: replay compares them when present).
SETTLED_KEYS = ("settled_from_s", "dob_err_rms_settled", "nn_err_rms_settled", "x_peak_settled",
                "settle_time_s", "dob_err_peak_settled", "nn_err_peak_settled",
                "settled_window_too_short")
METRIC_KEYS = (
    "x_rms", "x_final", "dob_err_rms", "nn_err_rms", "saturation_fraction", "u_max",
    "applied_max", "theta_norm_max", "mode_switches", *SETTLED_KEYS,
)
#: Columns the metrics read.
COLUMNS = ("t", "x", "mode", "d0", "d0_hat", "f", "nn", "u", "sat_u", "theta_norm", "d_load")


class MetricsStream:
    """x_rms: RMS of ‖x‖; x_final: mean ‖x‖ over the last 5 s; dob_err_rms: RMS of d0 − d̂0;
    nn_err_rms: RMS of f − θ̂ᵀξ; saturation_fraction: ticks with |u| > ρ (N·m); u_max: max |u|;
    applied_max: max |sat(u)| as applied (≤ ρ); theta_norm_max: max ‖θ̂‖; mode_switches;
    d_load_rms: RMS of the load torque at the joint (N·m, 0 without one).

    Settled window (rows with t ≥ ``settled_from_s``, default 10 s, the part of the run the
    paper's Fig. 8 shows after the transient): dob_err_rms_settled, nn_err_rms_settled (RMS over
    the window), x_peak_settled (max ‖x‖ over it), dob_err_peak_settled and nn_err_peak_settled
    (max |d0 − d̂0|, max |f − θ̂ᵀξ| over it: the scale a figure shows); ``None`` when the run
    ends before the window.
    settle_time_s: the time of the first row after the last row with ‖x‖ ≥ 0.1 (the time after
    which ‖x‖ stays below 0.1; the first row's time if it never reaches 0.1, ``None`` if the
    last row is still above). All are sums, maxima and one time kept per group: O(1) memory.

    ``update(cols)`` takes the next rows (a dict of column arrays, rows in tick order);
    ``result()`` the metrics of everything seen so far."""

    def __init__(self, rho: float, settled_from_s: float = SETTLED_FROM_S, task=None) -> None:
        """``task``: a :class:`arm_testbed.sim.task_metrics.TaskStream` (a scenario with a
        ``[reference]`` or ``[limits]``): its metrics are reduced in the same groups and added
        to the result; None adds nothing."""
        self.rho = rho
        self.task = task
        self._cols = COLUMNS + (("x_ref",) if task is not None else ())
        self.settled_from_s = float(settled_from_s)
        self._settled = {"n": 0, "dob2": 0.0, "nn2": 0.0, "x_peak": -math.inf,
                         "dob_peak": -math.inf, "nn_peak": -math.inf}
        self._t_first: float | None = None
        self._above_last: bool = False  # the last row seen had ‖x‖ ≥ SETTLE_LEVEL
        self._settle_t: float | None = None  # first row after the last row above the level
        self.rows = 0
        self._pending: list[dict[str, np.ndarray]] = []
        self._pending_rows = 0
        self._sums = {"x2": 0.0, "dob2": 0.0, "nn2": 0.0, "load2": 0.0}
        self._sat = 0
        self._max = {"u": 0.0, "sat_u": 0.0, "theta_norm": -math.inf}
        self._switches = 0
        self._last_mode: int | None = None
        self._tail_t: list[np.ndarray] = []  # the last FINAL_WINDOW_S of (t, ‖x‖)
        self._tail_x: list[np.ndarray] = []

    def update(self, cols: dict[str, np.ndarray]) -> None:
        n = len(cols["t"])
        if n == 0:
            return
        # d_load: zeros for columns without it (a log of a run that posed no load)
        self._pending.append({k: np.asarray(cols[k]) if k in cols else
                              np.zeros((n, 2) if k == "x_ref" else n) for k in self._cols})
        self._pending_rows += n
        while self._pending_rows >= GROUP - self.rows % GROUP:
            self._reduce(GROUP - self.rows % GROUP)

    def _take(self, n: int) -> dict[str, np.ndarray]:
        out: dict[str, list[np.ndarray]] = {k: [] for k in self._cols}
        need = n
        while need:
            blk = self._pending[0]
            m = len(blk["t"])
            if m <= need:
                self._pending.pop(0)
                part = blk
            else:
                part = {k: v[:need] for k, v in blk.items()}
                self._pending[0] = {k: v[need:] for k, v in blk.items()}
                m = need
            for k in self._cols:
                out[k].append(part[k])
            need -= m
        self._pending_rows -= n
        return {k: np.concatenate(v) for k, v in out.items()}

    def _reduce(self, n: int) -> None:
        c = self._take(n)
        if self.task is not None:
            self.task.reduce(c)
        xn = row_norms(c["x"])
        self._sums["x2"] += float(np.sum(np.square(xn)))
        self._sums["dob2"] += float(np.sum(np.square(c["d0"] - c["d0_hat"])))
        self._sums["nn2"] += float(np.sum(np.square(c["f"] - c["nn"])))
        self._sums["load2"] += float(np.sum(np.square(c["d_load"])))
        self._sat += int(np.count_nonzero(np.abs(c["u"]) > self.rho))
        self._max["u"] = max(self._max["u"], float(np.max(np.abs(c["u"]))))
        self._max["sat_u"] = max(self._max["sat_u"], float(np.max(np.abs(c["sat_u"]))))
        self._max["theta_norm"] = max(self._max["theta_norm"], float(np.max(c["theta_norm"])))
        modes = c["mode"]
        if self._last_mode is not None:
            self._switches += int(modes[0] != self._last_mode)
        self._switches += int(np.count_nonzero(np.diff(modes)))
        self._last_mode = int(modes[-1])
        t = c["t"]
        if self._t_first is None:
            self._t_first = float(t[0])
            self._settle_t = self._t_first
        late = t >= self.settled_from_s
        if np.any(late):
            st = self._settled
            dob = (c["d0"] - c["d0_hat"])[late]
            nn = (c["f"] - c["nn"])[late]
            st["n"] += int(np.count_nonzero(late))
            st["dob2"] += float(np.sum(np.square(dob)))
            st["nn2"] += float(np.sum(np.square(nn)))
            st["x_peak"] = max(st["x_peak"], float(np.max(xn[late])))
            st["dob_peak"] = max(st["dob_peak"], float(np.max(np.abs(dob))))
            st["nn_peak"] = max(st["nn_peak"], float(np.max(np.abs(nn))))
        above = np.flatnonzero(xn >= SETTLE_LEVEL)
        if above.size:
            k = int(above[-1])
            self._above_last = k == n - 1
            self._settle_t = None if self._above_last else float(t[k + 1])
        elif self._above_last:  # the previous group ended above: this group's first row
            self._above_last = False
            self._settle_t = float(t[0])
        self._tail_t.append(c["t"])
        self._tail_x.append(xn)
        t_end = float(c["t"][-1])
        while len(self._tail_t) > 1 and self._tail_t[1][0] < t_end - FINAL_WINDOW_S - 1.0:
            self._tail_t.pop(0)
            self._tail_x.pop(0)
        self.rows += n

    def result(self) -> dict[str, float | int | None]:
        if self._pending_rows:
            self._reduce(self._pending_rows)  # a last, partial group
        if self.rows == 0:
            out = {k: (0 if k == "mode_switches" else float("nan")) for k in METRIC_KEYS}
            out.update({k: None for k in SETTLED_KEYS}, settled_from_s=self.settled_from_s,
                       settled_window_too_short=True, d_load_rms=float("nan"))
            if self.task is not None:
                out.update(self.task.result())
            return out
        t = np.concatenate(self._tail_t)
        xn = np.concatenate(self._tail_x)
        final = t >= t[-1] - FINAL_WINDOW_S + 1e-12
        n = self.rows
        ns = self._settled["n"]
        out = {
            "x_rms": math.sqrt(self._sums["x2"] / n),
            "x_final": float(np.mean(xn[final])),
            "dob_err_rms": math.sqrt(self._sums["dob2"] / n),
            "nn_err_rms": math.sqrt(self._sums["nn2"] / n),
            "saturation_fraction": self._sat / n,
            "u_max": self._max["u"],
            "applied_max": self._max["sat_u"],
            "theta_norm_max": self._max["theta_norm"],
            "mode_switches": self._switches,
            "settled_from_s": self.settled_from_s,
            "dob_err_rms_settled": math.sqrt(self._settled["dob2"] / ns) if ns else None,
            "nn_err_rms_settled": math.sqrt(self._settled["nn2"] / ns) if ns else None,
            "x_peak_settled": self._settled["x_peak"] if ns else None,
            "settle_time_s": self._settle_t,
            "dob_err_peak_settled": self._settled["dob_peak"] if ns else None,
            "nn_err_peak_settled": self._settled["nn_peak"] if ns else None,
            # the *_settled values are None: the episode ended before settled_from_s
            "settled_window_too_short": ns == 0,
            # RMS of the load torque at the joint (N·m; 0 without one): not in METRIC_KEYS,
            # which replay compares with older logs
            "d_load_rms": math.sqrt(self._sums["load2"] / n),
        }
        if self.task is not None:  # tracking and limits (sim/task_metrics.py)
            out.update(self.task.result())
        return out


def episode_metrics(cols: dict[str, np.ndarray], rho: float,
                    settled_from_s: float = SETTLED_FROM_S) -> dict[str, float | int | None]:
    """The metrics of whole columns (see :class:`MetricsStream`)."""
    m = MetricsStream(rho, settled_from_s)
    m.update(cols)
    return m.result()


def settled_line(m: dict) -> str:
    """The settled-window line `run` and `replay` print (no leading spaces)."""
    def g(v) -> str:
        return "—" if v is None else f"{v:.3g}"

    return (f"after t = {m['settled_from_s']:g} s: dob_err_rms {g(m['dob_err_rms_settled'])}   "
            f"nn_err_rms {g(m['nn_err_rms_settled'])}   max |x| {g(m['x_peak_settled'])};   "
            f"|x| < 0.1 from t = {g(m['settle_time_s'])} s")
