"""Validated reading of TOML data files.

Every key that is read is checked for type, shape, finiteness, sign (when asked) and magnitude
(|value| <= :data:`MAX_ABS` unless a getter is told otherwise), and every key that is *not*
read is reported: a typo in a data file must never be ignored silently. All failures raise
:class:`~arm_testbed.errors.InputError` naming the file and the dotted key, before any value
reaches numpy, scipy or cvxpy.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from arm_testbed.errors import InputError

#: Default bound on |number| read from a data file. Far beyond any physical value of the
#: testbed (torques, gains, rates, times), and small enough that products of a few of them
#: stay finite in float64 (no overflow to inf inside the solvers); a getter may raise it.
MAX_ABS = 1e15


def load_toml(path: Path) -> dict[str, Any]:
    """Read a TOML file, turning a missing file or a syntax error into an InputError."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise InputError(str(path), None, "file not found") from None
    except IsADirectoryError:
        raise InputError(str(path), None, "is a directory, not a TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(str(path), None, f"not valid TOML ({exc})") from None
    except UnicodeDecodeError:
        raise InputError(str(path), None, "not valid TOML (not UTF-8 text)") from None


class Table:
    """A TOML table that remembers which keys were consumed.

    ``Table(data, source, prefix)``; read values with the typed getters, then call
    :meth:`done` to reject keys nobody read.
    """

    def __init__(self, data: dict[str, Any], source: str | Path, prefix: str = "") -> None:
        if not isinstance(data, dict):
            raise InputError(str(source), prefix or None, "must be a table")
        self.data = data
        self.source = str(source)
        self.prefix = prefix
        self._used: set[str] = set()

    # -- helpers -------------------------------------------------------------------------
    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def error(self, name: str | None, problem: str) -> InputError:
        return InputError(self.source, self.key(name) if name else (self.prefix or None), problem)

    def has(self, name: str) -> bool:
        return name in self.data

    def _raw(self, name: str, default: Any) -> Any:
        self._used.add(name)
        if name in self.data:
            return self.data[name]
        if default is _REQUIRED:
            raise self.error(name, "missing required key")
        return default

    # -- typed getters -------------------------------------------------------------------
    def table(self, name: str, required: bool = False) -> Table:
        raw = self._raw(name, _REQUIRED if required else {})
        if not isinstance(raw, dict):
            raise self.error(name, f"must be a table, got {type(raw).__name__}")
        return Table(raw, self.source, self.key(name))

    def tables(self, name: str) -> list[Table]:
        raw = self._raw(name, _REQUIRED)
        if not isinstance(raw, list) or not raw or not all(isinstance(t, dict) for t in raw):
            raise self.error(name, "must be a non-empty array of tables ([[...]])")
        return [Table(t, self.source, f"{self.key(name)}[{i}]") for i, t in enumerate(raw)]

    def float(
        self,
        name: str,
        default: Any = None,
        *,
        positive: bool = False,
        nonnegative: bool = False,
        max_abs: float = MAX_ABS,
    ) -> float:
        """A finite number (an integer is accepted); ``positive``: > 0, ``nonnegative``: >= 0;
        |value| <= ``max_abs``."""
        raw = self._raw(name, _REQUIRED if default is None else default)
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            raise self.error(name, f"must be a number, got {_describe(raw)}")
        value = _to_float(raw)
        if not math.isfinite(value):
            raise self.error(name, f"must be finite, got {_short(raw)}")
        if positive and value <= 0:
            raise self.error(name, f"must be > 0, got {value}")
        if nonnegative and value < 0:
            raise self.error(name, f"must be >= 0, got {value}")
        if abs(value) > max_abs:
            raise self.error(name, f"|value| must be <= {max_abs:g}, got {value:g}")
        return value

    def optional_float(self, name: str, *, positive: bool = False, nonnegative: bool = False,
                       max_abs: float = MAX_ABS) -> float | None:
        if name not in self.data:
            self._used.add(name)
            return None
        return self.float(name, positive=positive, nonnegative=nonnegative, max_abs=max_abs)

    def int(self, name: str, default: Any = None, *, minimum: int | None = None,
            maximum: int | None = 2**63 - 1) -> int:
        raw = self._raw(name, _REQUIRED if default is None else default)
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise self.error(name, f"must be an integer, got {_describe(raw)}")
        if minimum is not None and raw < minimum:
            raise self.error(name, f"must be >= {minimum}, got {_short(raw)}")
        if maximum is not None and raw > maximum:
            raise self.error(name, f"must be <= {maximum}, got {_short(raw)}")
        return int(raw)

    def bool(self, name: str, default: Any = None) -> bool:
        raw = self._raw(name, _REQUIRED if default is None else default)
        if not isinstance(raw, bool):
            raise self.error(name, f"must be true or false, got {_describe(raw)}")
        return raw

    def str(self, name: str, default: Any = None, *, choices: tuple[str, ...] = ()) -> str:
        raw = self._raw(name, _REQUIRED if default is None else default)
        if not isinstance(raw, str):
            raise self.error(name, f"must be a string, got {_describe(raw)}")
        if choices and raw not in choices:
            raise self.error(name, f"must be one of {', '.join(choices)}; got {raw!r}")
        return raw

    def array(
        self,
        name: str,
        shape: tuple[int | None, ...],
        default: Any = None,
        *,
        allow_unknown: bool = False,
        positive: bool = False,
        nonnegative: bool = False,
        max_abs: float = MAX_ABS,
    ) -> np.ndarray:
        """A numeric array of the given shape (None = any length along that axis); finite
        entries with |entry| <= ``max_abs`` (and > 0 with ``positive``, >= 0 with
        ``nonnegative``; unknown ``"?"`` entries are not checked).

        A 1-D shape also accepts a scalar when its length is 1. With ``allow_unknown`` the
        string ``"?"`` is read as NaN (an unknown transition rate).
        """
        raw = self._raw(name, _REQUIRED if default is None else default)
        arr = as_array(raw, shape, self.error, name, allow_unknown=allow_unknown,
                       max_abs=max_abs)
        if positive and np.any(arr <= 0):
            raise self.error(name, f"entries must be > 0, got {float(np.nanmin(arr)):g}")
        if nonnegative and np.any(arr < 0):
            raise self.error(name, f"entries must be >= 0, got {float(np.nanmin(arr)):g}")
        return arr

    def done(self) -> None:
        """Reject keys that were present but never read (typos must not pass silently)."""
        unknown = sorted(set(self.data) - self._used)
        if unknown:
            raise self.error(unknown[0], "unknown key (check the spelling)")


_REQUIRED = object()


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _describe(value: Any) -> str:
    if isinstance(value, str):
        return f"string {_short(value)}"
    return f"{type(value).__name__} {_short(value)}"


def _to_float(raw: int | float) -> float:
    """float(raw); an integer too large for a float becomes inf (then rejected as non-finite)."""
    try:
        return float(raw)
    except OverflowError:
        return math.inf if raw > 0 else -math.inf


def as_array(
    raw: Any,
    shape: tuple[int | None, ...],
    error: Any,
    name: str,
    *,
    allow_unknown: bool = False,
    max_abs: float = MAX_ABS,
) -> np.ndarray:
    """Convert nested lists to a float array of ``shape``; ``error(name, msg)`` builds the error.
    Entries must be finite with |entry| <= ``max_abs`` (``"?"`` is NaN with ``allow_unknown``)."""

    def convert(item: Any, depth: int = 0) -> Any:
        if isinstance(item, list):
            if depth > len(shape):
                raise error(name, f"nested too deeply: expected {len(shape)} levels of lists")
            return [convert(v, depth + 1) for v in item]
        if allow_unknown and isinstance(item, str) and item == "?":
            return math.nan
        if isinstance(item, bool) or not isinstance(item, int | float):
            raise error(name, f"entries must be numbers, got {_describe(item)}")
        return _to_float(item)

    if not isinstance(raw, list) and len(shape) == 1 and shape[0] in (1, None):
        raw = [raw]
    try:
        arr = np.array(convert(raw), dtype=float)
    except ValueError:
        raise error(name, "ragged array (rows of different lengths)") from None
    if arr.ndim != len(shape) or any(
        want is not None and got != want for got, want in zip(arr.shape, shape, strict=False)
    ):
        want = "x".join("n" if s is None else str(s) for s in shape)
        got = "x".join(str(s) for s in arr.shape) or "scalar"
        raise error(name, f"wrong shape: expected {want}, got {got}")
    finite = np.isfinite(arr) | (np.isnan(arr) if allow_unknown else False)
    if not np.all(finite):
        raise error(name, "entries must be finite (no NaN or inf)")
    if np.any(np.abs(arr) > max_abs):
        raise error(name, f"|entries| must be <= {max_abs:g}, got {float(np.nanmax(np.abs(arr))):g}")
    return arr
