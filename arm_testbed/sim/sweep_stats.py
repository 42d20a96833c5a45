"""A sweep's statistics: a work unit's mergeable sums and per-episode scalars
(:class:`UnitStats`), their reduction in batch order (:class:`Merger`, :func:`merge`) and the
result with its summary (:class:`SweepResult`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from arm_testbed.sim.episode_stats import LIMIT_KEYS, EpisodeStats
from arm_testbed.sim.metrics import SETTLED_FROM_S
from arm_testbed.sim.sweep_spec import GRID_TICKS, SweepSpec


@dataclass
class UnitStats:
    """Mergeable statistics of one work unit (grid sums, per-episode scalars in order)."""

    sum_x2: np.ndarray  # Σ‖x(t_g)‖² over episodes alive at t_g
    sum_x4: np.ndarray
    count: np.ndarray  # episodes alive at t_g
    x_final: list[float]
    saturation: list[float]
    l2_gain: list[float]
    failures: list[dict]
    done: int = 0
    interrupted: bool = False
    arm_steps: int = 0
    batch: int = 0
    # per finished episode: left the certified set ε(P1i, c_i) at some tick (empty without a
    # certificate)
    left_certified: list[bool] = field(default_factory=list)
    # per finished episode: RMS of x1 − r (rad; NaN for a failure); None: the scenario poses
    # no [reference]
    track_err_rms: list[float] | None = None
    # per finished episode (failures too: a stop_on_violation episode is counted up to its
    # stop), each of LIMIT_KEYS: limit_violations, limit_violation_max_rad (rad),
    # time_at_limit_s (s); None: the scenario poses no [limits]
    limits: dict[str, list[float]] | None = None

    @classmethod
    def empty(cls, n_grid: int, batch: int = 0, track: bool = False,
              limits: bool = False) -> UnitStats:
        """No episode yet, on a grid of ``n_grid`` points (``track``: with a reference,
        ``limits``: with posed joint limits)."""
        return cls(np.zeros(n_grid), np.zeros(n_grid), np.zeros(n_grid, dtype=np.int64),
                   [], [], [], [], batch=batch, track_err_rms=[] if track else None,
                   limits={k: [] for k in LIMIT_KEYS} if limits else None)

    def merge(self, other: UnitStats) -> None:
        """Fold ``other`` (the next unit in batch order) into these totals, in place."""
        self.sum_x2 += other.sum_x2
        self.sum_x4 += other.sum_x4
        self.count += other.count
        self.x_final += other.x_final
        self.saturation += other.saturation
        self.l2_gain += other.l2_gain
        self.failures += other.failures
        self.left_certified += other.left_certified
        if other.track_err_rms is not None:
            self.track_err_rms = (self.track_err_rms or []) + other.track_err_rms
        if other.limits is not None:
            mine = self.limits or {k: [] for k in LIMIT_KEYS}
            self.limits = {k: mine[k] + other.limits[k] for k in LIMIT_KEYS}
        self.done += other.done
        self.arm_steps += other.arm_steps
        self.interrupted |= other.interrupted

    def add_episode(self, e: int, seed: int, res, z, rho: float, cert, limits=None) -> None:
        """Episode e (the episodes engine), through the accumulator the batched engine uses
        (arm_testbed.sim.episode_stats): its E‖x‖² grid sums, x_final (mean ‖x‖ over the
        last FINAL_WINDOW_S, rad; NaN for a failure), saturation fraction (|u| > ρ, ρ in
        N·m), left-the-certified-set flag, with ``limits`` (the scenario's posed
        :class:`~arm_testbed.model.limits.Limits`) their metrics, and the empirical L2 gain of
        its zero-start run ``z`` (its recorded z, d1, d2, d3); ``res`` and ``z`` kept their
        columns."""
        from arm_testbed.synthesis import ellipsoid

        self.done += 1
        c = res.columns
        track = self.track_err_rms is not None
        run = EpisodeStats(rho, SETTLED_FROM_S, n_grid=len(self.count), grid_ticks=GRID_TICKS,
                           track=track, limits=limits if self.limits is not None else None,
                           period_s=res.control_dt_s)
        run.update(c)
        if self.limits is not None:
            for k, v in run.limit_metrics().items():
                self.limits[k].append(v)
        run.merge_grid_into(self.sum_x2, self.sum_x4, self.count)
        if res.stop_reason is not None:
            self.failures.append({"episode": e, "seed": seed, "reason": res.stop_reason,
                                  "t": res.stop_time_s})
            self.x_final.append(float("nan"))
            if track:
                self.track_err_rms.append(float("nan"))
        else:
            self.x_final.append(run.x_final())
            if track:
                self.track_err_rms.append(run.track_err_rms())
        self.saturation.append(run.saturation())
        if cert is not None:
            self.left_certified.append(bool(len(c["x"])) and
                                       ellipsoid.ever_left(c["x"], c["mode"] - 1, *cert))
        zero = EpisodeStats(rho, SETTLED_FROM_S, l2=True)
        zero.update(z.columns)
        gain = zero.l2_gain()
        self.l2_gain.append(gain if z.stop_reason is None else float("nan"))


@dataclass
class SweepResult:
    episodes: int
    t_grid: np.ndarray
    ms_mean: np.ndarray
    ms_lo: np.ndarray
    ms_hi: np.ndarray
    x_final: np.ndarray
    saturation: np.ndarray
    l2_gain: np.ndarray
    failures: list[dict]
    design_gamma: float | None
    interrupted: bool = False
    arm_steps: int = 0
    path: str = "episodes"
    units: int = 0  # work units the sweep was cut into
    unit_episodes: int = 0
    left_certified: np.ndarray | None = None  # (episodes,) bool; None without a certificate
    certified_levels: tuple[float, ...] | None = None
    ms_count: np.ndarray | None = None  # episodes in E‖x(t)‖² at each grid point
    # (episodes,) RMS of x1 − r (rad; NaN for a failure); None without a [reference]
    track_err_rms: np.ndarray | None = None
    # LIMIT_KEYS → (episodes,) values (failures too); None without [limits]
    limits: dict[str, np.ndarray] | None = None

    def summary(self) -> dict:
        def p95(a: np.ndarray) -> float | None:
            a = a[np.isfinite(a)]
            return float(np.percentile(a, 95)) if a.size else None

        xf = self.x_final[np.isfinite(self.x_final)]
        covered = np.isfinite(self.ms_mean)
        counts = self.ms_count if self.ms_count is not None else np.zeros(0, dtype=np.int64)
        out = {
            "episodes": self.episodes,
            # E‖x(t)‖² averages the episodes that ran through t: all of them at t = 0 (those
            # stopped part-way by a signal too), the ones that got there at its last point
            "ms_episodes_at_start": int(counts[0]) if counts.size else 0,
            "ms_episodes_at_end": (int(counts[covered][-1]) if counts.size and covered.any()
                                   else 0),
            "ms_bound": (float(np.nanmax(self.ms_mean)) if np.isfinite(self.ms_mean).any()
                         else None),
            # the batched engine stops all episodes together: E‖x‖² then covers t ≤ this
            "ms_covers_until_s": (float(self.t_grid[np.isfinite(self.ms_mean)][-1])
                                  if np.isfinite(self.ms_mean).any() else None),
            "x_final_p95": p95(self.x_final),
            "x_final_median": float(np.median(xf)) if xf.size else None,
            "x_final_quantiles": ({f"p{q}": float(np.percentile(xf, q)) for q in (5, 25, 50, 75, 95)}
                                  if xf.size else None),
            "saturation_fraction_mean": (float(np.mean(self.saturation)) if self.saturation.size
                                         else None),  # None: stopped before any episode ended
            "l2_gain_p95": p95(self.l2_gain),
            "l2_gain_is_estimate": True,
            "design_gamma": self.design_gamma,
            # episodes from x(0) that ever left ε(P1i, c_i); None: no certificate (plug-in)
            # or no episode finished
            "left_certified_fraction": (float(np.mean(self.left_certified))
                                        if self.left_certified is not None
                                        and self.left_certified.size else None),
            # c_i per mode (None where K_i = 0: no level bounds it)
            "certified_levels": (None if self.certified_levels is None else
                                 [float(c) if np.isfinite(c) else None
                                  for c in self.certified_levels]),
            "failures": len(self.failures),
            "interrupted": self.interrupted,
            "arm_steps": self.arm_steps,
            "engine": self.path,
            "work_units": self.units,
            "unit_episodes": self.unit_episodes,
            "failure_list": self.failures[:20],
        }
        if self.track_err_rms is not None:  # a tracking scenario only: others as before
            te = self.track_err_rms[np.isfinite(self.track_err_rms)]
            out.update({f"track_err_rms_{k}": (float(f(te)) if te.size else None)
                        for k, f in (("mean", np.mean), ("min", np.min), ("max", np.max))})
        if self.limits is not None:  # a scenario with [limits] only: others as before
            for name in LIMIT_KEYS:
                a = self.limits[name][np.isfinite(self.limits[name])]
                out.update({f"{name}_{k}": (float(f(a)) if a.size else None)
                            for k, f in (("mean", np.mean), ("std", np.std), ("min", np.min),
                                         ("max", np.max))})
        return out



class Merger:
    """Folds work units into the sweep's statistics in batch order, as they arrive in any
    order: a unit waits only until the ones before it are in, so memory holds the in-flight
    spread, not the whole sweep (the per-episode scalars are kept: a few floats each)."""

    def __init__(self, spec: SweepSpec) -> None:
        self.spec = spec
        self.total = UnitStats.empty(spec.n_grid)  # the units folded so far
        self.next = 0  # the batch to fold next
        self.waiting: dict[int, UnitStats] = {}
        self.batches: set[int] = set()

    def add(self, u: UnitStats) -> None:
        if u.batch in self.batches:
            raise ValueError(f"work unit {u.batch} merged twice")
        self.batches.add(u.batch)
        self.waiting[u.batch] = u
        while self.next in self.waiting:
            self._fold(self.waiting.pop(self.next))
            self.next += 1

    def _fold(self, r: UnitStats) -> None:
        self.total.merge(r)

    def result(self, interrupted: bool = False) -> SweepResult:
        """The statistics; units still waiting (a stopped sweep's gaps) are folded in order."""
        for b in sorted(self.waiting):
            self._fold(self.waiting.pop(b))
        spec, tot = self.spec, self.total
        count = tot.count
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = tot.sum_x2 / count
            var = np.maximum(tot.sum_x4 / count - mean**2, 0.0) * count / np.maximum(count - 1, 1)
            half = 1.96 * np.sqrt(var / count)
        t_grid = np.arange(spec.n_grid) * GRID_TICKS * spec.period_s
        return SweepResult(tot.done, t_grid, mean, mean - half, mean + half,
                           np.array(tot.x_final), np.array(tot.saturation),
                           np.array(tot.l2_gain), list(tot.failures), spec.design_gamma,
                           interrupted=interrupted or tot.interrupted or
                           len(self.batches) < spec.n_units,
                           arm_steps=tot.arm_steps, path=spec.engine, units=spec.n_units,
                           unit_episodes=spec.unit_episodes,
                           left_certified=(None if spec.certified_levels is None else
                                           np.array(tot.left_certified, dtype=bool)),
                           certified_levels=spec.certified_levels, ms_count=count.copy(),
                           track_err_rms=(None if tot.track_err_rms is None else
                                          np.array(tot.track_err_rms, dtype=float)),
                           limits=(None if tot.limits is None else
                                   {k: np.array(v, dtype=float) for k, v in tot.limits.items()}))


def merge(spec: SweepSpec, units: list[UnitStats], interrupted: bool = False) -> SweepResult:
    """Reduce the units in batch order (the same order whatever ran them, so the same sums)."""
    m = Merger(spec)
    for u in sorted(units, key=lambda u: u.batch):
        m.add(u)
    return m.result(interrupted)


