"""What a run will need before it starts: control ticks, expected mode switches, MCAP/.rrd
bytes and memory; and the refusal (exit 2, with the estimate) of a horizon that would not fit.

Bytes per tick come from measurements kept in models/log_sizes.toml (measured once from real
runs; a test re-measures). They scale with the numbers recorded per tick (the controller's RBF
size, the state and exosystem dimensions). The expected number of mode switches is exact for
the generator the episode will use: E N(T) = p0ᵀ (∫₀ᵀ e^{Λt} dt) q with q_i = −λii (the exit
rates), the integral from one matrix exponential (Van Loan).
"""

from __future__ import annotations

import math
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from arm_testbed import paths
from arm_testbed.errors import InputError
from arm_testbed.model import markov
from arm_testbed.model.config import Table, load_toml
from arm_testbed.model.portable_linalg import expm, matmul
from arm_testbed.sim.episode import BLOCK_S
from arm_testbed.telemetry.recorder import UNLOGGED_COLUMNS, column_shapes

SIZES_FILE = paths.MODELS / "log_sizes.toml"


@dataclass(frozen=True)
class Sizes:
    """The constants of models/log_sizes.toml."""

    mcap_per_number: float
    mcap_fixed: float
    rrd_per_number: float
    rrd_fixed: float
    margin: float
    record_per_number: float
    path_per_switch: float
    event_per_switch: float
    fraction_of_available: float


def load_sizes(path: Path = SIZES_FILE) -> Sizes:
    root = Table(load_toml(path), path)
    d, m = root.table("disk", required=True), root.table("memory", required=True)
    sizes = Sizes(
        mcap_per_number=d.float("mcap_bytes_per_number_per_tick", positive=True),
        mcap_fixed=d.float("mcap_fixed_bytes", nonnegative=True),
        rrd_per_number=d.float("rrd_bytes_per_number_per_tick", positive=True),
        rrd_fixed=d.float("rrd_fixed_bytes", nonnegative=True),
        margin=d.float("margin", positive=True),
        record_per_number=m.float("record_bytes_per_number_per_tick", nonnegative=True),
        path_per_switch=m.float("path_bytes_per_switch", positive=True),
        event_per_switch=m.float("event_bytes_per_switch", nonnegative=True),
        fraction_of_available=m.float("fraction_of_available", positive=True),
    )
    d.done()
    m.done()
    root.done()
    return sizes


@dataclass(frozen=True)
class Estimate:
    duration_s: float
    ticks: int
    expected_switches: float
    numbers_per_tick: int
    mcap_bytes: int | None  # None: not written
    rrd_bytes: int | None
    memory_bytes: int  # the mode path, its events and the episode's record
    disk_free_bytes: int | None  # on the output's filesystem (None: nothing written)
    memory_available_bytes: int | None  # MemAvailable (None: unknown)
    refused: str | None = None  # why it would be refused, None when it fits

    def as_dict(self) -> dict:
        return asdict(self)


def ticks_of(duration_s: float, period_s: float) -> int:
    """Control ticks in a horizon (the episode's count: ⌊T / T_c⌋)."""
    return int(math.floor(duration_s / period_s + 1e-9))


def expected_switches(generator: np.ndarray, initial_mode: int, horizon_s: float) -> float:
    """E[number of jumps of r(t) on [0, T]] for a full generator Λ, starting in initial_mode."""
    q = np.asarray(generator, dtype=float)
    s = q.shape[0]
    exit_rates = np.clip(-np.diag(q), 0.0, None)
    aug = np.zeros((2 * s, 2 * s))
    aug[:s, :s] = q * horizon_s
    aug[:s, s:] = np.eye(s) * horizon_s
    with np.errstate(all="ignore"):
        try:
            integral = expm(aug)[:s, s:]  # ∫₀ᵀ e^{Λt} dt
            value = float(matmul(integral[initial_mode : initial_mode + 1], exit_rates)[0])
        except (ValueError, np.linalg.LinAlgError):  # overflow: a horizon of many lifetimes
            value = math.nan
    if not math.isfinite(value) or value < 0:
        value = float(horizon_s * exit_rates.max())  # an upper bound
    return value


def memory_available() -> int | None:
    """MemAvailable from /proc/meminfo (bytes), None where unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def disk_free(folder: Path) -> int | None:
    from arm_testbed.telemetry.outputs import existing_ancestor

    try:
        return int(shutil.disk_usage(existing_ancestor(folder)).free)
    except OSError:
        return None


def estimate(sc, params, duration_s: float, generator: np.ndarray, *, mcap: bool, rrd: bool,
             out_dir: Path | None, keep_columns: bool = False, sizes: Sizes | None = None
             ) -> Estimate:
    """The needs of one episode of ``duration_s`` with the full ``generator`` it will use.

    Memory: the mode path and its switch events (they grow with the horizon) and the block of
    rows the episode holds (bounded; every row with ``keep_columns``)."""
    sizes = sizes or load_sizes()
    system = sc.system
    ticks = ticks_of(duration_s, params.period_s)
    shapes = column_shapes(system.n, system.r, params.rbf.size, system.modes[0].C1.shape[0],
                           system.m)
    numbers = int(sum(math.prod(s) for k, s in shapes.items() if k not in UNLOGGED_COLUMNS))
    switches = expected_switches(generator, system.initial_mode, duration_s)
    k = sizes.margin
    mcap_b = int(k * (sizes.mcap_fixed + ticks * numbers * sizes.mcap_per_number)) if mcap else None
    rrd_b = int(k * (sizes.rrd_fixed + ticks * numbers * sizes.rrd_per_number)) if rrd else None
    # the episode holds one block of rows (sim/episode.py BLOCK_S), every row with keep_columns
    held = ticks if keep_columns else min(ticks, ticks_of(BLOCK_S, params.period_s))
    all_numbers = int(sum(math.prod(s) for s in shapes.values()))
    mem = int(k * (held * all_numbers * sizes.record_per_number
                   + (switches + 1) * (sizes.path_per_switch + sizes.event_per_switch)))
    free = disk_free(out_dir) if (mcap or rrd) and out_dir is not None else None
    avail = memory_available()
    refused = None
    disk_need = (mcap_b or 0) + (rrd_b or 0)
    if free is not None and disk_need > free:
        refused = (f"its logs need ~{human(disk_need)} but {human(free)} is free on "
                   f"{out_dir}")
    elif avail is not None and mem > sizes.fraction_of_available * avail:
        refused = (f"it needs ~{human(mem)} of memory (mode path and record) but "
                   f"{human(avail)} is available")
    return Estimate(duration_s=float(duration_s), ticks=ticks, expected_switches=switches,
                    numbers_per_tick=numbers, mcap_bytes=mcap_b, rrd_bytes=rrd_b,
                    memory_bytes=mem, disk_free_bytes=free, memory_available_bytes=avail,
                    refused=refused)


def human(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if abs(n) < 1000 or unit == "PB":
            return f"{n:.3g} {unit}"
        n /= 1000.0
    return f"{n:.3g} PB"


def summary_line(e: Estimate) -> str:
    parts = [f"{e.ticks} ticks", f"~{e.expected_switches:.3g} mode switches"]
    if e.mcap_bytes is not None:
        parts.append(f"MCAP ~{human(e.mcap_bytes)}")
    if e.rrd_bytes is not None:
        parts.append(f".rrd ~{human(e.rrd_bytes)}")
    parts.append(f"memory ~{human(e.memory_bytes)}")
    return ", ".join(parts)


def for_run(sc, params, seed: int, duration_s: float, *, mcap: bool, rrd: bool,
            out_dir: Path | None, force: bool, from_cli: bool) -> Estimate:
    """The estimate of `arm-testbed run`, refused as :func:`require_feasible` says. The unknown
    rates are completed exactly as the episode will (the seed's first draw)."""
    system = sc.system
    if system.true_rates is not None:
        generator = system.true_rates
    else:
        generator = markov.complete(system.rates, np.random.default_rng(seed))
    e = estimate(sc, params, duration_s, generator, mcap=mcap, rrd=rrd, out_dir=out_dir)
    source, key = ("command line", "--duration") if from_cli else (str(sc.path),
                                                                   "scenario.duration_s")
    require_feasible(e, params.period_s, force=force, source=source, key=key)
    return e


def require_feasible(e: Estimate, period_s: float, *, force: bool, source: str, key: str
                     ) -> None:
    """InputError (exit 2) naming the horizon's source: shorter than one control period
    (always), or a refused estimate (unless ``force``)."""
    if e.ticks < 1:
        raise InputError(source, key, f"horizon {e.duration_s:g} s is shorter than one control "
                         f"period ({period_s:g} s): the run would have no tick")
    if e.refused and not force:
        hint = "pass --no-mcap/--no-rrd, " if "free on" in e.refused else ""
        raise InputError(source, key, f"a {e.duration_s:g} s run is refused: {e.refused} "
                         f"(estimate: {summary_line(e)}); shorten it, {hint}or pass --force")



#: What a many-episode command keeps per episode besides the episodes in flight (bytes, with
#: room): a sweep its per-episode scalars (x_final, saturation, L2 gain, certificate flag) and
#: seed; ablate and robustness a job tuple, a future and a dict of metrics per episode.
SWEEP_BYTES_PER_EPISODE = 256
JOB_BYTES_PER_EPISODE = 4096


@dataclass(frozen=True)
class BatchEstimate:
    """What ``sweep``, ``ablate`` or ``robustness`` will need: ``episodes`` episodes of
    ``per_episode.ticks`` ticks, ``in_flight`` at a time."""

    episodes: int
    in_flight: int
    ticks_total: int
    per_episode: Estimate  # one episode (its logs when it is logged)
    log_bytes: int  # the episode logs written (--log-episodes)
    memory_bytes: int
    disk_free_bytes: int | None
    memory_available_bytes: int | None
    refused: str | None = None

    def as_dict(self) -> dict:
        return asdict(self)


def for_batch(sc, params, seed: int, duration_s: float, *, episodes: int, in_flight: int,
              per_episode_bytes: int, grid_points: int = 0, keep_columns: bool = False,
              log_episodes: int = 0, out_dir: Path | None = None, force: bool,
              what: str) -> BatchEstimate:
    """The estimate of a many-episode command (``what``: "sweep", "ablation", "study"),
    refused (InputError naming ``--episodes``, exit 2) when it cannot fit in memory or its logs
    on the disk, unless ``force``. Memory: the episodes in flight (each as one run's estimate,
    every row with ``keep_columns``), ``per_episode_bytes`` per episode for the results kept,
    and the E‖x‖² grid sums (``grid_points`` floats, a few copies per episode in flight)."""
    system = sc.system
    generator = (system.true_rates if system.true_rates is not None
                 else markov.complete(system.rates, np.random.default_rng(seed)))
    one = estimate(sc, params, duration_s, generator, mcap=log_episodes > 0, rrd=False,
                   out_dir=out_dir, keep_columns=keep_columns)
    n_logs = min(log_episodes, episodes)
    log_b = n_logs * (one.mcap_bytes or 0)
    k = max(1, int(in_flight))
    mem = int(k * one.memory_bytes + episodes * per_episode_bytes
              + grid_points * 8 * 3 * (2 + 2 * k))
    free = disk_free(out_dir) if n_logs and out_dir is not None else None
    avail = memory_available()
    sizes = load_sizes()
    refused = None
    if free is not None and log_b > free:
        refused = f"its {n_logs} episode logs need ~{human(log_b)} but {human(free)} is free"
    elif avail is not None and mem > sizes.fraction_of_available * avail:
        refused = f"it needs ~{human(mem)} of memory but {human(avail)} is available"
    e = BatchEstimate(episodes=int(episodes), in_flight=k, ticks_total=int(episodes) * one.ticks,
                      per_episode=one, log_bytes=log_b, memory_bytes=mem, disk_free_bytes=free,
                      memory_available_bytes=avail, refused=refused)
    if e.refused and not force:
        raise InputError("command line", "--episodes", f"a {what} of {episodes} episodes of "
                         f"{duration_s:g} s is refused: {e.refused} (estimate: "
                         f"{e.ticks_total} ticks, memory ~{human(mem)}); run fewer or shorter "
                         "episodes, or pass --force")
    return e
