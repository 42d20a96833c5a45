"""Metrics of the tracking task and of the joint limits, from the per-tick columns ``t``, ``x``
and ``x_ref`` alone, streamed in blocks of any size (maxima, counts and windows: no split of the
rows changes them, so a replayed log gives the run's numbers); ``track_err_rms`` is the episode
accumulator's sum (:mod:`arm_testbed.sim.episode_stats`, the one a sweep uses), passed in.

Tracking (a scenario with a ``[reference]``), e = x1 − r (rad):

- ``track_err_rms``: RMS of e over the episode; ``track_err_peak``: max |e|;
- ``settle_times_s``: per set-point of ``steps`` / ``min_jerk`` / ``trapezoidal`` (from its time
  ``times_s[k]`` to the next set-point's, or the end), the time after ``times_s[k]`` from which
  |e| stays below ``track_settle_tol_rad`` (0.05 rad) until the window ends; None where it does
  not (or the run ended before the window began).

Limits (a scenario with ``[limits]``):

- ``limit_violations``: the number of entries into violation (x1 outside ``joint_range_rad`` or
  |x2| > ``max_velocity_rad_s``; a run that starts outside counts one);
- ``limit_violation_max_rad``: the largest excess of x1 beyond the range (rad; 0 inside);
- ``time_at_limit_s``: time with x1 within 1 mrad of a range end or beyond it (s): the ticks
  there × T_c.
"""

from __future__ import annotations

import math

import numpy as np

from arm_testbed.model.limits import Limits
from arm_testbed.model.reference import Reference

TRACK_SETTLE_TOL_RAD = 0.05


class TaskStream:
    """Streamed tracking metrics; ``reduce(cols)`` takes rows in tick order. The limit
    metrics are counted by the episode accumulator (``lim``: the limits it is given)."""

    def __init__(self, reference: Reference, limits: Limits, period_s: float) -> None:
        self.ref, self.lim, self.Tc = reference, limits, float(period_s)
        self.n = 0
        self.e_peak = 0.0
        self.steps = tuple(reference.step_times())
        self.ends = (*self.steps[1:], math.inf)
        # per step window: [seen a row, time of the first row after the last row at or above
        # the tolerance (None while the last row seen is above), the last row seen is above]
        self.settle: list[list] = [[False, None, False] for _ in self.steps]

    def reduce(self, c: dict[str, np.ndarray]) -> None:
        t, x = c["t"], c["x"]
        n = len(t)
        if n == 0:
            return
        self.n += n
        if self.ref.posed:
            e = np.abs(x[:, 0] - c["x_ref"][:, 0])
            self.e_peak = max(self.e_peak, float(np.max(e)))
            for k, (t0, t1) in enumerate(zip(self.steps, self.ends, strict=True)):
                w = (t >= t0) & (t < t1)
                if np.any(w):
                    self._settle_window(self.settle[k], t[w], e[w])
    @staticmethod
    def _settle_window(st: list, t: np.ndarray, e: np.ndarray) -> None:
        """The next rows (t, |e|) of one step's window into its state ``st``."""
        if not st[0]:
            st[0], st[1], st[2] = True, float(t[0]), False
        above = np.flatnonzero(e >= TRACK_SETTLE_TOL_RAD)
        if above.size:
            k = int(above[-1])
            st[2] = k == len(t) - 1
            st[1] = None if st[2] else float(t[k + 1])
        elif st[2]:
            st[1], st[2] = float(t[0]), False

    def result(self, track_err_rms: float, limits: dict | None = None) -> dict:
        """The metrics; ``track_err_rms`` (rad) the accumulator's RMS of x1 − r, ``limits``
        its limit metrics (:meth:`arm_testbed.sim.episode_stats.EpisodeStats.limit_metrics`)."""
        out: dict = {}
        if self.ref.posed:
            out.update(track_err_rms=track_err_rms if self.n else float("nan"),
                       track_err_peak=self.e_peak if self.n else float("nan"),
                       settle_times_s=[st[1] - t0 if st[0] and st[1] is not None else None
                                       for st, t0 in zip(self.settle, self.steps, strict=True)],
                       track_settle_tol_rad=TRACK_SETTLE_TOL_RAD)
        if self.lim.posed:
            out.update(limits or {})
        return out


#: The metrics `replay` compares with the run's summary when both have them.
TASK_KEYS = ("track_err_rms", "track_err_peak", "settle_times_s", "limit_violations",
             "limit_violation_max_rad", "time_at_limit_s")


def task_from_record(record: dict) -> TaskStream | None:
    """The TaskStream of a logged run, from the scenario text in its reproduction record
    (None: no reference nor limits there, or a record that cannot be read)."""
    import tomllib

    from arm_testbed.errors import InputError
    from arm_testbed.model.config import Table
    from arm_testbed.model.limits import read_limits
    from arm_testbed.model.reference import read_reference

    try:
        root = tomllib.loads(str(record.get("scenario_toml") or ""))
        period = float(record.get("control_dt_s") or 0.0)
        ref = read_reference(Table(root.get("reference") or {}, "log scenario", "reference"))
        lim = read_limits(Table(root.get("limits") or {}, "log scenario", "limits"))
    except (tomllib.TOMLDecodeError, InputError, TypeError, ValueError, AttributeError):
        return None
    if period <= 0 or not (ref.posed or lim.posed):
        return None
    return TaskStream(ref, lim, period)
