"""The mode process r(t): a continuous-time homogeneous Markov chain with a partially known
generator (transition-rate matrix, TRM) Λ = [λij], eq. (3) and eq. (48) of the paper.

The designer sees only the known entries (``?``/NaN are unknown); the simulation needs a full
generator, given explicitly or drawn from the valid completions with the run's Generator.
Paths are sampled exactly: exponential holding times with rate −λii, then the jump chain
P(i→j) = λij / −λii.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

from arm_testbed.errors import InputError

#: Tolerance for "a row sums to zero" (1/s).
ROW_SUM_TOL = 1e-9


@dataclass(frozen=True)
class RateMatrix:
    """A partially known generator: ``known`` holds NaN where λij is unknown (units 1/s)."""

    known: np.ndarray

    @property
    def s(self) -> int:
        return self.known.shape[0]

    @property
    def unknown_mask(self) -> np.ndarray:
        return np.isnan(self.known)

    def known_set(self, i: int) -> list[int]:
        """S_k^i: indices j (0-based) with λij known."""
        return [j for j in range(self.s) if not np.isnan(self.known[i, j])]

    def unknown_set(self, i: int) -> list[int]:
        """S_uk^i: indices j (0-based) with λij unknown."""
        return [j for j in range(self.s) if np.isnan(self.known[i, j])]

    def admits(self, full: np.ndarray, tol: float = 1e-9) -> bool:
        """Whether a full generator is a completion of this partially known one."""
        mask = ~self.unknown_mask
        return bool(np.allclose(full[mask], self.known[mask], atol=tol, rtol=0.0))


def validate_generator(
    known: np.ndarray, source: str, key: str, s_expected: int | None = None
) -> RateMatrix:
    """Check a partially known TRM and return it; raise InputError naming what is wrong."""
    q = np.asarray(known, dtype=float)
    if q.ndim != 2 or q.shape[0] != q.shape[1]:
        raise InputError(source, key, f"transition-rate matrix must be square, got shape {q.shape}")
    s = q.shape[0]
    if s_expected is not None and s != s_expected:
        raise InputError(
            source, key, f"transition-rate matrix is {s}x{s} but the mode table has {s_expected} modes"
        )
    if np.any(np.isinf(q)):
        raise InputError(source, key, "transition rates must be finite")
    for i in range(s):
        row = q[i]
        off = np.delete(row, i)
        off_known = off[~np.isnan(off)]
        if np.any(off_known < 0):
            raise InputError(
                source, f"{key}[{i}]", f"off-diagonal rate {off_known.min()} < 0 (must be >= 0)"
            )
        diag = row[i]
        n_unknown_off = int(np.isnan(off).sum())
        if not np.isnan(diag):
            if diag > 0 or (diag == 0 and np.any(off_known > 0)):
                raise InputError(
                    source, f"{key}[{i}][{i}]",
                    f"diagonal rate {diag} must be negative when off-diagonal rates are positive "
                    "(rows sum to 0)",
                )
            rest = -diag - off_known.sum()
            if rest < -ROW_SUM_TOL:
                raise InputError(
                    source, f"{key}[{i}]",
                    f"row cannot be completed: known off-diagonal rates sum to {off_known.sum()} "
                    f"> -λii = {-diag}",
                )
            if n_unknown_off == 0 and abs(rest) > ROW_SUM_TOL:
                raise InputError(
                    source, f"{key}[{i}]", f"row sums to {row.sum()}, must sum to 0"
                )
    return RateMatrix(known=q)


def validate_full(full: np.ndarray, rates: RateMatrix, source: str, key: str) -> np.ndarray:
    """Check an explicit ("true") generator: no NaN, valid, and consistent with the known part."""
    q = np.asarray(full, dtype=float)
    if q.shape != rates.known.shape:
        raise InputError(
            source, key, f"true rates have shape {q.shape}, expected {rates.known.shape}"
        )
    if np.any(~np.isfinite(q)):
        raise InputError(source, key, "true rates must be finite numbers (no '?', NaN or inf)")
    validate_generator(q, source, key)
    if not rates.admits(q):
        raise InputError(source, key, "true rates disagree with the known entries of the generator")
    return q


def complete(rates: RateMatrix, rng: np.random.Generator, unknown_rate_max: float = 1.0) -> np.ndarray:
    """Draw a valid completion of the unknown rates (units 1/s).

    Per row: if λii is known, the unknown off-diagonal rates share the remaining mass
    −λii − Σ known off-diagonals with weights from a flat Dirichlet; if λii is unknown, each
    unknown off-diagonal rate is Uniform(0, ``unknown_rate_max``) and λii = −Σ off-diagonals.
    """
    q = rates.known.copy()
    for i in range(rates.s):
        unknown_off = [j for j in rates.unknown_set(i) if j != i]
        if not np.isnan(q[i, i]):
            rest = max(0.0, -q[i, i] - np.nansum(np.delete(q[i], i)))
            if unknown_off:
                w = rng.dirichlet(np.ones(len(unknown_off)))
                q[i, unknown_off] = rest * w
        else:
            for j in unknown_off:
                q[i, j] = rng.uniform(0.0, unknown_rate_max)
            q[i, i] = -np.sum(np.delete(q[i], i))
    return q


@dataclass(frozen=True)
class ModePath:
    """A sampled mode path: mode ``modes[k]`` (0-based) holds on [times[k], times[k+1])."""

    times: np.ndarray  # switch times, s; times[0] = 0
    modes: np.ndarray  # int, 0-based

    def mode_at(self, t: float | np.ndarray) -> np.ndarray:
        idx = np.searchsorted(self.times, t, side="right") - 1
        return self.modes[idx]

    @property
    def n_switches(self) -> int:
        return len(self.times) - 1


#: Switches sampled per compiled call; a signal is checked between chunks (≈ 50 ms each).
PATH_CHUNK = 1 << 20
#: Bytes of memory per sampled switch (switch time float64 + mode int64).
BYTES_PER_SWITCH = 16


def jump_cdfs(generator: np.ndarray) -> np.ndarray:
    """Row i: the cumulative jump-chain distribution P(i→j) = λij / −λii, normalised exactly as
    ``numpy.random.Generator.choice`` does (so the compiled sampler draws the same modes)."""
    s = generator.shape[0]
    out = np.ones((s, s))
    for i in range(s):
        p = np.clip(generator[i], 0.0, None)
        p[i] = 0.0
        if p.sum() > 0:
            c = (p / p.sum()).cumsum()
            out[i] = c / c[-1]
    return out


@njit(cache=True)
def _sample_chunk(generator, cdfs, i, t, horizon_s, rng, times, modes):  # pragma: no cover
    """Up to len(times) switches from mode i at time t: (count, mode, time, finished).

    The draws are those of the reference loop: ``rng.exponential(1/−λii)`` for the holding
    time, then one ``rng.random()`` against the row's CDF (what ``rng.choice(s, p=...)`` does);
    numba's Generator shares the bit generator's state with numpy's, so the path is the same
    bit for bit."""
    s = generator.shape[0]
    n = 0
    while n < times.shape[0]:
        rate = -generator[i, i]
        if rate <= 0:
            return n, i, t, True  # absorbing mode
        t += rng.exponential(1.0 / rate)
        if t >= horizon_s:
            return n, i, t, True
        u = rng.random()
        j = 0
        while j < s - 1 and cdfs[i, j] <= u:
            j += 1
        i = j
        times[n] = t
        modes[n] = i
        n += 1
    return n, i, t, False


def sample_path(
    generator: np.ndarray, initial_mode: int, horizon_s: float, rng: np.random.Generator,
    *, chunk: int = PATH_CHUNK, between_chunks: Callable[[int], None] | None = None,
) -> ModePath:
    """Sample r(t) on [0, horizon_s] exactly (exponential holding times and the jump chain).

    Compiled, in chunks of ``chunk`` switches: after each chunk that does not end the path,
    ``between_chunks(chunks_done)`` is called, which may raise to stop (a command passes
    :func:`arm_testbed.interrupt.chunk_checks`' callback, so a huge horizon can always be
    interrupted); memory is :data:`BYTES_PER_SWITCH` per switch (arm_testbed.sim.budget refuses
    paths that would not fit). The chunk size does not change the path.
    """
    gen = np.ascontiguousarray(generator, dtype=float)
    cdfs = jump_cdfs(gen)
    times = [np.zeros(1)]
    modes = [np.array([int(initial_mode)], dtype=np.int64)]
    i, t = int(initial_mode), 0.0
    while True:
        tb = np.empty(chunk)
        mb = np.empty(chunk, dtype=np.int64)
        n, i, t, finished = _sample_chunk(gen, cdfs, i, t, float(horizon_s), rng, tb, mb)
        times.append(tb[:n].copy() if n < chunk else tb)
        modes.append(mb[:n].copy() if n < chunk else mb)
        if finished:
            break
        if between_chunks is not None:
            between_chunks(len(times) - 1)
    return ModePath(times=np.concatenate(times), modes=np.concatenate(modes))
