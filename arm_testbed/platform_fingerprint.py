"""The platform a run's numbers were computed on: CPU, the instruction sets numpy and numba use,
OS, C library, BLAS and the numerical libraries' versions.

Every log carries it (MCAP metadata ``arm_testbed.run``, key ``platform``, and the reproduction
record), and so do ``sweep --json`` and ``bench --json``. ``replay --verify`` of a log written
on another platform names the fields that differ and still compares bit for bit.

:data:`RESULT_FIELDS` are the fields that can change a result computed by the same source
code: the machine's instruction-set family (x86-64 / aarch64: other code generation and
libm), the C library (``math.exp``, ``sin``, ``tanh`` … that compiled code calls come from its
libm) and the versions of Python, numpy, numba, llvmlite (numba's code generator) and MuJoCo.
A Dask worker whose result fields differ from the client's is refused
(:mod:`arm_testbed.sim.cluster`). The CPU model and its ISA features are recorded but not in
that list: the kernels are compiled without fast-math (no FMA contraction, no reassociation),
and the numbers that reach a result are computed without CPU-dispatched numpy
transcendentals or run-time-chosen BLAS kernels, so two x86-64 CPUs give the same bits.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import platform
from importlib import metadata
from pathlib import Path

#: Fields that can change a result (see the module docstring); a cluster worker must match.
RESULT_FIELDS = ("machine", "libc", "python", "numpy", "numba", "llvmlite", "mujoco")
#: Version fields, read from the installed distributions.
VERSION_FIELDS = ("python", "numpy", "numba", "llvmlite", "mujoco", "scipy")


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; elsewhere ``platform.processor()``)."""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("model name", "Model", "Hardware")) and ":" in line:
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine() or "unknown"


def numpy_simd() -> tuple[str, str]:
    """numpy's compiled-in baseline and the dispatched SIMD targets this CPU runs
    (as ``np.show_runtime`` reports them)."""
    try:
        from numpy._core._multiarray_umath import (
            __cpu_baseline__,
            __cpu_dispatch__,
            __cpu_features__,
        )
    except ImportError:  # numpy < 2
        try:
            from numpy.core._multiarray_umath import (  # type: ignore[no-redef]
                __cpu_baseline__,
                __cpu_dispatch__,
                __cpu_features__,
            )
        except ImportError:
            return "unknown", "unknown"
    found = [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]
    return " ".join(__cpu_baseline__) or "none", " ".join(found) or "none"


def numba_target() -> tuple[str, str]:
    """The CPU name and features numba compiles for (``NUMBA_CPU_NAME`` /
    ``NUMBA_CPU_FEATURES`` when set, else LLVM's host CPU)."""
    try:
        import llvmlite.binding as ll
        import numba

        name = numba.config.CPU_NAME or ll.get_host_cpu_name()
        features = numba.config.CPU_FEATURES
        if not features:
            host = ll.get_host_cpu_features()
            features = ",".join(sorted(k for k, on in host.items() if on))
        return str(name), str(features)
    except Exception:  # noqa: BLE001 - the fingerprint never stops a run
        return "unknown", "unknown"


def blas() -> tuple[str, str]:
    """The BLAS numpy was built with (``numpy.show_config``) and, for OpenBLAS, the kernel it
    chose at run time (``openblas_get_config``, e.g. ``... DYNAMIC_ARCH ... SkylakeX ...``)."""
    name = "unknown"
    with contextlib.suppress(Exception):
        import numpy as np

        info = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
        name = f"{info.get('name', 'unknown')} {info.get('version', '')}".strip()
    return name, _openblas_config()


def _openblas_config() -> str:
    """OpenBLAS's run-time configuration string from the library numpy loaded (Linux)."""
    try:
        import numpy  # noqa: F401 - loads its BLAS

        libs = sorted({line.split()[-1] for line in Path("/proc/self/maps").read_text().splitlines()
                       if "openblas" in line.lower() and line.split()[-1].startswith("/")})
    except OSError:
        return "unknown"
    for lib in libs:
        try:
            handle = ctypes.CDLL(lib)
        except OSError:
            continue
        for sym in ("scipy_openblas_get_config64_", "scipy_openblas_get_config",
                    "openblas_get_config64_", "openblas_get_config"):
            fn = getattr(handle, sym, None)
            if fn is not None:
                fn.restype = ctypes.c_char_p
                with contextlib.suppress(Exception):
                    return " ".join(fn().decode("ascii", "replace").split())
    return "unknown"


def _version(dist: str) -> str:
    if dist == "python":
        return platform.python_version()
    return package_version(dist)


@functools.cache
def package_version(dist: str) -> str:
    """``importlib.metadata.version(dist)``, or "not installed", once per process; read from
    the ``Version:`` line of the METADATA's header instead of parsing the whole file as an
    e-mail message (numpy's and scipy's are ~100 kB: ≈ 5 ms a package)."""
    try:
        found = metadata.distribution(dist)
    except metadata.PackageNotFoundError:
        return "not installed"
    for line in (found.read_text("METADATA") or "").splitlines():
        if not line.strip():  # the header ends at the first blank line
            break
        if line.startswith("Version:"):
            return line[len("Version:"):].strip()
    return found.version


@functools.cache
def _fingerprint() -> tuple[tuple[str, str], ...]:
    simd_base, simd_found = numpy_simd()
    numba_cpu, numba_features = numba_target()
    blas_name, blas_runtime = blas()
    libc = " ".join(v for v in platform.libc_ver() if v) or "unknown"
    fp = {
        "cpu_model": cpu_model(),
        "machine": platform.machine() or "unknown",
        "numpy_simd_baseline": simd_base,
        "numpy_simd_dispatch": simd_found,
        "numba_cpu": numba_cpu,
        "numba_cpu_features": numba_features,
        "os": f"{platform.system()} {platform.release()}".strip(),
        "libc": libc,
        "blas": blas_name,
        "blas_runtime": blas_runtime,
        **{k: _version(k) for k in VERSION_FIELDS},
    }
    return tuple(fp.items())


def fingerprint() -> dict[str, str]:
    """This process's platform, every value a string (computed once per process)."""
    return dict(_fingerprint())


def result_fields(fp: dict) -> dict[str, str]:
    """The :data:`RESULT_FIELDS` of a fingerprint (missing ones as ``"unknown"``)."""
    return {k: str(fp.get(k, "unknown")) for k in RESULT_FIELDS}


def differences(a: dict, b: dict, fields=None) -> list[str]:
    """The fields (of ``fields``, default all of either) whose values differ."""
    keys = list(fields) if fields is not None else list(dict.fromkeys([*a, *b]))
    return [k for k in keys if str(a.get(k, "unknown")) != str(b.get(k, "unknown"))]


def describe_differences(logged: dict, here: dict, fields=None, width: int = 60) -> str:
    """``cpu_model 'X' here 'Y'; libc …`` for the fields that differ (long values cut)."""
    def cut(v) -> str:
        s = str(v)
        return s if len(s) <= width else s[: width - 1] + "…"

    return "; ".join(f"{k} {cut(logged.get(k, 'unknown'))!r}, here {cut(here.get(k, 'unknown'))!r}"
                     for k in differences(logged, here, fields))
