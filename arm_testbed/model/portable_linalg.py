"""Small dense matrices in a fixed order of IEEE-754 double operations: the same bits on every CPU.

numpy's ``@``, ``np.linalg`` and ``scipy.linalg`` hand their work to BLAS/LAPACK, and OpenBLAS
(built with DYNAMIC_ARCH) picks its kernels at run time from the CPU: on an AVX-512 Intel CPU its
SkylakeX kernels sum in another order than its Haswell or Zen kernels, so the discretised
observer, exosystem and law matrices differed in their last bits from one machine to another,
and with them every logged column downstream. The matrices the testbed carries are 2×2 to 6×6
and are built once per setup, so plain Python loops cost nothing measurable and fix the order:
each sum runs over its index from 0 upwards, each product and quotient is one rounding. The two
loops that do the work (:func:`_mul`, :func:`_solve_into`) are compiled with numba, which neither
reassociates nor contracts ``a * b + c`` into an FMA without ``fastmath``; the tests compare
them bit for bit with the same loops run by CPython. Linear combinations are numpy's
elementwise ``*`` and ``+``, each one correctly rounded whatever SIMD width carries it.

Every function takes array-likes and returns a float64 ``numpy.ndarray``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import njit

# Higham (2005), "The scaling and squaring method for the matrix exponential revisited",
# Table 2.3 (θ_m) and the Padé coefficients b_0..b_m of r_m(x) = p_m(x) / p_m(−x).
_THETA = {3: 1.495585217958292e-2, 5: 2.539398330063230e-1, 7: 9.504178996162932e-1,
          9: 2.097847961257068e0, 13: 5.371920351148152e0}
_PADE = {
    3: (120.0, 60.0, 12.0, 1.0),
    5: (30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0),
    7: (17297280.0, 8648640.0, 1995840.0, 277200.0, 25200.0, 1512.0, 56.0, 1.0),
    9: (17643225600.0, 8821612800.0, 2075673600.0, 302702400.0, 30270240.0, 2162160.0,
        110880.0, 3960.0, 90.0, 1.0),
    13: (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
         129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
         40840800.0, 960960.0, 16380.0, 182.0, 1.0),
}


def _rows(a: Sequence | np.ndarray) -> np.ndarray:
    arr = np.ascontiguousarray(a, dtype=np.float64)
    if arr.ndim != 2:
        raise ValueError(f"expected a matrix, got shape {arr.shape}")
    return arr


@njit(cache=True)
def _mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """A B, each entry Σ_k a_ik b_kj summed from k = 0 up."""
    rows, inner, cols = a.shape[0], b.shape[0], b.shape[1]
    out = np.empty((rows, cols))
    for i in range(rows):
        for j in range(cols):
            s = 0.0
            for k in range(inner):
                s += a[i, k] * b[k, j]
            out[i, j] = s
    return out


@njit(cache=True)
def _solve_into(m: np.ndarray, n: int) -> bool:  # pragma: no cover - compiled
    """Gaussian elimination with partial pivoting (the first largest pivot) on the augmented
    [A | B] (n rows), in place; back substitution leaves X in m[:, n:]. False if A is singular."""
    width = m.shape[1]
    for c in range(n):
        p = c
        for r in range(c + 1, n):
            if abs(m[r, c]) > abs(m[p, c]):
                p = r
        if m[p, c] == 0.0 or not np.isfinite(m[p, c]):
            return False
        if p != c:
            for j in range(width):
                m[c, j], m[p, j] = m[p, j], m[c, j]
        for r in range(c + 1, n):
            f = m[r, c] / m[c, c]
            if f != 0.0:
                for j in range(c, width):
                    m[r, j] -= f * m[c, j]
    for i in range(n - 1, -1, -1):
        for j in range(n, width):
            s = m[i, j]
            for k in range(i + 1, n):
                s -= m[i, k] * m[k, j]
            m[i, j] = s / m[i, i]
    return True


def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    n = a.shape[0]
    if a.shape != (n, n) or b.shape[0] != n:
        raise ValueError("solve needs a square A and a B with as many rows")
    m = np.ascontiguousarray(np.hstack([a, b]))
    if not _solve_into(m, n):
        raise np.linalg.LinAlgError("singular matrix")
    return m[:, n:].copy()


def _eye(n: int) -> np.ndarray:
    return np.eye(n)


def _lin(*terms: tuple[float, np.ndarray]) -> np.ndarray:
    """Σ c_t M_t, summed in the order given (elementwise, one rounding per * and +)."""
    out = np.zeros_like(terms[0][1])
    for c, m in terms:
        out = out + c * m
    return out


def matmul(a: Sequence | np.ndarray, b: Sequence | np.ndarray) -> np.ndarray:
    """A B for matrices (a vector is taken as a column and returned as a vector)."""
    b_arr = np.asarray(b, dtype=np.float64)
    vec = b_arr.ndim == 1
    out = _mul(_rows(a), _rows(b_arr[:, None] if vec else b_arr))
    return out[:, 0] if vec else out


def solve(a: Sequence | np.ndarray, b: Sequence | np.ndarray) -> np.ndarray:
    """X with A X = B (B a matrix or a vector)."""
    b_arr = np.asarray(b, dtype=np.float64)
    vec = b_arr.ndim == 1
    out = _solve(_rows(a), _rows(b_arr[:, None] if vec else b_arr))
    return out[:, 0] if vec else out


def inv(a: Sequence | np.ndarray) -> np.ndarray:
    """A⁻¹ (raises ``numpy.linalg.LinAlgError`` when A is singular)."""
    rows = _rows(a)
    return _solve(rows, _eye(rows.shape[0]))


def lyapunov(a: Sequence | np.ndarray, q: Sequence | np.ndarray) -> np.ndarray:
    """X with A X + X Aᵀ = Q (scipy's ``solve_continuous_lyapunov`` convention), from the
    n² × n² Kronecker system (I ⊗ A + A ⊗ I) vec(X) = vec(Q), row-major vec."""
    ar, qr = _rows(a), _rows(q)
    n = ar.shape[0]
    big = np.zeros((n * n, n * n))
    for i in range(n):
        for j in range(n):
            for k in range(n):
                big[i * n + j, k * n + j] += ar[i, k]  # (A X)_ij = Σ_k A_ik X_kj
                big[i * n + j, i * n + k] += ar[j, k]  # (X Aᵀ)_ij = Σ_k X_ik A_jk
    return _solve(big, qr.reshape(n * n, 1)).reshape(n, n)


def expm(a: Sequence | np.ndarray) -> np.ndarray:
    """e^A by scaling and squaring with a Padé approximant (Higham 2005, Algorithm 2.3, without
    the later balancing refinements): the degree m is the smallest of 3, 5, 7, 9, 13 whose θ_m
    bounds ‖A‖₁; past θ_13, A is scaled by 2^−s and the result squared s times."""
    ar = _rows(a)
    n = ar.shape[0]
    if ar.shape != (n, n):
        raise ValueError("expm needs a square matrix")
    if not np.isfinite(ar).all():
        raise ValueError("expm of a matrix with a non-finite entry")
    norm1 = 0.0
    for j in range(n):  # ‖A‖₁, the largest column sum, in a fixed order
        col = 0.0
        for i in range(n):
            col += abs(float(ar[i, j]))
        norm1 = max(norm1, col)
    eye = _eye(n)
    squarings = 0
    for m in (3, 5, 7, 9):
        if norm1 <= _THETA[m]:
            break
    else:
        m = 13
        if norm1 > _THETA[13]:
            mant, ex = math.frexp(norm1 / _THETA[13])  # norm/θ = mant·2^ex, 0.5 <= mant < 1
            squarings = ex if mant > 0.5 else ex - 1  # smallest s with norm/2^s <= θ_13
            ar = ar * math.ldexp(1.0, -squarings)  # exact: a power of two
    b = _PADE[m]
    a2 = _mul(ar, ar)
    if m == 13:
        a4 = _mul(a2, a2)
        a6 = _mul(a4, a2)
        u = _mul(ar, _lin((1.0, _mul(a6, _lin((b[13], a6), (b[11], a4), (b[9], a2)))),
                          (b[7], a6), (b[5], a4), (b[3], a2), (b[1], eye)))
        v = _lin((1.0, _mul(a6, _lin((b[12], a6), (b[10], a4), (b[8], a2)))),
                 (b[6], a6), (b[4], a4), (b[2], a2), (b[0], eye))
    else:
        powers = [eye, a2]
        while len(powers) <= m // 2:
            powers.append(_mul(powers[-1], a2))
        u = _mul(ar, _lin(*((b[2 * k + 1], powers[k]) for k in range(m // 2 + 1))))
        v = _lin(*((b[2 * k], powers[k]) for k in range(m // 2 + 1)))
    r = _solve(_lin((1.0, v), (-1.0, u)), _lin((1.0, v), (1.0, u)))
    for _ in range(squarings):
        r = _mul(r, r)
    return r


def row_squared_norms(x: Sequence | np.ndarray) -> np.ndarray:
    """‖x_k‖² per row of x (m, n): Σ_j x_kj², summed over the columns from j = 0 up (numpy's
    reductions and einsum may split a row between SIMD lanes; elementwise ops never do)."""
    x = np.asarray(x, dtype=np.float64)
    out = np.zeros(x.shape[0])
    for j in range(x.shape[1]):
        out = out + x[:, j] * x[:, j]
    return out


def row_norms(x: Sequence | np.ndarray) -> np.ndarray:
    """‖x_k‖ per row of x (m, n), from :func:`row_squared_norms` (sqrt is correctly rounded)."""
    return np.sqrt(row_squared_norms(x))
