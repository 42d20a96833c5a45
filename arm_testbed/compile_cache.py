"""Where numba keeps the compiled kernels: a folder named by a hash of the package's sources.

numba's own cache (``cache=True``) is invalidated only when the file of the function it compiled
changes, not when a compiled function it calls (another module's stage) does, so a kernel could
run a stale copy of a stage after an edit or an upgrade. Keying the whole cache folder on every
source file of the package rules that out; the old folders are left for the user to delete.
Set ``NUMBA_CACHE_DIR`` to choose the folder yourself.
"""

from __future__ import annotations

import hashlib
import json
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
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "arm-testbed" / "numba"
    root = str(Path(__file__).resolve().parent)
    memo = base / f"sources-{hashlib.sha256(root.encode()).hexdigest()[:12]}.json"  # per tree
    os.environ["NUMBA_CACHE_DIR"] = str(base / source_hash(memo)[:16])


def _sources(root: str) -> list[tuple[str, ...]]:
    """The package's ``*.py`` files as path parts relative to ``root``, in the order of
    ``sorted(Path(root).rglob("*.py"))``."""
    files = []
    for dirpath, _dirnames, filenames in os.walk(root):
        rel = os.path.relpath(dirpath, root)
        parts = () if rel == "." else tuple(rel.split(os.sep))
        files += [(*parts, n) for n in filenames if n.endswith(".py")]
    return sorted(files)


def source_hash(memo: Path | None = None) -> str:
    """SHA-256 (hex) of every source file of the package, names and contents.

    ``memo`` (a small JSON file) keeps the last hash with the files' sizes and modification
    times (ns): while none of them changed, the hash is read from it instead of reading the
    sources (~20 ms), the same trust numba's own cache puts in a file's size and time. Any
    change of either hashes the contents again."""
    root = str(Path(__file__).resolve().parent)
    files = _sources(root)
    stamp = hashlib.sha256()
    for parts in files:
        st = os.stat(os.path.join(root, *parts))
        stamp.update(f"{'/'.join(parts)}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    key = f"{root}\0{stamp.hexdigest()}"
    if memo is not None:
        try:
            kept = json.loads(memo.read_text())
            if kept.get("stamp") == key and isinstance(kept.get("hash"), str):
                return kept["hash"]
        except (OSError, ValueError, AttributeError):
            pass
    h = hashlib.sha256()
    for parts in files:
        with open(os.path.join(root, *parts), "rb") as fh:
            data = fh.read()
        h.update("/".join(parts).encode())
        h.update(data)
    digest = h.hexdigest()
    if memo is not None:
        try:  # written whole or not at all (several processes may start at once)
            memo.parent.mkdir(parents=True, exist_ok=True)
            tmp = memo.with_name(f"{memo.name}.{os.getpid()}.tmp")
            tmp.write_text(json.dumps({"stamp": key, "hash": digest}))
            os.replace(tmp, memo)
        except OSError:
            pass
    return digest
