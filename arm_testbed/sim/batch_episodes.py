"""Many Example-2 episodes on threads: each episode is the compiled episode kernel of a single run
(arm_testbed/sim/kernel.py, ``nogil``) on its own ``MjData``, so an episode gives the same bits
alone or among a thousand; ``nthread`` episodes run at once in a ThreadPoolExecutor. Statistics
are accumulated per episode from its blocks of rows (compiled, ``nogil``) and
reduced in episode order, so they do not depend on the number of threads. The accumulator is the
one a single run's metrics use (arm_testbed/sim/episode_stats.py). No per-episode traces
are kept (``trace`` keeps them, for tests with a few episodes).
"""

from __future__ import annotations

import math
import queue
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from arm_testbed.control.law import CompositeController
from arm_testbed.control.params import ControllerParams
from arm_testbed.model.scenario import Scenario
from arm_testbed.plant.matched import MatchedInputs
from arm_testbed.plant.mujoco_arm import ArmPhysics
from arm_testbed.sim.episode import BLOCK_S, Exogenous, KernelEpisode, control_ticks
from arm_testbed.sim.episode_stats import LIMIT_KEYS, EpisodeStats, accumulate
from arm_testbed.sim.metrics import COLUMNS as METRIC_COLUMNS
from arm_testbed.sim.metrics import SETTLED_FROM_S
from arm_testbed.synthesis import ellipsoid

TRACE = ("x", "u", "omega", "omega_hat", "mode")
STATS = tuple(dict.fromkeys((*METRIC_COLUMNS, "z", "d1", "d2", "d3", *TRACE)))
#: With a ``[reference]``: the reference state too (the tracking error's sum).
STATS_TRACK = (*STATS, "x_ref")
#: The block buffer's columns :func:`block_stats` reads, in the order of its ``at`` argument.
BLOCK_STATS = ("t", "x", "mode", "d0", "d0_hat", "f", "nn", "u", "sat_u", "theta_norm",
               "d_load", "z", "d1", "d2", "d3", "x_ref")


@njit(nogil=True, cache=True)
def block_stats(buf, rows, at, n, p, track, state, tail_t, tail_x, x2grid, grid_ticks, j0, rho,
                settled_from, P1, level, check_left, lim, lo, hi, vmax):
    """Rows j0 .. rows − 1 of the block buffer ``buf`` (rows, width) into an episode's
    statistics (:func:`arm_testbed.sim.episode_stats.accumulate`, the same sums in the same
    order, read in place instead of from column copies), and, with ``check_left``, whether a
    row of the block left the certified set ε(P1_i, level_i) (``mode`` is 1-based; a NaN row
    is outside, as ``ellipsoid.block_left``). ``at`` holds the first index of each column of
    :data:`BLOCK_STATS`; ``n``, ``p`` the widths of x and z; ``track``: with the tracking sum;
    ``lim``, ``lo``, ``hi`` (rad), ``vmax`` (rad/s): the joint-limit counts, as ``accumulate``.
    Returns (rows added, left): fewer rows than asked when the tail ring is full (the caller
    grows it and calls again from there)."""
    b = buf[:rows]
    x = b[:, at[1]:at[1] + n]
    mode = b[:, at[2]]
    left = False
    if check_left:
        for k in range(rows):
            i = int(mode[k]) - 1
            v = 0.0
            for a in range(n):
                for c in range(n):
                    v += x[k, a] * P1[i, a, c] * x[k, c]
            if not v <= level[i]:
                left = True
                break
    x_ref = b[:, at[15]:at[15] + n] if track else b[:0, at[15]:at[15] + n]
    j = accumulate(state, tail_t, tail_x, x2grid, grid_ticks, j0, rows, b[:, at[0]], x, mode,
                   b[:, at[3]], b[:, at[4]], b[:, at[5]], b[:, at[6]], b[:, at[7]], b[:, at[8]],
                   b[:, at[9]], b[:, at[10]], b[:, at[11]:at[11] + p], b[:, at[12]],
                   b[:, at[13]], b[:, at[14]], rho, settled_from, x_ref, lim, lo, hi, vmax)
    return j, left


@dataclass
class BatchStats:
    """Streamed statistics of E episodes (grid sums over the episodes alive at each point)."""

    sum_x2: np.ndarray
    sum_x4: np.ndarray
    count: np.ndarray
    x_final: np.ndarray  # (E,) mean ‖x‖ over the last 5 s; NaN for failed episodes
    saturation: np.ndarray  # (E,) fraction of ticks with |u| > ρ
    l2_num: np.ndarray  # (E,) Σ ‖z‖² over ticks
    l2_den: np.ndarray  # (E,) Σ (d1² + d2² + d3²)
    failed: np.ndarray  # (E,) bool
    stop_reason: list[str | None]
    stop_time: np.ndarray  # (E,) s, NaN when the episode ran to the end
    # (E,) bool: x_kᵀ P1_{r_k} x_k > c_{r_k} at some tick it ran (the certified ellipsoid
    # ε(P1i, c_i) of arm_testbed.synthesis.ellipsoid); all False without a certificate
    left_certified: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    # (E,) bool: the episode ran to its end or to a fault (not stopped part-way, not skipped)
    finished: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    # (E,) RMS of x1 − r over the episode (rad; NaN for failed episodes); None without a
    # [reference]
    track_err_rms: np.ndarray | None = None
    # episode_stats.LIMIT_KEYS → (E,) the joint limits' metrics (failures too); None without
    # [limits]
    limits: dict[str, np.ndarray] | None = None
    ticks_run: int = 0
    interrupted: bool = False
    arm_steps: int = 0
    trace: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass
class _Episode:
    """One finished episode's statistics (before the in-order reduction)."""

    stats: EpisodeStats  # its grid: NaN where the episode was not running
    rows: int
    left_certified: bool
    stop_reason: str | None
    stop_time: float
    interrupted: bool
    trace: dict[str, np.ndarray] | None


def run_batch(sc: Scenario, params: ControllerParams, exos: list[Exogenous], duration_s: float,
              n_grid: int, grid_ticks: int, *, nthread: int, should_stop=None,
              trace: bool = False, zero_start: np.ndarray | None = None) -> BatchStats:
    """Run the episodes of ``exos``. ``zero_start`` (E,) bool marks episodes that start from
    x = 0, ω = 0 (the L2-gain runs) instead of the scenario's initial state; they stay out of
    the E‖x‖² grid sums. ``should_stop()`` stops the running episodes at their next block and
    starts no more (``interrupted``)."""
    system = sc.system
    E = len(exos)
    spt, n_ticks = control_ticks(sc, params, duration_s)
    Tc = params.period_s
    zero = np.zeros(E, dtype=bool) if zero_start is None else np.asarray(zero_start, dtype=bool)
    physics = ArmPhysics(sc)
    law = CompositeController(params, system)
    inputs = MatchedInputs(sc, Tc)
    B = max(1, int(round(BLOCK_S / Tc)))
    nthread = max(1, int(nthread))
    datas: queue.SimpleQueue = queue.SimpleQueue()
    for _ in range(min(nthread, max(E, 1))):
        datas.put(physics.fresh_data())
    asked = should_stop or (lambda: False)
    abandoned = []  # set when this thread leaves early (a signal raised here): threads stop too

    def stop() -> bool:
        return bool(abandoned) or asked()

    rho = system.torque_limit
    cert = ellipsoid.certificate(params, rho)
    track = sc.reference.posed
    limits = sc.limits if sc.limits.posed else None

    def one(e: int) -> _Episode | None:
        if stop():
            return None
        d = datas.get()
        try:
            x0 = np.zeros(system.n) if zero[e] else None
            w0 = np.zeros(system.r) if zero[e] else None
            ep = KernelEpisode(sc, params, physics, exos[e], n_ticks, B, data=d, x0=x0,
                               omega0=w0, law=law, inputs=inputs)
            stats = EpisodeStats(rho, SETTLED_FROM_S, n_grid=n_grid, grid_ticks=grid_ticks,
                                 l2=True, track=track, limits=limits, period_s=Tc)
            return _run_one(ep, n_ticks, B, stats, stop, trace, cert)
        finally:
            datas.put(d)

    st = BatchStats(np.zeros(n_grid), np.zeros(n_grid), np.zeros(n_grid, dtype=np.int64),
                    np.full(E, np.nan), np.zeros(E), np.zeros(E), np.zeros(E),
                    np.zeros(E, dtype=bool), [None] * E, np.full(E, np.nan),
                    left_certified=np.zeros(E, dtype=bool), finished=np.zeros(E, dtype=bool),
                    track_err_rms=np.full(E, np.nan) if track else None,
                    limits=None if limits is None else {k: np.full(E, np.nan)
                                                        for k in LIMIT_KEYS})
    traces: list[dict] = []
    with ThreadPoolExecutor(max_workers=nthread) as pool:
        window = 2 * nthread  # episodes in flight; results are reduced in episode order
        futures = {}
        nxt = 0
        try:
            for e in range(E):
                while nxt < E and nxt < e + window:
                    futures[nxt] = pool.submit(one, nxt)
                    nxt += 1
                res = futures.pop(e).result()
                if res is None or res.interrupted:
                    st.interrupted = True
                if res is None:
                    continue
                st.finished[e] = not res.interrupted
                _reduce(st, e, res, zero[e], spt)
                if trace and res.trace is not None:
                    traces.append(res.trace)
        except BaseException:  # the running episodes stop at their next block, not at the end
            abandoned.append(True)
            pool.shutdown(wait=False, cancel_futures=True)
            raise
    if trace and traces:
        st.trace = {k: np.stack([tr[k] for tr in traces]) for k in TRACE}
    return st


def _run_one(ep: KernelEpisode, n_ticks: int, B: int, stats: EpisodeStats, stop, trace: bool,
             cert: tuple[np.ndarray, np.ndarray] | None = None) -> _Episode:
    """One episode, block by block, its rows into ``stats`` (:func:`block_stats`, compiled,
    without the GIL); ``cert`` = (P1, c): whether it ever left ε(P1i, c_i), checked once per
    block on the block's rows (in the same call; stops checking once it has left)."""
    ep.warmup()
    rec = ep.rec
    kept: dict[str, list] = {k: [] for k in TRACE} if trace else {}
    reason, t_stop, interrupted = None, math.nan, False
    left = False
    at = np.array([rec.offsets[c][0] for c in BLOCK_STATS], dtype=np.int64)
    n, p = rec.offsets["x"][1], rec.offsets["z"][1]
    P1, level = cert if cert is not None else (np.zeros((1, n, n)), np.zeros(1))
    k = 0
    while k < n_ticks:
        if stop():
            interrupted = True
            break
        k1 = min(k + B, n_ticks)
        ep.prepare_block(k, k1)
        out = ep.outcome(k, *ep.run_block(k, k1))  # the block's rows and stop (sim/blocks.py)
        rows = rec.block_rows = out.rows
        check = cert is not None and not left  # stops checking once it has left
        j = 0
        while True:  # the block's rows into the statistics, in place, without the GIL
            j, gone = block_stats(rec.buffer, rows, at, n, p, stats.track, stats.state,
                                  stats.tail_t, stats.tail_x, stats.x2grid, stats.grid_ticks,
                                  j, stats.rho, stats.settled_from_s, P1, level, check,
                                  *stats.lim_args)
            left = left or gone
            check = False
            if j >= rows:
                break
            stats.grow_tail()
        if trace:
            cols = rec.view(TRACE)
            for name in TRACE:
                v = cols[name]
                kept[name].append(v - 1 if name == "mode" else v)
        if out.stop is not None:
            reason, t_stop, _ = out.stop
            k += rows
            break
        k = k1
    tr = {n: np.concatenate(v) for n, v in kept.items()} if trace else None
    return _Episode(stats, k, left, reason, t_stop, interrupted, tr)


def _reduce(st: BatchStats, e: int, res: _Episode, zero: bool, spt: int) -> None:
    """Add episode e (in episode order: the sums are the same whatever the threads)."""
    stats = res.stats
    if not zero:
        stats.merge_grid_into(st.sum_x2, st.sum_x4, st.count)
    st.saturation[e] = stats.saturation()
    st.l2_num[e], st.l2_den[e] = stats.l2_sums()
    st.stop_reason[e] = res.stop_reason
    st.left_certified[e] = res.left_certified
    st.failed[e] = res.stop_reason is not None
    if st.limits is not None:
        for k, v in stats.limit_metrics().items():
            st.limits[k][e] = v
    if res.stop_reason is not None:
        st.stop_time[e] = res.stop_time
    elif stats.rows > 0:
        st.x_final[e] = stats.x_final()
        if st.track_err_rms is not None:
            st.track_err_rms[e] = stats.track_err_rms()
    st.ticks_run = max(st.ticks_run, res.rows)
    st.arm_steps += res.rows * spt
