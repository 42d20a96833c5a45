"""Results that do not depend on the CPU, shown on one machine.

Three kinds of evidence: (1) every signal, nonlinearity and small-matrix routine on a result path
equals a scalar evaluation in CPython's ``math`` (or CPython's own loops) bit for bit, so no SIMD
kernel chosen at run time is in it; (2) the result-path modules hold no call to numpy's
CPU-dispatched transcendental ufuncs, BLAS/LAPACK (``@``, ``np.linalg``, ``scipy.linalg``,
``einsum``, ``dot``); (3) the stored kernel digests come out the same with OpenBLAS forced onto
other CPUs' kernels, numpy's AVX-512 paths switched off, and numba compiling for a generic x86-64.
"""

from __future__ import annotations

import ast
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from arm_testbed import paths
from arm_testbed.model import portable_linalg as pl
from arm_testbed.model.disturbance import (
    DETERMINISTIC_KINDS,
    N_PARAMS,
    NONLINEARITIES,
    SIGNAL_KINDS,
    STOCHASTIC_KINDS,
    Nonlinearity,
    Signal,
)
from tests import kernel_reference as ref

PKG = paths.ROOT / "arm_testbed"

#: Modules whose numbers reach a log, a metric or a sweep statistic.
RESULT_PATH = sorted(
    [*(PKG / "model").glob("*.py"), *(PKG / "plant").glob("*.py"), *(PKG / "control").glob("*.py"),
     *(PKG / "sim").glob("*.py"), *(PKG / "harness").glob("*.py"),
     PKG / "synthesis" / "ellipsoid.py", PKG / "gym_env.py",
     *(PKG / "telemetry").glob("*.py")])
#: Not on a result path: an independent numpy reference of the compiled RBF basis (tests only).
REFERENCE_ONLY = {PKG / "control" / "rbf.py"}

#: numpy functions that dispatch to CPU-specific SIMD or BLAS/LAPACK kernels at run time.
DISPATCHED = {"exp", "expm1", "exp2", "log", "log1p", "log2", "log10", "power", "float_power",
              "sin", "cos", "tan", "arcsin", "arccos", "arctan", "arctan2", "sinh", "cosh",
              "tanh", "arcsinh", "arccosh", "arctanh", "hypot", "cbrt", "dot", "vdot", "inner",
              "matmul", "tensordot", "einsum", "linalg"}


def _signals() -> list[Signal]:
    return [Signal("zero"), Signal("constant", amplitude=0.37),
            Signal("sine", amplitude=0.8, freq_rad_s=2.3, phase_rad=0.4),
            Signal("decaying_sine", amplitude=1.3, freq_rad_s=3.0, decay_per_s=0.21),
            Signal("step", amplitude=-0.6, t_on_s=1.5),
            Signal("pulse", amplitude=0.9, t_on_s=0.5, t_off_s=2.5)]


def _scalar(sig: Signal, t: float) -> float:
    """The signal's definition, one sample, CPython's math module."""
    a = sig.amplitude
    return {"zero": lambda: 0.0, "constant": lambda: a,
            "sine": lambda: a * math.sin(sig.freq_rad_s * t + sig.phase_rad),
            "decaying_sine": lambda: a * math.exp(-sig.decay_per_s * t) * math.sin(sig.freq_rad_s * t),
            "step": lambda: a if t >= sig.t_on_s else 0.0,
            "pulse": lambda: a if sig.t_on_s <= t < sig.t_off_s else 0.0}[sig.kind]()


def test_every_signal_kind_is_covered():
    assert {s.kind for s in _signals()} == set(DETERMINISTIC_KINDS)
    assert {s.kind for s in _stochastic()} == set(STOCHASTIC_KINDS)
    assert set(DETERMINISTIC_KINDS) | set(STOCHASTIC_KINDS) == set(SIGNAL_KINDS)


def _stochastic() -> list[Signal]:
    return [Signal("white_noise", amplitude=0.3, hold_s=0.004),
            Signal("colored_noise", amplitude=0.5, time_constant_s=0.05),
            Signal("random_walk", amplitude=2.0, walk_bound=0.1),
            Signal("random_steps", amplitude=0.7, rate_per_s=20.0),
            Signal("random_pulses", amplitude=0.4, rate_per_s=30.0, width_s=0.01)]


def _stochastic_scalar(sig: Signal, T: float, z: np.ndarray) -> list[float]:
    """The processes of arm_testbed/model/stochastic.py, tick by tick in CPython's math."""
    a = sig.amplitude

    def u(v: float) -> float:
        return 0.5 * math.erfc(-v / math.sqrt(2.0))

    out, v, left = [], 0.0, 0
    p = -math.expm1(-sig.rate_per_s * T)
    for k in range(z.shape[0]):
        if sig.kind == "white_noise":
            if k % max(1, round(sig.hold_s / T)) == 0:
                v = a * float(z[k, 0])
            out.append(v)
        elif sig.kind == "colored_noise":
            c = math.exp(-T / sig.time_constant_s)
            v = a * float(z[k, 0]) if k == 0 else c * v + a * math.sqrt(1.0 - c * c) * float(z[k, 0])
            out.append(v)
        elif sig.kind == "random_walk":
            b = sig.walk_bound
            if k:
                v = v + a * math.sqrt(T) * float(z[k, 0])
                v = 2 * b - v if v > b else (-2 * b - v if v < -b else v)
                v = min(max(v, -b), b)
            out.append(v)
        else:
            if k and u(float(z[k, 0])) < p:
                v = a * (2.0 * u(float(z[k, 1])) - 1.0)
                left = max(1, round(sig.width_s / T))
            if sig.kind == "random_steps":
                out.append(v)
            else:
                out.append(v if left > 0 else 0.0)
                left -= 1
    return out


@pytest.mark.parametrize("sig", _stochastic(), ids=lambda s: s.kind)
def test_stochastic_signal_equals_scalar_math_bit_for_bit(sig):
    """Each stochastic kind, compiled and drawn block by block, is its definition evaluated tick
    by tick with CPython's math on the same draws (blocks of 333 ticks: the state carries)."""
    from arm_testbed.model.stochastic import sample

    T, n = 0.001, 3000
    got = sample(sig, T, n, np.random.default_rng(5), block_ticks=333)
    z = np.random.default_rng(5).standard_normal((n, 2 if "random_" in sig.kind and
                                                  sig.kind != "random_walk" else 1))
    want = np.array(_stochastic_scalar(sig, T, z))
    assert got.tobytes() == want.tobytes()
    assert np.count_nonzero(np.diff(got)) > 10  # the process moves


@pytest.mark.parametrize("sig", _signals(), ids=lambda s: s.kind)
def test_signal_equals_scalar_math_bit_for_bit(sig):
    t = np.arange(0, 20_000) * 0.001 + 0.0003  # 20 s at 1 kHz, off the grid
    got = sig(t)
    want = np.array([_scalar(sig, float(v)) for v in t])
    assert got.tobytes() == want.tobytes()
    assert sig(float(t[1234])) == want[1234]  # the scalar call is the same value
    assert isinstance(sig(t[7]), float) and sig(t[7]) == want[7]  # a numpy scalar too
    assert sig(t.reshape(100, 200)).tobytes() == want.tobytes()


@pytest.mark.parametrize("kind", NONLINEARITIES)
def test_nonlinearity_equals_scalar_math_bit_for_bit(kind):
    params = {"cogging": (0.1, 60.0, 0.3), "friction": (0.05, 0.02)}.get(kind, ())
    f = Nonlinearity(kind, params)
    p = list(params) + [0.0] * (N_PARAMS - len(params))
    scalar = {"x1_sin_x2": lambda a, b: a * math.sin(b), "zero": lambda a, b: 0.0,
              "x1_squared": lambda a, b: a * a, "sin_x1": lambda a, b: math.sin(a),
              "cogging": lambda a, b: p[0] * math.sin(p[1] * a + p[2]),
              "friction": lambda a, b: -p[0] * math.tanh(b / p[1])}[kind]
    x = np.random.default_rng(3).normal(size=(5000, 2)) * 2.0
    got = f(x)
    want = np.array([scalar(float(a), float(b)) for a, b in x])
    assert got.tobytes() == want.tobytes()


def _py_mul(a, b):
    return [[sum_in_order(a[i][k] * b[k][j] for k in range(len(b))) for j in range(len(b[0]))]
            for i in range(len(a))]


def sum_in_order(terms) -> float:
    s = 0.0
    for v in terms:
        s += v
    return s


@pytest.mark.parametrize("n", [1, 2, 3, 5, 8])
def test_compiled_matmul_is_the_python_loop_bit_for_bit(n):
    """numba neither reassociates the sums nor fuses a·b + c into an FMA (this CPU has FMA)."""
    rng = np.random.default_rng(n)
    a, b = rng.normal(size=(n, n + 1)), rng.normal(size=(n + 1, 3))
    got = pl.matmul(a, b)
    assert got.tobytes() == np.array(_py_mul(a.tolist(), b.tolist())).tobytes()


def test_solve_inverse_lyapunov_expm_are_accurate():
    rng = np.random.default_rng(7)
    for n in (1, 2, 3, 5):
        a = rng.normal(size=(n, n)) + n * np.eye(n)
        b = rng.normal(size=(n, 2))
        np.testing.assert_allclose(pl.solve(a, b), np.linalg.solve(a, b), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(pl.inv(a) @ a, np.eye(n), atol=1e-12)
        stable = rng.normal(size=(n, n)) - (n + 2) * np.eye(n)
        q = -np.eye(n)
        np.testing.assert_allclose(pl.lyapunov(stable, q),
                                   scipy.linalg.solve_continuous_lyapunov(stable, q),
                                   rtol=1e-11, atol=1e-14)
        for scale in (1e-5, 1e-2, 0.5, 4.0, 60.0):  # every Padé degree and the squaring branch
            m = rng.normal(size=(n, n)) * scale
            want = scipy.linalg.expm(m)
            np.testing.assert_allclose(pl.expm(m), want, rtol=1e-10,
                                       atol=1e-13 * max(1.0, np.abs(want).max()))
    with pytest.raises(np.linalg.LinAlgError):
        pl.inv(np.zeros((2, 2)))


def test_row_norms_sum_columns_in_order():
    x = np.random.default_rng(1).normal(size=(1000, 4))
    want = [math.sqrt(sum_in_order(v * v for v in row)) for row in x.tolist()]
    assert pl.row_norms(x).tobytes() == np.array(want).tobytes()


#: A line that says so computes no result (it checks an input, e.g. positive definiteness).
EXEMPT = "# not a result"


def _dispatched_uses(path: Path) -> list[str]:
    text = path.read_text(encoding="utf-8")
    lines = text.splitlines()
    tree = ast.parse(text, str(path))
    # np.linalg as the prefix of np.linalg.LinAlgError names the exception class: no computation
    error_prefix = {id(n.value) for n in ast.walk(tree)
                    if isinstance(n, ast.Attribute) and n.attr == "LinAlgError"}
    found = []
    for node in ast.walk(tree):
        if EXEMPT in lines[getattr(node, "lineno", 1) - 1] or id(node) in error_prefix:
            continue
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.MatMult):
            found.append(f"{path.name}:{node.lineno}: @ (BLAS)")
        elif (isinstance(node, ast.Attribute) and node.attr in DISPATCHED
              and isinstance(node.value, ast.Name) and node.value.id in ("np", "numpy")):
            found.append(f"{path.name}:{node.lineno}: np.{node.attr}")
        elif isinstance(node, ast.Attribute) and node.attr == "dot":
            found.append(f"{path.name}:{node.lineno}: .dot (BLAS)")
        elif isinstance(node, ast.ImportFrom | ast.Import):
            module = getattr(node, "module", None) or ""
            names = [module] + [f"{module}.{a.name}" if module else a.name for a in node.names]
            if any(n.split(".")[:2] in (["scipy", "linalg"], ["numpy", "linalg"]) for n in names):
                found.append(f"{path.name}:{node.lineno}: imports {names}")
    return found


def test_result_path_modules_use_no_cpu_dispatched_numerics():
    assert len(RESULT_PATH) > 40
    bad = [u for p in RESULT_PATH if p not in REFERENCE_ONLY for u in _dispatched_uses(p)]
    assert not bad, bad


def test_the_static_check_catches_each_kind(tmp_path):
    p = tmp_path / "m.py"
    p.write_text("import numpy as np\nimport scipy.linalg\nfrom numpy import linalg\n"
                 "y = a @ b\nz = np.exp(x) + np.tanh(x) + np.linalg.inv(a)\nw = a.dot(b)\n")
    assert len(_dispatched_uses(p)) == 7


_DIGEST = """
import json, sys
sys.path.insert(0, {root!r})
from tests import kernel_reference as ref
from arm_testbed.sim.episode import run_episode
case = ref.CASES[0]
sc, params, seed, duration = ref.case_setup(case)
res = run_episode(sc, params, seed=seed, duration_s=duration, keep_columns=True)
print(json.dumps(ref.describe(res.columns, res.stop_reason)["sha256"]))
"""


@pytest.mark.parametrize("env", [
    {"OPENBLAS_CORETYPE": "Haswell"}, {"OPENBLAS_CORETYPE": "SkylakeX"},
    {"OPENBLAS_CORETYPE": "Prescott"},
    {"NPY_DISABLE_CPU_FEATURES": "AVX512F AVX512CD AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL"},
    {"NUMBA_CPU_NAME": "generic", "NUMBA_CACHE_DIR": "<tmp>"},
], ids=["openblas-haswell", "openblas-skylakex", "openblas-prescott", "numpy-no-avx512",
        "numba-generic-x86-64"])
def test_stored_digests_hold_under_other_cpu_kernels(env, tmp_path):
    """The first reference case under other run-time kernel choices: OpenBLAS's per-CPU kernels,
    numpy without its AVX-512 paths, numba code generated for a generic x86-64 (cold cache)."""
    env = {k: (str(tmp_path / "numba") if v == "<tmp>" else v) for k, v in env.items()}
    full = {**os.environ, **env}
    if sys.platform != "linux" or os.uname().machine != "x86_64":
        pytest.skip("the kernel names are x86-64's")
    out = subprocess.run([sys.executable, "-c", _DIGEST.format(root=str(paths.ROOT))],
                         capture_output=True, text=True, env=full, timeout=600, cwd=paths.ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    want = json.loads(ref.REFERENCE.read_text())[ref.CASES[0][0]]["sha256"]
    assert {k: got[k] for k in ref.COLUMNS} == {k: want[k] for k in ref.COLUMNS}
