"""What a bench row computes: :class:`BenchRow` (one row of the table) and :class:`BenchResult`
(all rows of one `arm-testbed bench` run, with the machine they ran on)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class BenchRow:
    """One measured row: a value (mostly a ratio against a baseline measured beside it) and the
    target it is judged against.

    Parameters
    ----------
    name
        The row's key (``episode_vs_physics``, …; the order of the table: ``flags.bench.KEYS``).
    value
        The figure compared with ``target`` (the JSON's ``ratio``), in ``unit``.
    target
        The target of ``value`` (whether it is an upper or a lower bound is in ``target_text``).
    met
        Whether the row meets its target (for quick sizes computed, but not judged).
    measured, baseline, target_text
        The table's cells, in words with units.
    unit
        What ``value`` is: ``"ratio"`` (dimensionless) unless a row says otherwise.
    note
        How to read the row (optional).
    details
        Every other figure of the row (seconds, MB, samples), JSON-ready, under the keys the
        JSON has always carried.
    """

    name: str
    value: float
    target: float
    met: bool
    measured: str
    baseline: str
    target_text: str
    unit: str = "ratio"
    note: str | None = None
    details: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The row as the JSON object of `bench --json` (``details`` flattened in)."""
        out = dict(self.details)
        out.update(ratio=self.value, target=self.target, met=bool(self.met),
                   measured=self.measured, baseline=self.baseline,
                   target_text=self.target_text, unit=self.unit)
        if self.note is not None:
            out["note"] = self.note
        return out


@dataclass(frozen=True)
class RowFailure:
    """A row that raised: the others still run, and the command exits 1."""

    name: str
    error: str

    def to_json(self) -> dict[str, Any]:
        return {"error": self.error, "met": False}


@dataclass
class BenchResult:
    """All rows of one bench run and where they ran (``machine``, ``platform``)."""

    machine: dict[str, Any]
    platform: dict[str, Any]
    quick: bool
    sizes: dict[str, Any]
    rows: dict[str, BenchRow | RowFailure] = field(default_factory=dict)
    wall_s: float = 0.0

    @property
    def failed(self) -> bool:
        return any(isinstance(r, RowFailure) for r in self.rows.values())

    def to_json(self) -> dict[str, Any]:
        """The JSON object `bench --json` prints (keys unchanged: one per row, and the
        machine's)."""
        out: dict[str, Any] = {"machine": self.machine, "quick": self.quick,
                               "sizes": self.sizes, "platform": self.platform,
                               # quick sizes: "met" is computed, but the targets are for full sizes
                               "targets_judged": not self.quick}
        out.update({k: r.to_json() for k, r in self.rows.items()})
        out["bench_wall_s"] = self.wall_s
        return out
