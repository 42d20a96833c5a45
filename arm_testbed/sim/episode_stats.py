"""The statistics accumulator of one episode, the single one behind a run's metrics
(:mod:`arm_testbed.sim.metrics`), the batched sweep engine's lockstep loop
(:mod:`arm_testbed.sim.batch_episodes`) and the one-episode-at-a-time sweep engine
(:mod:`arm_testbed.sim.sweep_stats`).

Its state is explicit: a float64 vector ``state`` (layout ``S_*``), the final window's
(t, ‖x‖) ring ``tail_t``/``tail_x`` and, for a sweep, ``x2grid`` (‖x‖² at the decimated grid
ticks). :func:`accumulate` adds a block of rows (compiled, ``nogil``: the batch calls it from its
episode threads); :func:`merge_grid` folds an episode's grid into a sweep's sums;
:class:`EpisodeStats` holds the state and finishes it into the statistics.

Every sum runs row by row in tick order (and ‖x‖² over the columns from 0 up), so the result
does not depend on how the rows were split into blocks, and it is the formulation the sweep's
reference digests were made with (tests/data/sweep_reference.json).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from arm_testbed.model.limits import Limits

#: Window at the end of an episode over which x_final averages ‖x‖ (s).
FINAL_WINDOW_S = 5.0
#: ‖x‖ level that settle_time_s refers to (the time after which ‖x‖ stays below it).
SETTLE_LEVEL = 0.1

#: ``state`` layout: rows seen; Σ‖x‖², Σ(d0 − d̂0)², Σ(f − θ̂ᵀξ)², Σ d_load²; ticks with
#: |u| > ρ; max |u|, max |sat(u)|, max ‖θ̂‖; mode switches, the last mode; the settled window's
#: rows, Σ(d0 − d̂0)², Σ(f − θ̂ᵀξ)², max ‖x‖, max |d0 − d̂0|, max |f − θ̂ᵀξ|; the first row's t,
#: whether the last row had ‖x‖ ≥ SETTLE_LEVEL, the settle time (NaN: not settled); the L2-gain
#: sums Σ‖z‖², Σ(d1² + d2² + d3²); the tail ring's first index and length; the tracking sum
#: Σ(x1 − r)² (rad²; 0 without a reference); the joint limits' entries into violation, the
#: largest excess of x1 beyond the range (rad), the ticks at a range end (within
#: AT_LIMIT_TOL_RAD) or beyond, whether the last row violated (all 0 without limits).
(S_ROWS, S_X2, S_DOB2, S_NN2, S_LOAD2, S_SAT, S_U_MAX, S_APPLIED_MAX, S_THETA_MAX, S_SWITCHES,
 S_LAST_MODE, S_SET_N, S_SET_DOB2, S_SET_NN2, S_SET_X_PEAK, S_SET_DOB_PEAK, S_SET_NN_PEAK,
 S_T_FIRST, S_ABOVE_LAST, S_SETTLE_T, S_L2_NUM, S_L2_DEN, S_TAIL_START, S_TAIL_LEN,
 S_TRACK2, S_LIM_VIOL, S_LIM_MAX, S_LIM_AT, S_LIM_WAS) = range(29)
N_STATE = 29
#: x1 this close to a range end (rad) counts as at the limit (time_at_limit_s).
AT_LIMIT_TOL_RAD = 1e-3
#: The metrics of the joint limits (a scenario that poses ``[limits]``).
LIMIT_KEYS = ("limit_violations", "limit_violation_max_rad", "time_at_limit_s")
#: Initial capacity of the tail ring (rows; it grows when the window holds more).
TAIL_ROWS = 4096


def initial_state() -> np.ndarray:
    """The state of an episode with no row yet."""
    st = np.zeros(N_STATE)
    st[[S_THETA_MAX, S_SET_X_PEAK, S_SET_DOB_PEAK, S_SET_NN_PEAK]] = -math.inf
    st[[S_T_FIRST, S_SETTLE_T]] = math.nan
    return st


@njit(nogil=True, cache=True)
def accumulate(state, tail_t, tail_x, x2grid, grid_ticks, j0, rows, t, x, mode, d0, d0_hat, f,
               nn, u, sat_u, theta_norm, d_load, z, d1, d2, d3, rho, settled_from, x_ref,
               lim, lo, hi, vmax):
    """Add rows j0 .. rows − 1 of a block (the next ticks of the episode, in order) to
    ``state``; returns the rows added: fewer than asked when the tail ring is full (the caller
    grows it with :meth:`EpisodeStats.grow_tail` and calls again from there).

    ``t`` (s), ``x`` (rows, n) (rad, rad/s), ``mode`` 1-based, the observer's ``d0``/``d0_hat``
    and the network's ``f``/``nn`` (N·m), the command ``u`` and the applied ``sat_u`` (N·m),
    ``theta_norm``, ``d_load`` (N·m); ``x2grid`` gets ‖x‖² at ticks k with k % grid_ticks = 0
    (an empty grid: none). With ``z`` of these rows (rows, p), the L2-gain sums over the
    recorded performance output z = C1_i x + C2_i (ω − ω̂) and the recorded d1, d2,
    d3 = sat(u) − u (an empty ``z``: none). With ``x_ref`` of these rows (rows, n) (r rad,
    ṙ rad/s), the tracking sum Σ(x1 − r)² (an empty ``x_ref``: none). With ``lim``, the
    joint limits' counts: x1 outside [lo, hi] (rad; ±inf: no range) or |x2| > vmax (rad/s;
    inf: no velocity limit) is a violation, counted once per entry (a first row outside
    counts one); the largest x1 excess beyond the range; rows with x1 within
    AT_LIMIT_TOL_RAD of a range end or beyond."""
    n = x.shape[1]
    l2 = z.shape[0] > 0
    track = x_ref.shape[0] > 0
    n_grid = x2grid.shape[0]
    cap = tail_t.shape[0]
    for j in range(j0, rows):
        tj = t[j]
        keep_from = tj - FINAL_WINDOW_S + 1e-12  # earlier rows are out of any final window
        ts = int(state[S_TAIL_START])
        tl = int(state[S_TAIL_LEN])
        while tl > 0 and tail_t[ts] < keep_from:
            ts = (ts + 1) % cap
            tl -= 1
        state[S_TAIL_START] = ts
        state[S_TAIL_LEN] = tl
        if tl == cap:
            return j
        s = 0.0
        for c in range(n):
            s += x[j, c] * x[j, c]
        xn = math.sqrt(s)
        w = (ts + tl) % cap
        tail_t[w] = tj
        tail_x[w] = xn
        state[S_TAIL_LEN] = tl + 1
        k = int(state[S_ROWS])
        if n_grid > 0 and k % grid_ticks == 0 and k // grid_ticks < n_grid:
            x2grid[k // grid_ticks] = s
        state[S_X2] += s
        dob = d0[j] - d0_hat[j]
        net = f[j] - nn[j]
        state[S_DOB2] += dob * dob
        state[S_NN2] += net * net
        state[S_LOAD2] += d_load[j] * d_load[j]
        au = abs(u[j])
        if au > rho:
            state[S_SAT] += 1
        if au > state[S_U_MAX]:
            state[S_U_MAX] = au
        if abs(sat_u[j]) > state[S_APPLIED_MAX]:
            state[S_APPLIED_MAX] = abs(sat_u[j])
        if theta_norm[j] > state[S_THETA_MAX]:
            state[S_THETA_MAX] = theta_norm[j]
        m = mode[j]
        if k == 0:
            state[S_T_FIRST] = tj
            state[S_SETTLE_T] = tj
        elif m != state[S_LAST_MODE]:
            state[S_SWITCHES] += 1
        state[S_LAST_MODE] = m
        if tj >= settled_from:
            state[S_SET_N] += 1
            state[S_SET_DOB2] += dob * dob
            state[S_SET_NN2] += net * net
            if xn > state[S_SET_X_PEAK]:
                state[S_SET_X_PEAK] = xn
            if abs(dob) > state[S_SET_DOB_PEAK]:
                state[S_SET_DOB_PEAK] = abs(dob)
            if abs(net) > state[S_SET_NN_PEAK]:
                state[S_SET_NN_PEAK] = abs(net)
        if xn >= SETTLE_LEVEL:
            state[S_ABOVE_LAST] = 1.0
            state[S_SETTLE_T] = math.nan
        elif state[S_ABOVE_LAST] != 0.0:
            state[S_ABOVE_LAST] = 0.0
            state[S_SETTLE_T] = tj
        if l2:
            zz = 0.0
            for q in range(z.shape[1]):
                zz += z[j, q] * z[j, q]
            state[S_L2_NUM] += zz
            state[S_L2_DEN] += d1[j] * d1[j] + d2[j] * d2[j] + d3[j] * d3[j]
        if track:
            te = x[j, 0] - x_ref[j, 0]
            state[S_TRACK2] += te * te
        if lim:
            q = x[j, 0]
            ex = lo - q
            if q - hi > ex:
                ex = q - hi
            if not ex > 0.0:
                ex = 0.0
            bad = ex > 0.0 or abs(x[j, 1]) > vmax
            if bad and state[S_LIM_WAS] == 0.0:
                state[S_LIM_VIOL] += 1
            state[S_LIM_WAS] = 1.0 if bad else 0.0
            if ex > state[S_LIM_MAX]:
                state[S_LIM_MAX] = ex
            if q <= lo + AT_LIMIT_TOL_RAD or q >= hi - AT_LIMIT_TOL_RAD:
                state[S_LIM_AT] += 1
        state[S_ROWS] = k + 1
    return rows


@njit(nogil=True, cache=True)
def tail_mean(state, tail_t, tail_x):
    """Mean ‖x‖ over the rows with t ≥ t_last − FINAL_WINDOW_S + 1e-12, summed in tick order
    (NaN without rows)."""
    cap = tail_t.shape[0]
    ts = int(state[S_TAIL_START])
    tl = int(state[S_TAIL_LEN])
    if tl == 0:
        return math.nan
    t_from = tail_t[(ts + tl - 1) % cap] - FINAL_WINDOW_S + 1e-12
    s = 0.0
    cnt = 0
    for i in range(tl):
        w = (ts + i) % cap
        if tail_t[w] >= t_from:
            s += tail_x[w]
            cnt += 1
    return s / cnt


@njit(nogil=True, cache=True)
def merge_grid(sum_x2, sum_x4, count, x2grid):
    """Fold one episode's ‖x‖² grid into a sweep's sums (points it did not reach, NaN, and
    non-finite values stay out); the sweep folds its episodes in episode order."""
    for g in range(min(x2grid.shape[0], sum_x2.shape[0])):
        v = x2grid[g]
        if math.isfinite(v):
            sum_x2[g] += v
            sum_x4[g] += v * v
            count[g] += 1


_NO_Z = np.zeros((0, 1))


class EpisodeStats:
    """One episode's accumulator: ``update(cols)`` per block of rows (a dict of columns in tick
    order), then the statistics.

    Parameters
    ----------
    rho : float
        Torque limit ρ (N·m): saturation counts |u| > ρ.
    settled_from_s : float
        Start of the settled window (s).
    n_grid, grid_ticks : int
        The sweep's E‖x‖² grid: ‖x‖² at every ``grid_ticks``-th tick, ``n_grid`` points (0: no
        grid).
    l2 : bool
        Also the L2-gain sums, from the recorded ``z``, ``d1``, ``d2`` and ``d3`` columns.
    track : bool
        Also the tracking sum Σ(x1 − r)², from the recorded ``x_ref`` column (a scenario that
        poses a ``[reference]``).
    limits : Limits or None
        The scenario's joint limits (:class:`arm_testbed.model.limits.Limits`): with posed
        ones, also their counts (:meth:`limit_metrics`); None or unposed: none.
    period_s : float
        Control period T_c (s): ``time_at_limit_s`` is the ticks at the limit × T_c.
    """

    def __init__(self, rho: float, settled_from_s: float, *, n_grid: int = 0,
                 grid_ticks: int = 1, l2: bool = False, track: bool = False,
                 limits: Limits | None = None, period_s: float = 0.0) -> None:
        self.rho = float(rho)
        self.settled_from_s = float(settled_from_s)
        self.state = initial_state()
        self.tail_t = np.zeros(TAIL_ROWS)
        self.tail_x = np.zeros(TAIL_ROWS)
        self.grid_ticks = max(1, int(grid_ticks))
        self.x2grid = np.full(int(n_grid), np.nan)
        self.l2 = bool(l2)
        self.track = bool(track)
        self.lim = limits is not None and limits.posed
        rng = limits.joint_range_rad if self.lim and limits.joint_range_rad else None
        vmax = limits.max_velocity_rad_s if self.lim else None
        self.lim_args = (self.lim, *(rng or (-math.inf, math.inf)),
                          math.inf if vmax is None else float(vmax))
        self.period_s = float(period_s)

    @property
    def rows(self) -> int:
        """Rows added so far."""
        return int(self.state[S_ROWS])

    def grow_tail(self) -> None:
        """Double the tail ring, its rows in order from index 0."""
        ts, tl = int(self.state[S_TAIL_START]), int(self.state[S_TAIL_LEN])
        idx = (ts + np.arange(tl)) % len(self.tail_t)
        for name in ("tail_t", "tail_x"):
            old = getattr(self, name)
            new = np.zeros(2 * len(old))
            new[:tl] = old[idx]
            setattr(self, name, new)
        self.state[S_TAIL_START] = 0

    def update(self, cols: dict[str, np.ndarray], rows: int | None = None) -> None:
        """Add the first ``rows`` rows of ``cols`` (all by default); ``d_load`` is 0 where the
        columns lack it (a log of a run that posed no load)."""
        n = len(cols["t"]) if rows is None else int(rows)
        if n == 0:
            return

        def col(k):
            return np.asarray(cols[k])

        load = col("d_load") if "d_load" in cols else np.zeros(n)
        d = (col("z"), col("d1"), col("d2"), col("d3")) if self.l2 else (_NO_Z, load, load, load)
        args = (col("t"), col("x"), col("mode"), col("d0"), col("d0_hat"), col("f"), col("nn"),
                col("u"), col("sat_u"), col("theta_norm"), load, *d, self.rho,
                self.settled_from_s, col("x_ref") if self.track else _NO_Z, *self.lim_args)
        j = 0
        while j < n:
            j = accumulate(self.state, self.tail_t, self.tail_x, self.x2grid, self.grid_ticks,
                           j, n, *args)
            if j < n:
                self.grow_tail()

    def x_final(self) -> float:
        """Mean ‖x‖ over the last FINAL_WINDOW_S (s) of the rows (NaN without rows)."""
        return float(tail_mean(self.state, self.tail_t, self.tail_x))

    def saturation(self) -> float:
        """Fraction of the rows with |u| > ρ (0 without rows)."""
        return float(self.state[S_SAT]) / max(self.rows, 1)

    def l2_sums(self) -> tuple[float, float]:
        """(Σ‖z‖², Σ(d1² + d2² + d3²)) over the rows (with ``l2``)."""
        return float(self.state[S_L2_NUM]), float(self.state[S_L2_DEN])

    def l2_gain(self) -> float:
        """The empirical L2 gain sqrt(Σ‖z‖² / Σ‖d‖²); NaN when Σ‖d‖² = 0."""
        num, den = self.l2_sums()
        return math.sqrt(num / den) if den > 0 else math.nan

    def track_err_rms(self) -> float:
        """RMS of x1 − r over the rows (rad); NaN without ``track`` or without rows."""
        if not self.track or self.rows == 0:
            return math.nan
        return math.sqrt(float(self.state[S_TRACK2]) / self.rows)

    def limit_metrics(self) -> dict[str, float | int]:
        """``limit_violations`` (entries into violation), ``limit_violation_max_rad`` (largest
        excess of x1 beyond the range, rad; 0 inside), ``time_at_limit_s`` (ticks with x1
        within AT_LIMIT_TOL_RAD of a range end or beyond × T_c, s); {} without limits."""
        if not self.lim:
            return {}
        st = self.state
        return {"limit_violations": int(st[S_LIM_VIOL]),
                "limit_violation_max_rad": float(st[S_LIM_MAX]),
                "time_at_limit_s": int(st[S_LIM_AT]) * self.period_s}

    def merge_grid_into(self, sum_x2: np.ndarray, sum_x4: np.ndarray,
                        count: np.ndarray) -> None:
        """Fold this episode's ‖x‖² grid into a sweep's sums (see :func:`merge_grid`)."""
        merge_grid(sum_x2, sum_x4, count, self.x2grid)

    def metrics(self) -> dict[str, float | int | None]:
        """A run's metrics (the keys of :data:`arm_testbed.sim.metrics.METRIC_KEYS` and
        ``d_load_rms``; see :class:`arm_testbed.sim.metrics.MetricsStream`)."""
        st, n = self.state, self.rows
        ns = int(st[S_SET_N])
        settle = float(st[S_SETTLE_T])
        return {
            "x_rms": math.sqrt(st[S_X2] / n),
            "x_final": self.x_final(),
            "dob_err_rms": math.sqrt(st[S_DOB2] / n),
            "nn_err_rms": math.sqrt(st[S_NN2] / n),
            "saturation_fraction": int(st[S_SAT]) / n,
            "u_max": float(st[S_U_MAX]),
            "applied_max": float(st[S_APPLIED_MAX]),
            "theta_norm_max": float(st[S_THETA_MAX]),
            "mode_switches": int(st[S_SWITCHES]),
            "settled_from_s": self.settled_from_s,
            "dob_err_rms_settled": math.sqrt(st[S_SET_DOB2] / ns) if ns else None,
            "nn_err_rms_settled": math.sqrt(st[S_SET_NN2] / ns) if ns else None,
            "x_peak_settled": float(st[S_SET_X_PEAK]) if ns else None,
            "settle_time_s": None if math.isnan(settle) else settle,
            "dob_err_peak_settled": float(st[S_SET_DOB_PEAK]) if ns else None,
            "nn_err_peak_settled": float(st[S_SET_NN_PEAK]) if ns else None,
            # the *_settled values are None: the episode ended before settled_from_s
            "settled_window_too_short": ns == 0,
            # RMS of the load torque at the joint (N·m; 0 without one): not in METRIC_KEYS,
            # which replay compares with older logs
            "d_load_rms": math.sqrt(st[S_LOAD2] / n),
        }
