"""Random Theorem-4 problems of the arm's shape, for the synthesis benchmark (``synth_scaling``)
and the solver tests: a partially known transition-rate matrix (:func:`random_rates`) and a
stabilisable Markovian jump system (:func:`random_system`)."""

from __future__ import annotations

import numpy as np

#: The open-loop spectral abscissa of the random systems' common A0 (1/s).
SYNTH_ABSCISSA = -0.1


def random_rates(s: int, rng: np.random.Generator):
    """A partially known TRM like eq. (48): per row, all known, or λii known with some
    off-diagonal rates unknown, or λii unknown with some off-diagonal rates unknown.

    Rows with λii unknown imply X1i ⪯ X1j for their unknown j (eqs. 44 + 45 with the margin ε);
    a cycle of such rows would force equalities and leave no strictly feasible point, so among
    them unknown entries point only to higher-numbered rows.
    """
    from arm_testbed.model.markov import validate_generator

    full = rng.uniform(0.05, 0.5, (s, s))
    np.fill_diagonal(full, 0.0)
    np.fill_diagonal(full, -full.sum(axis=1))
    known = full.copy()
    kinds = rng.integers(3, size=s)  # 0 known row, 1 λii known, 2 λii unknown
    if s == 2:
        kinds[kinds == 1] = 0  # one unknown off-diagonal would be fixed by the row sum anyway
    kmax = max(1, s // 3)
    for i in range(s):
        if kinds[i] == 0:
            continue
        if kinds[i] == 2:
            known[i, i] = np.nan
        cand = [j for j in range(s) if j != i and (kinds[i] == 1 or kinds[j] != 2 or j > i)]
        if cand:
            k = min(int(rng.integers(1, kmax + 1)), len(cand))
            known[i, rng.choice(cand, k, replace=False)] = np.nan
    return validate_generator(known, "bench", "rates"), full


def random_system(s: int, n: int, rng: np.random.Generator, r: int = 2):
    """A random MJS of the arm's shape: n states, scalar input, r = 2 exosystem states.

    A_i = A0 + small mode perturbation, with A0's spectral abscissa set to SYNTH_ABSCISSA
    (harder open-loop-unstable draws are infeasible or borderline at γ = 2 for many modes, which
    measures the solvers' failure handling, not their speed); B_i a scaled common direction
    (controllable generically); W a common rotation with V_i near a common V0 (a common
    observer gain L exists); M, N, E, G small; z = x.
    """
    from arm_testbed.model.system import MJSystem, Mode

    a0 = rng.normal(0.0, 0.5 / np.sqrt(n), (n, n))
    a0 -= (np.linalg.eigvals(a0).real.max() - SYNTH_ABSCISSA) * np.eye(n)
    b0 = rng.normal(0.0, 1.0, (n, 1))
    b0 /= np.linalg.norm(b0)
    v0 = rng.normal(0.0, 1.0, (1, r))
    v0 /= np.linalg.norm(v0)
    w = np.array([[0.0, 0.5], [-0.5, 0.0]])
    modes = []
    for _ in range(s):
        modes.append(Mode(
            A=a0 + 0.1 * rng.normal(0.0, 1.0 / np.sqrt(n), (n, n)),
            B=b0 * rng.uniform(0.5, 1.5),
            E=0.05 * rng.normal(0.0, 1.0, (n, 1)),
            M=0.1 * rng.normal(0.0, 1.0, (n, 1)) / np.sqrt(n),
            N=0.1 * rng.normal(0.0, 1.0, (1, n)) / np.sqrt(n),
            W=w, G=0.1 * rng.normal(0.0, 1.0, (r, 1)),
            V=v0 + 0.1 * rng.normal(0.0, 1.0, (1, r)),
            C1=np.eye(n), C2=np.zeros((n, r)),
        ))
    rates, full = random_rates(s, rng)
    return MJSystem(modes=tuple(modes), rates=rates, true_rates=full, torque_limit=1.0,
                    x0=np.zeros(n), omega0=np.zeros(r), initial_mode=0,
                    source=f"bench random system s={s} n={n}")
