"""The mode as the controller sees it: σ(t), which may differ from the plant's r(t).

``exact`` gives σ = r. ``delayed``: each switch of r is detected ``delay_s`` later (``fixed``),
or after an exponentially distributed delay of mean ``delay_s`` drawn per switch
(``exponential``); a switch whose detection would come after the next switch's detection is
never reported (the detector reports the newest mode). ``hidden``: a hidden-Markov observation
(asynchronous control of MJS): every ``observation_period_s`` the detector reports σ drawn from
the row r of the conditional probability matrix P(σ = j | r = i) (``confusion``), held until
its next report.

Both schedules have the form of the plant's: per segment, the control tick at which it starts
and its 0-based mode. Draws come from the episode's Generator after the mode path, in a fixed
order (``delayed``/``exponential``: one exponential per switch of r, in time order;
``hidden``: one uniform per detector report, in time order); ``exact`` and ``fixed`` draw
nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

KINDS = ("exact", "delayed", "hidden")
DELAY_DISTRIBUTIONS = ("fixed", "exponential")


@dataclass(frozen=True)
class ModeObservationConfig:
    """The scenario's ``[mode_observation]`` table (default: the controller sees r(t)).

    kind: ``exact`` | ``delayed`` | ``hidden``.
    delay_s: detection delay (s): the delay itself (``fixed``) or its mean (``exponential``).
    delay_distribution: ``fixed`` | ``exponential`` (kind ``delayed``).
    confusion: P(σ = j | r = i), s×s, rows sum to 1 (kind ``hidden``); () when unused.
    observation_period_s: time between the detector's reports (s, kind ``hidden``).
    """

    kind: str = "exact"
    delay_s: float = 0.0
    delay_distribution: str = "fixed"
    confusion: tuple[tuple[float, ...], ...] = ()
    observation_period_s: float = 0.1

    @property
    def needs_draws(self) -> bool:
        """True when σ's schedule draws from the episode's Generator."""
        if self.kind == "delayed":
            return self.delay_distribution == "exponential" and self.delay_s > 0
        return self.kind == "hidden"


EXACT = ModeObservationConfig()


def believed_schedule(cfg: ModeObservationConfig, seg_start: np.ndarray, seg_mode: np.ndarray,
                      period_s: float, rng: np.random.Generator, n_ticks: int | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """σ's schedule (start ticks (S',), 0-based modes (S',)) from the plant's (``seg_start``,
    ``seg_mode``; ticks of the control period ``period_s``). ``exact`` returns copies and draws
    nothing. ``hidden`` needs the episode's length ``n_ticks`` (its number of draws, one per
    detector report, depends on it; default: up to the last plant segment's start + 1).
    σ(0) = r(0) for ``exact`` and ``delayed`` (the initial mode is known); consecutive segments
    of the same mode are merged."""
    seg_start = np.asarray(seg_start, dtype=np.int64)
    seg_mode = np.asarray(seg_mode, dtype=np.int64)
    if cfg.kind == "exact":
        return seg_start.copy(), seg_mode.copy()
    if cfg.kind == "delayed":
        return _delayed(cfg, seg_start, seg_mode, period_s, rng)
    if cfg.kind == "hidden":
        n = int(seg_start[-1]) + 1 if n_ticks is None else int(n_ticks)
        return _hidden(cfg, seg_start, seg_mode, period_s, rng, n)
    raise ValueError(f"unknown mode observation kind {cfg.kind!r}")


def _delayed(cfg: ModeObservationConfig, seg_start: np.ndarray, seg_mode: np.ndarray,
             period_s: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    n_sw = len(seg_start) - 1
    if cfg.delay_distribution == "exponential" and cfg.delay_s > 0:
        delays_s = rng.exponential(cfg.delay_s, size=n_sw)
    else:
        delays_s = np.full(n_sw, cfg.delay_s)
    # a detection lands on the first control tick at or after switch + delay
    lag = np.ceil(delays_s / period_s - 1e-9).astype(np.int64)
    detect = seg_start[1:] + np.maximum(lag, 0)
    # keep a detection only if every later one comes strictly after it (newest mode wins)
    keep = np.ones(n_sw, dtype=bool)
    later_min = np.iinfo(np.int64).max
    for j in range(n_sw - 1, -1, -1):
        keep[j] = detect[j] < later_min
        later_min = min(later_min, int(detect[j]))
    starts = np.concatenate(([seg_start[0]], detect[keep]))
    modes = np.concatenate(([seg_mode[0]], seg_mode[1:][keep]))
    return _merge(starts, modes)


def _hidden(cfg: ModeObservationConfig, seg_start: np.ndarray, seg_mode: np.ndarray,
            period_s: float, rng: np.random.Generator, n_ticks: int
            ) -> tuple[np.ndarray, np.ndarray]:
    P = np.asarray(cfg.confusion, dtype=float)
    every = max(1, int(round(cfg.observation_period_s / period_s)))
    report = np.arange(0, max(n_ticks, 1), every, dtype=np.int64)
    # r at each report tick: the last plant segment starting at or before it
    r = seg_mode[np.searchsorted(seg_start, report, side="right") - 1]
    u = rng.random(len(report))
    cdf = np.cumsum(P, axis=1)
    cdf[:, -1] = 1.0  # rows sum to 1 up to rounding
    sigma = np.sum(cdf[r] <= u[:, None], axis=1)  # inverse CDF of row r: P(σ = j | r)
    return _merge(report, np.minimum(sigma, P.shape[0] - 1))


def _merge(starts: np.ndarray, modes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop segments that repeat the previous segment's mode."""
    keep = np.ones(len(starts), dtype=bool)
    keep[1:] = modes[1:] != modes[:-1]
    return starts[keep].astype(np.int64), modes[keep].astype(np.int64)


def detection_lag_ticks(delay_s: float, period_s: float) -> int:
    """Ticks of a fixed detection delay (the first tick at or after the delay)."""
    return max(0, math.ceil(delay_s / period_s - 1e-9))
