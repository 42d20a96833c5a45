"""Where numba keeps the compiled kernels: a folder named by a hash of the package's sources.

numba's own cache (``cache=True``) is invalidated only when the file of the function it compiled
changes, not when a compiled function it calls (another module's stage) does, so a kernel could
run a stale copy of a stage after an edit or an upgrade. Keying the whole cache folder on every
source file of the package rules that out; the old folders are left for the user to delete.
Set ``NUMBA_CACHE_DIR`` to choose the folder yourself.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path


def configure() -> None:
    """Point NUMBA_CACHE_DIR at this source tree's folder, and keep Intel's SVML out of numba's
    loop vectoriser (before numba is imported): with SVML present (the ``intel-cmplr-lib-rt``
    package), numba would hand vectorisable ``math.sin``/``math.exp`` loops to SVML's SIMD
    versions, whose bits differ from the C library's scalar ones the testbed's results use."""
    os.environ.setdefault("NUMBA_DISABLE_INTEL_SVML", "1")
    if "NUMBA_CACHE_DIR" in os.environ:
        return
    pkg = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for f in sorted(pkg.rglob("*.py")):
        h.update(str(f.relative_to(pkg)).encode())
        h.update(f.read_bytes())
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    os.environ["NUMBA_CACHE_DIR"] = str(base / "arm-testbed" / "numba" / h.hexdigest()[:16])
