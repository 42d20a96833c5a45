"""Disturbance plug-ins: a user's class that produces a load torque at the joint, named with
``--disturbance path/to/file.py:ClassName`` or ``package.module:ClassName`` (constructor
arguments from the ``[params]`` table of ``--disturbance-params FILE``), or as an object in the
API. Imported only because the user named it, the same way as controller plug-ins
(arm_testbed/control/plugin.py: the file's bytes are hashed, then executed from those bytes; the
spec and the SHA-256 go into ``run --json`` and the log's run record).

The protocol, per episode (a fresh instance each episode)::

    reset(seed: int, x0: np.ndarray, mode: int) -> None    # the episode's seed, x(0), r(0) 0-based
    torque(t: float, x: np.ndarray, mode: int) -> float    # N·m at t_k, the TRUE state and mode

``torque`` is called once per control tick; the value is held over the period and added to the
scenario's ``[disturbance] load`` (the column ``d_load`` logs the sum). It reaches the plant
only (``qfrc_applied``), never a controller. A plug-in that raises, or returns anything but a
finite number, stops the episode with reason ``disturbance_error`` (``run`` exits 3; the log is
closed complete, with that stop). A plug-in that needs randomness should draw it from a
Generator seeded with ``reset``'s seed, so that a seed repeats its run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from arm_testbed.control import plugin as _plugin
from arm_testbed.errors import InputError

#: The methods a disturbance plug-in must have.
METHODS = ("reset", "torque")


@dataclass(frozen=True)
class DisturbanceSpec:
    """A disturbance plug-in as data (picklable): the spec, the file's SHA-256, the arguments;
    ``instance`` holds an API caller's ready object instead."""

    spec: str
    target: str
    class_name: str
    source_path: Path | None
    sha256: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    params_path: Path | None = None
    params_text: str = ""
    instance: Any = field(default=None, compare=False, repr=False)

    def record(self) -> dict:
        """What the log and ``run --json`` say about it (``disturbance``)."""
        from arm_testbed import paths

        return {"spec": self.spec, "class": self.class_name, "sha256": self.sha256,
                "source_path": paths.portable(self.source_path) or None if self.source_path
                else None,
                "params_file": paths.portable(self.params_path) or None if self.params_path
                else None, "kwargs": self.kwargs}

    def make(self):
        """A fresh disturbance for one episode (the API's object itself, when one was given)."""
        if self.instance is not None:
            return self.instance
        cls = _plugin._load_class(self.spec, self.target, self.class_name,
                                  expect_sha=self.sha256 or None)[0]
        return _plugin.construct(cls, self.kwargs, self)


def load_disturbance(spec: str, params_file: Path | None = None, *, kwargs: dict | None = None,
                     expect_sha: str | None = None) -> DisturbanceSpec:
    """Load and check a disturbance plug-in: importable, the class builds with the ``[params]``
    arguments (or ``kwargs``, e.g. a log's) and has ``reset`` and ``torque``. ``expect_sha``: the
    SHA-256 the file must have, checked on the bytes that are then executed (PluginChanged
    before any import). Any problem is one line (InputError, exit 2)."""
    spec = str(spec)
    target, class_name = _plugin.parse_spec(spec, "--disturbance", "disturbance")
    cls, source, sha = _plugin._load_class(spec, target, class_name, expect_sha=expect_sha)
    if kwargs is not None:
        text = ""
    else:
        kwargs, text = ({}, "") if params_file is None else _plugin.read_params(Path(params_file))
    ds = DisturbanceSpec(spec, target, class_name, source, sha, dict(kwargs),
                         Path(params_file) if params_file else None, text)
    check_disturbance(_plugin.construct(cls, kwargs, ds), str(source or target))
    return ds


def to_blob(ds: DisturbanceSpec) -> bytes:
    """The plug-in as content for a worker without this filesystem (a sweep's work unit):
    :func:`arm_testbed.control.plugin.spec_blob` (an API caller's ready object: its name only;
    :func:`from_blob` refuses it)."""
    return _plugin.spec_blob(ds, "disturbance")


def from_blob(blob: bytes, folder: Path) -> DisturbanceSpec:
    """The DisturbanceSpec a worker rebuilds from :func:`to_blob`'s bytes: a file plug-in is
    written into ``folder`` and imported from there (its SHA-256 checked on the bytes that are
    executed); the record keeps the client's spec."""
    d, target = _plugin.unpack_blob(blob, folder, "disturbance",
                                    "--disturbance file.py:ClassName")
    cls, source, sha = _plugin._load_class(d["spec"], target, d["class"],
                                           expect_sha=d["sha256"] or None)
    ds = DisturbanceSpec(d["spec"], target, d["class"], source, sha, dict(d["kwargs"]),
                         Path(d["params_path"]) if d["params_path"] else None, d["params_text"])
    check_disturbance(_plugin.construct(cls, ds.kwargs, ds), str(source or target))
    return ds


def from_instance(obj) -> DisturbanceSpec:
    """An API caller's object as a spec (its class's module and file for the record)."""
    import hashlib
    import inspect

    check_disturbance(obj, type(obj).__name__)
    try:
        src = inspect.getsourcefile(type(obj))
    except TypeError:
        src = None
    source = Path(src).resolve() if src else None
    sha = hashlib.sha256(source.read_bytes()).hexdigest() if source and source.is_file() else ""
    return DisturbanceSpec(f"{type(obj).__module__}:{type(obj).__qualname__}",
                           type(obj).__module__, type(obj).__qualname__, source, sha,
                           instance=obj)


def check_disturbance(obj, where: str) -> None:
    for name in METHODS:
        if not callable(getattr(obj, name, None)):
            raise InputError(where, name, f"{type(obj).__name__} has no method {name}() (the "
                             "disturbance protocol: reset(seed, x0, mode), torque(t, x, mode))")


def torque_value(value) -> float:
    """``torque()``'s return value as a float; ValueError unless it is a finite number."""
    if isinstance(value, bool) or not isinstance(value, int | float) and not hasattr(
            value, "__float__"):
        raise ValueError(f"torque() returned {value!r}, not a number")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"torque() returned {v!r}, not a finite number")
    return v

