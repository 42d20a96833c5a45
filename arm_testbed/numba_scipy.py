"""numba's start-up without SciPy: SciPy is imported when numba first needs BLAS, not before.

numba's first compile or cache load imports its lowering registries, and one of them
(``numba/np/arraymath.py``, at import) checks that BLAS is there by importing
``scipy.linalg.cython_blas``: all of ``scipy.linalg`` (≈ 0.35 s here), whether or not a kernel
ever calls BLAS. The testbed's kernels never do (arm_testbed/model/portable_linalg.py), and
numba's BLAS-backed functions (``np.dot``, ``np.linalg.*``) import SciPy themselves when they
are compiled. :func:`install` answers that one check's import with "not found", and as soon as
the registry has recorded it, sets numba's flag back to what the check would have found (SciPy
installed: True), so numba compiles exactly what it would have; only the import moves to the
first kernel that needs it (in the CLI's commands: none but SciPy's own users). numba's guard
against a SciPy built for the other LAPACK integer width runs then too, with that import.
"""

from __future__ import annotations

import importlib.util
import sys

_SCIPY = ("scipy", "scipy.linalg", "scipy.linalg.cython_blas")
_CHECK = ("_check_blas", "arraymath.py")


def _in_blas_check() -> bool:
    """Whether this import comes from numba's BLAS check (on this thread's stack)."""
    f = sys._getframe(2)
    while f is not None:
        code = f.f_code
        if code.co_name == _CHECK[0] and code.co_filename.endswith(_CHECK[1]):
            return True
        f = f.f_back
    return False


class _DeferScipy:
    """Refuses SciPy to numba's BLAS check once, then restores the check's answer and leaves
    ``sys.meta_path`` (a meta-path finder by protocol, ``find_spec``; importlib.abc is not
    imported for it)."""

    refused = False

    def find_spec(self, name, path=None, target=None):
        if not self.refused:
            if name in _SCIPY and _in_blas_check():
                self.refused = True
                raise ModuleNotFoundError(f"{name}: imported when numba needs BLAS", name=name)
            return None
        arraymath = sys.modules.get("numba.np.arraymath")
        spec = getattr(arraymath, "__spec__", None)
        if arraymath is None or getattr(spec, "_initializing", False):
            return None  # the registry is still being imported
        self._restore(arraymath)
        return None

    def _restore(self, arraymath) -> None:
        uninstall()
        if getattr(arraymath, "_HAVE_BLAS", True) is False:
            arraymath._HAVE_BLAS = importlib.util.find_spec("scipy") is not None


_FINDER = _DeferScipy()


def install() -> None:
    """Defer SciPy's import by numba's registries (a no-op once they are loaded)."""
    if "numba.np.arraymath" in sys.modules or "scipy.linalg" in sys.modules:
        return
    if _FINDER not in sys.meta_path:
        sys.meta_path.insert(0, _FINDER)


def uninstall() -> None:
    if _FINDER in sys.meta_path:
        sys.meta_path.remove(_FINDER)
