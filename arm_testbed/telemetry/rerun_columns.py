"""The Rerun recording's per-tick rows as Arrow columns, built with numpy copies into
preallocated buffers and one Arrow array per column (no SDK archetype per block).

A :class:`RowBatch` holds the rows of one or more ``write`` calls (each call's ticks copied into
the batch's own arrays, so a caller may reuse its block buffers; ``RerunLog`` sends every block
as a batch of its own) and turns them into one chunk per entity (:meth:`RowBatch.chunks`), for
``rr.send_columns``. The arrays are exactly those the SDK's archetypes build from the same rows
(``Scalars``, ``Transform3D``, ``Ellipsoids3D``: same descriptors, Arrow types and values;
``tests/test_rerun_columns.py`` compares them): the
component descriptors, the Arrow types and the packed mode colours are taken from the SDK once
(:func:`arrow_kinds`). Buffers are never reused after a send (Rerun may hold them zero-copy).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pyarrow as pa

#: A time-series entity: its path and the columns of its series, each (column name, index):
#: index None for a 1-D column, an int for one column of a 2-D one, ``slice(None)`` for all.
Entity = tuple[str, tuple[tuple[str, "int | slice | None"], ...]]


@dataclass(frozen=True)
class ArrowKinds:
    """What the SDK's archetypes send, taken from the SDK once: component descriptors, the
    Arrow value types of the list columns, the payload's radius (float32, m) and packed colour
    (uint32 RGBA) per mode."""

    scalars: object
    translation: tuple[object, pa.DataType]
    quaternion: tuple[object, pa.DataType]
    half_sizes: tuple[object, pa.DataType]
    centers: tuple[object, pa.DataType]
    colors: tuple[object, pa.DataType]
    radii: np.ndarray
    packed: np.ndarray


def arrow_kinds(rr, radii_m, colours) -> ArrowKinds:
    """Probe the SDK (``rr``: the rerun module) with one row per mode: ``radii_m`` the payload
    radius per mode (m), ``colours`` its RGB per mode (uint8)."""
    radii = np.asarray(radii_m, dtype=np.float64)
    k = len(radii)
    (scalars,) = rr.Scalars.columns(scalars=np.zeros(1))
    tf = {c.component_descriptor().component: c for c in rr.Transform3D.columns(
        translation=np.zeros((1, 3)), quaternion=np.array([[0.0, 0.0, 0.0, 1.0]]))}
    el = {c.component_descriptor().component: c for c in rr.Ellipsoids3D.columns(
        centers=np.zeros((k, 3)), half_sizes=np.repeat(radii[:, None], 3, axis=1),
        colors=np.asarray(colours, dtype=np.uint8))}

    def kind(col):
        return col.component_descriptor(), col.as_arrow_array().type.value_type

    colors = el["Ellipsoids3D:colors"]
    packed = colors.as_arrow_array().flatten().to_numpy(zero_copy_only=False).astype(np.uint32)
    return ArrowKinds(
        scalars=scalars.component_descriptor(),
        translation=kind(tf["Transform3D:translation"]),
        quaternion=kind(tf["Transform3D:quaternion"]),
        half_sizes=kind(el["Ellipsoids3D:half_sizes"]), centers=kind(el["Ellipsoids3D:centers"]),
        colors=kind(colors), radii=radii.astype(np.float32), packed=packed)


class _Index:
    """A timeline column for ``rr.send_columns`` (its ``TimeColumnLike`` protocol)."""

    def __init__(self, name: str, array: pa.Array) -> None:
        self._name, self._array = name, array

    def timeline_name(self) -> str:
        return self._name

    def as_arrow_array(self) -> pa.Array:
        return self._array


class _Column:
    """A component column for ``rr.send_columns`` (descriptor and list array)."""

    def __init__(self, descriptor, array: pa.Array) -> None:
        self._descriptor, self._array = descriptor, array

    def component_descriptor(self):
        return self._descriptor

    def as_arrow_array(self) -> pa.Array:
        return self._array


@lru_cache(maxsize=64)
def _offsets(n: int, k: int) -> pa.Array:
    """The list offsets of ``n`` lists of ``k`` values (the same for every block of ``n`` rows:
    made once; Arrow arrays are immutable, so sharing them between chunks is safe)."""
    return pa.array(np.arange(0, n * k + 1, k, dtype=np.int32))


def _lists(values: pa.Array, n: int, k: int) -> pa.ListArray:
    """``n`` lists of ``k`` consecutive values each."""
    return pa.ListArray.from_arrays(_offsets(n, k), values)


class RowBatch:
    """The rows of one or more ``add`` calls, for one send (one chunk per entity).

    ``entities``: the time series (:data:`Entity`); ``kinds``: :func:`arrow_kinds`;
    ``cols``: a block of the run's columns (their widths); ``capacity``: rows it can hold."""

    def __init__(self, entities: list[Entity], kinds: ArrowKinds, cols: dict,
                 capacity: int) -> None:
        self.entities = entities
        self.kinds = kinds
        self.capacity = capacity
        self.n = 0
        self._ends: list[int] = []  # the rows of the ±rho points: each add's first and last
        self._ns = np.empty(capacity, dtype=np.int64)

        def width(name, index) -> int:
            return cols[name].shape[1] if isinstance(index, slice) else 1

        self._series = [np.empty((capacity, sum(width(c, i) for c, i in spec)))
                        for _, spec in entities]
        self._quat = np.empty((capacity, 4), dtype=np.float32)
        self._centers = np.empty((capacity, 3), dtype=np.float32)
        self._half = np.empty((capacity, 3), dtype=np.float32)
        self._colors = np.empty(capacity, dtype=np.uint32)

    def add(self, cols: dict, a: int, b: int) -> None:
        """Copy ticks [a, b) of ``cols`` in (``b - a`` must fit the capacity)."""
        r0, r1 = self.n, self.n + (b - a)
        self._ns[r0:r1] = np.rint(cols["t"][a:b] * 1e9)
        for (_, spec), buf in zip(self.entities, self._series, strict=True):
            c = 0
            for name, index in spec:
                v = cols[name]
                if index is None:
                    buf[r0:r1, c] = v[a:b]
                    c += 1
                elif isinstance(index, slice):
                    buf[r0:r1, c:c + v.shape[1]] = v[a:b]
                    c += v.shape[1]
                else:
                    buf[r0:r1, c] = v[a:b, index]
                    c += 1
        q = cols["link_quat"][a:b]  # MuJoCo's w x y z -> Rerun's x y z w
        self._quat[r0:r1] = q[:, [1, 2, 3, 0]]
        self._centers[r0:r1] = cols["payload_pos"][a:b]
        m = np.clip(cols["mode"][a:b], 1, len(self.kinds.radii)) - 1
        self._half[r0:r1] = self.kinds.radii[m][:, None]
        self._colors[r0:r1] = self.kinds.packed[m]
        self._ends += [r0, r1 - 1] if r1 - r0 > 1 else [r0]
        self.n = r1

    def chunks(self, rho: float, timeline: str) -> list[tuple[str, list, list]]:
        """(entity path, time columns, component columns) for each entity."""
        n, k = self.n, self.kinds
        ns = self._ns[:n]
        times = [_Index(timeline, pa.array(ns.view("timedelta64[ns]"), pa.duration("ns")))]
        out = []
        for (path, _), buf in zip(self.entities, self._series, strict=True):
            w = buf.shape[1]
            out.append((path, times, [_Column(k.scalars, _lists(pa.array(buf[:n].reshape(-1)), n, w))]))
        ends = np.asarray(self._ends)
        rho_times = [_Index(timeline, pa.array(ns[ends].view("timedelta64[ns]"), pa.duration("ns")))]
        rho_values = pa.array(np.tile([rho, -rho], len(ends)).astype(np.float64))
        out.append(("signals/u/rho", rho_times, [_Column(k.scalars, _lists(rho_values, len(ends), 2))]))

        def fixed(kind, values: np.ndarray) -> _Column:
            desc, value_type = kind
            inner = pa.FixedSizeListArray.from_arrays(values.reshape(-1), type=value_type)
            return _Column(desc, _lists(inner, n, 1))

        out.append(("world/link", times, [fixed(k.translation, np.zeros((n, 3), dtype=np.float32)),
                                          fixed(k.quaternion, self._quat[:n])]))
        colors = _Column(k.colors[0], _lists(pa.array(self._colors[:n], type=k.colors[1]), n, 1))
        out.append(("world/payload", times, [fixed(k.half_sizes, self._half[:n]),
                                             fixed(k.centers, self._centers[:n]), colors]))
        return out
