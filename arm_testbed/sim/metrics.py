"""Metrics of one episode, computed from the per-tick columns alone (so a replayed log gives
exactly the numbers the run printed).

The columns arrive in blocks of any size (a run's blocks of ticks, a log's chunks):
:class:`MetricsStream` hands them to the episode's statistics accumulator
(:class:`arm_testbed.sim.episode_stats.EpisodeStats`, the one a sweep uses too), which sums row
by row in tick order, so the result does not depend on how the rows were split, and its memory
is O(final window), whatever the horizon.
"""

from __future__ import annotations

import numpy as np

from arm_testbed.sim.episode_stats import FINAL_WINDOW_S, SETTLE_LEVEL, EpisodeStats

__all__ = ["COLUMNS", "FINAL_WINDOW_S", "GROUP", "METRIC_KEYS", "SETTLED_FROM_S", "SETTLED_KEYS",
           "SETTLE_LEVEL", "MetricsStream", "episode_metrics", "settled_line"]

#: A reference block size (rows) for splitting columns; the metrics do not depend on any split.
GROUP = 1000
#: Start of the settled window (s): the paper's Fig. 8 errors are read after the transient.
SETTLED_FROM_S = 10.0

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
#: Columns the tracking and limit metrics read (``x_ref``: zeros where a log has none).
TASK_COLUMNS = ("t", "x", "x_ref")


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
    last row is still above). Sums and maxima run row by row (rows with NaN stay out of the
    maxima); the final window is a ring of (t, ‖x‖).

    Parameters
    ----------
    rho : float
        Torque limit ρ (N·m).
    settled_from_s : float
        Start of the settled window (s).

    ``update(cols)`` takes the next rows (a dict of column arrays, rows in tick order);
    ``result()`` the metrics of everything seen so far."""

    def __init__(self, rho: float, settled_from_s: float = SETTLED_FROM_S, task=None) -> None:
        """``task``: a :class:`arm_testbed.sim.task_metrics.TaskStream` (a scenario with a
        ``[reference]`` or ``[limits]``): its metrics are added to the result; None adds
        nothing. ``track_err_rms`` and the limit metrics are the accumulator's (the sums and
        counts a sweep makes too, row by row); the task's other metrics are maxima and windows,
        which no split of the rows changes."""
        self.rho = rho
        self.settled_from_s = float(settled_from_s)
        self.task = task
        self.track = task is not None and task.ref.posed
        lim = task.lim if task is not None and task.lim.posed else None
        self.stats = EpisodeStats(rho, self.settled_from_s, track=self.track, limits=lim,
                                  period_s=task.Tc if task is not None else 0.0)

    @property
    def rows(self) -> int:
        """Rows seen so far."""
        return self.stats.rows

    def update(self, cols: dict[str, np.ndarray]) -> None:
        """Add the next rows (a dict of column arrays in tick order; ``d_load`` optional)."""
        self.stats.update(cols)
        if self.task is not None and len(cols["t"]):
            n = len(cols["t"])
            self.task.reduce({k: np.asarray(cols[k]) if k in cols else np.zeros((n, 2))
                              for k in TASK_COLUMNS})

    def result(self) -> dict[str, float | int | None]:
        """The metrics of every row seen so far."""
        if self.rows == 0:
            out = {k: (0 if k == "mode_switches" else float("nan")) for k in METRIC_KEYS}
            out.update({k: None for k in SETTLED_KEYS}, settled_from_s=self.settled_from_s,
                       settled_window_too_short=True, d_load_rms=float("nan"))
        else:
            out = self.stats.metrics()
        if self.task is not None:  # tracking and limits (sim/task_metrics.py)
            out.update(self.task.result(self.stats.track_err_rms(), self.stats.limit_metrics()))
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
