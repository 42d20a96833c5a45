"""The ``--resume`` folder: one JSON file per finished (cell, controller), written atomically
(a temporary file renamed into place) as the pair completes, with the identity of what it
measured (suite version, seeds, horizon, the scenario's and the controller files' SHA-256).

A stored result is reused only when its identity equals the run's; a change (a new suite
version, an edited controller or scenario file, other seeds) is refused with one line naming
the file and the field, never resumed silently."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

from arm_testbed.errors import InputError, OutputError


def cell_path(folder: Path, cell: str, controller: str) -> Path:
    """``<folder>/<cell>__<controller>.json`` (both names are file-name safe)."""
    safe = "".join(ch if ch.isalnum() or ch in "_-." else "_" for ch in controller)
    return folder / f"{cell}__{safe}.json"


def check_folder(folder: Path) -> None:
    """Create ``folder`` if needed; InputError when it is a file or cannot be written."""
    if folder.exists() and not folder.is_dir():
        raise InputError(str(folder), None, "--resume: exists and is not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(str(folder), None, f"--resume: cannot create the folder ({exc})"
                         ) from None
    if not os.access(folder, os.W_OK):
        raise InputError(str(folder), None, "--resume: the folder is not writable")


def load(path: Path, identity: dict) -> dict | None:
    """The stored result at ``path`` when it measured ``identity``; None when there is none.

    Raises
    ------
    InputError
        The file is not a stored result, or it measured something else (the field named).
    """
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        stored = data["identity"]
        data["stats"], data["per_episode"]  # noqa: B018  (a complete record)
    except (OSError, ValueError, KeyError, TypeError):
        raise InputError(str(path), None, "not a stored scorecard cell (remove it, or use "
                         "another --resume folder)") from None
    for key, value in identity.items():
        if stored.get(key) != value:
            raise InputError(str(path), f"identity.{key}",
                             f"stored for {stored.get(key)!r}, this run has {value!r}: a "
                             "result is not resumed across a change (remove the file, or use "
                             "another --resume folder)")
    return data


def save(path: Path, record: dict) -> None:
    """Write ``record`` atomically: a reader sees the old file or the whole new one."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".part", dir=path.parent)
        os.fchmod(fd, 0o644)  # mkstemp's 0600 is for secrets; this is a result
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(record, fh, indent=1)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        raise OutputError(str(path), f"cannot write the cell's result ({exc})") from None
