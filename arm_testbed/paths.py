"""Where the project's data folders are (models/, controllers/, scenarios/, logs/)."""

from __future__ import annotations

import os
from pathlib import Path

#: The repository root: the folder holding models/, controllers/ and scenarios/.
ROOT = Path(os.environ.get("ARM_TESTBED_ROOT", Path(__file__).resolve().parents[1]))
MODELS = ROOT / "models"
CONTROLLERS = ROOT / "controllers"
SCENARIOS = ROOT / "scenarios"
LOGS = ROOT / "logs"


def resolve(path: str | Path, relative_to: Path | None = None) -> Path:
    """Resolve a path from a data file: absolute, relative to the file, or to the repo root."""
    p = Path(path)
    if p.is_absolute():
        return p
    if relative_to is not None and (relative_to / p).exists():
        return relative_to / p
    return ROOT / p


def portable(path: str | Path | None) -> str:
    """How a log names a file without naming the machine that wrote it: relative to the
    project root (POSIX separators) when the file lies inside it, else its name and SHA-256
    (``name (sha256 HEX)``; the name alone when it cannot be read). ``""`` for no path."""
    if path is None or str(path) == "":
        return ""
    p = Path(path)
    with _suppress():
        return p.resolve().relative_to(ROOT.resolve()).as_posix()
    import hashlib

    try:
        digest = hashlib.sha256(p.read_bytes()).hexdigest()
    except OSError:
        return p.name
    return f"{p.name} (sha256 {digest})"


def _suppress():
    import contextlib

    return contextlib.suppress(ValueError, OSError)
def check_new(path: str | Path, force: bool, how: str = "pass --force to overwrite it") -> Path:
    """``path``, after refusing (one-line InputError, exit 2, nothing written) to write onto an
    existing file without ``--force``: no command overwrites a file, a shipped one least of
    all, unless asked to."""
    from arm_testbed.errors import InputError

    p = Path(path)
    if p.is_dir():
        raise InputError(str(p), None, "is a folder; a file name is needed here")
    if p.exists() and not force:
        raise InputError(str(p), None, f"exists; {how}")
    return p
