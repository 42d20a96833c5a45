"""The per-tick record of an episode, held one block of ticks at a time (never per physics
step, never the whole horizon).

:class:`Recorder` is the block buffer the episode kernel writes: one preallocated row-major
array of ``capacity`` rows (one block, e.g. 1 s of simulated time), reused for every block; between
blocks the episode hands the filled rows to telemetry, the metrics stream and the figure's
:class:`Envelope`, so a run's memory does not grow with its horizon.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Columns with one value per input channel (width m; a scalar () when m = 1, the single
#: link's torque, so its layout and the MCAP schemas stay those of the scalar columns).
INPUT_COLUMNS = ("d0", "d0_hat", "f", "nn", "u", "sat_u", "d3", "u_applied_cmd", "d_load")


def column_shapes(n: int, r: int, n_basis: int, p: int, m: int = 1
                  ) -> dict[str, tuple[int, ...]]:
    """Per-row shape of every column: (), or (width,). The order is the kernel's.

    Parameters
    ----------
    n, r, n_basis, p : int
        Widths of the state x, the exosystem state ω, the network's basis θ̂ and the
        performance output z.
    m : int
        Input width: the columns of :data:`INPUT_COLUMNS` are () for m = 1, (m,) otherwise
        (the compiled kernel writes m = 1 only: docs/architecture.md, "Two links").
    """
    shapes = {
        "t": (),  # s, t_k = k T_c
        "mode": (),  # 1-based mode r(t_k)
        "x": (n,),  # sampled plant state (x1 rad, x2 rad/s on the arm), the true one
        "omega": (r,),  # exosystem state ω
        "omega_hat": (r,),  # observer estimate ω̂
        "d0": (),  # matched disturbance d0 = V ω (N·m)
        "d0_hat": (),  # its estimate V ω̂
        "f": (),  # unknown nonlinearity f(x_k)
        "nn": (),  # network output θ̂ᵀ ξ(x_k)
        "u": (),  # commanded torque u_k
        "sat_u": (),  # applied torque sat(u_k), as the actuator applied it
        "d3": (),  # sat(u) − u (of the command the actuator received)
        "theta_norm": (),  # ‖θ̂_k‖
        "theta": (n_basis,),  # θ̂_k
        "v": (r,),  # observer internal state v_k
        "z": (p,),  # performance output C1 x + C2 e_ω
        "d1": (),
        "d2": (),
        "F": (),  # uncertainty signal F(t)
        "payload_pos": (3,),  # world position of the payload centre (m)
        "link_quat": (4,),  # link orientation, quaternion w x y z
        "y": (n,),  # measured state the controller saw (sensors through plant/sensing.py)
        "sigma": (),  # 1-based mode the controller believed σ(t_k)
        "u_applied_cmd": (),  # command sent to the actuator at t_k (u delayed by the actuation)
        "d_load": (),  # load torque at the joint (N·m), unknown to the controller; 0 without one
        "x_ref": (n,),  # reference state (r rad, ṙ rad/s) of [reference]; 0 without one
    }
    if m != 1:
        shapes.update({k: (int(m),) for k in INPUT_COLUMNS})
    return shapes


INT_COLUMNS = ("mode", "sigma")
#: Columns the MCAP log does not carry (no topic): left out of its layout metadata. None now:
#: y and sigma are on /controller/inputs, u_applied_cmd is /controller/command.u_sent.
UNLOGGED_COLUMNS: tuple[str, ...] = ()


@dataclass
class Recorder:
    """One block of ``capacity`` ticks: a row-major float64 ``buffer`` (capacity, width), one
    contiguous row per tick (what the compiled kernel writes), column ``name`` at
    ``offsets[name] = (first, width)``.

    ``block_rows`` rows of the current block are filled; ``rows`` counts every tick recorded
    since the episode began; ``block_start`` is the tick index of the block's first row."""

    shapes: dict[str, tuple[int, ...]]
    capacity: int
    rows: int = 0
    block_rows: int = 0
    block_start: int = 0
    events: list[dict] = field(default_factory=list)  # mode switches, stop reasons

    def __post_init__(self) -> None:
        self.offsets: dict[str, tuple[int, int]] = {}
        off = 0
        for name, shape in self.shapes.items():
            w = int(np.prod(shape)) if shape else 1
            self.offsets[name] = (off, w)
            off += w
        self.width = off
        self.buffer = np.zeros((self.capacity, off))

    def offset_array(self) -> np.ndarray:
        """First index of each column, in ``shapes`` order (the kernel's ``co``)."""
        return np.array([o for o, _ in self.offsets.values()], dtype=np.int64)

    def column(self, name: str, rows: int | None = None) -> np.ndarray:
        """A contiguous copy of rows [0, rows) of one column, shape (rows, *shape)."""
        rows = self.block_rows if rows is None else rows
        o, w = self.offsets[name]
        a = np.ascontiguousarray(self.buffer[:rows, o:o + w]).reshape(rows, *self.shapes[name])
        return a.astype(np.int64) if name in INT_COLUMNS else a

    def view(self, names=None) -> dict[str, np.ndarray]:
        """The filled rows of the current block, column by column (copies)."""
        return {k: self.column(k) for k in (self.shapes if names is None else names)}

    @property
    def columns(self) -> dict[str, np.ndarray]:
        """Every row of the buffer, column by column (copies; the block's capacity)."""
        return {k: self.column(k, self.capacity) for k in self.shapes}


#: Buckets an :class:`Envelope` keeps at most before it halves its resolution.
ENVELOPE_BUCKETS = 4096


class Envelope:
    """A bounded, decimated copy of a few 1-D series for drawing: per bucket of ``stride``
    ticks, the minimum and the maximum (the bucket's first and last time). When the buckets
    exceed ``max_buckets`` pairs are merged (stride doubles), so memory is O(max_buckets)
    whatever the horizon; with stride 1 the series are the exact samples."""

    def __init__(self, max_buckets: int = ENVELOPE_BUCKETS) -> None:
        self.max_buckets = max_buckets
        self.stride = 1
        self.start: np.ndarray = np.zeros(0, dtype=np.int64)  # first tick of each bucket
        self.t0 = np.zeros(0)
        self.t1 = np.zeros(0)
        self.lo: dict[str, np.ndarray] = {}
        self.hi: dict[str, np.ndarray] = {}
        self.ticks = 0

    def update(self, k0: int, t: np.ndarray, series: dict[str, np.ndarray]) -> None:
        """Add rows k0 .. k0 + len(t) − 1 (tick indices) of each series."""
        n = len(t)
        if n == 0:
            return
        while (k0 + n - 1) // self.stride >= self.max_buckets:
            self._halve()
        b = (k0 + np.arange(n)) // self.stride
        cut = np.flatnonzero(np.diff(b)) + 1
        idx = np.concatenate([[0], cut])
        nb = b[idx]
        t0, t1 = t[idx], t[np.concatenate([cut - 1, [n - 1]])]
        merge = len(self.start) > 0 and self.start[-1] // self.stride == nb[0]
        for name, v in series.items():
            lo, hi = np.minimum.reduceat(v, idx), np.maximum.reduceat(v, idx)
            if name not in self.lo:
                self.lo[name], self.hi[name] = lo, hi
                continue
            if merge:
                self.lo[name][-1] = min(self.lo[name][-1], lo[0])
                self.hi[name][-1] = max(self.hi[name][-1], hi[0])
                lo, hi = lo[1:], hi[1:]
            self.lo[name] = np.concatenate([self.lo[name], lo])
            self.hi[name] = np.concatenate([self.hi[name], hi])
        if merge:
            self.t1[-1] = t1[0]
            nb, t0, t1 = nb[1:], t0[1:], t1[1:]
        self.start = np.concatenate([self.start, nb * self.stride])
        self.t0 = np.concatenate([self.t0, t0])
        self.t1 = np.concatenate([self.t1, t1])
        self.ticks = k0 + n

    def _halve(self) -> None:
        self.stride *= 2
        if len(self.start) == 0:
            return
        g = self.start // self.stride
        idx = np.concatenate([[0], np.flatnonzero(np.diff(g)) + 1])
        last = np.concatenate([idx[1:] - 1, [len(g) - 1]])
        for name in self.lo:
            self.lo[name] = np.minimum.reduceat(self.lo[name], idx)
            self.hi[name] = np.maximum.reduceat(self.hi[name], idx)
        self.start = g[idx] * self.stride
        self.t0, self.t1 = self.t0[idx], self.t1[last]

    def series(self) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """(t, {name: values}): the exact samples (stride 1), else per bucket the minimum at
        its first time then the maximum at its last time."""
        if self.stride == 1:
            return self.t0.copy(), {k: v.copy() for k, v in self.lo.items()}
        t = np.stack([self.t0, self.t1], axis=1).ravel()
        return t, {k: np.stack([self.lo[k], self.hi[k]], axis=1).ravel() for k in self.lo}


#: The columns :func:`figure_series` (and an :class:`Envelope`'s times) read from a block.
FIGURE_COLUMNS = ("t", "mode", "x", "f", "nn", "d0", "d0_hat", "u", "sat_u", "sigma", "x_ref")


def figure_series(cols: dict[str, np.ndarray], reference: bool | None = None
                  ) -> dict[str, np.ndarray]:
    """The 1-D series of Fig. 8 that an :class:`Envelope` keeps, from a block of columns
    (the episode's blocks and a log's blocks alike); ``reference``: keep r and ṙ of ``x_ref``
    too (None: when the block has that column, as a tracking run's log has)."""
    x = cols["x"]
    series = {"mode": np.asarray(cols["mode"], dtype=np.float64), "x1": x[:, 0],
              "f_err": cols["f"] - cols["nn"], "d0_err": cols["d0"] - cols["d0_hat"],
              "u": cols["u"], "sat_u": cols["sat_u"]}
    if x.shape[1] > 1:
        series["x2"] = x[:, 1]
    if "sigma" in cols:  # the mode the controller believed (drawn where it differs)
        series["sigma"] = np.asarray(cols["sigma"], dtype=np.float64)
    if ("x_ref" in cols) if reference is None else reference:
        series["r"] = cols["x_ref"][:, 0]
        if x.shape[1] > 1:
            series["r_dot"] = cols["x_ref"][:, 1]
    return series


def figure_columns(envelope: Envelope) -> dict[str, np.ndarray]:
    """Columns for :func:`arm_testbed.commands.figures.draw_run` from an envelope."""
    t, s = envelope.series()
    x = np.stack([s["x1"], s["x2"]], axis=1) if "x2" in s else s["x1"][:, None]
    zero = np.zeros_like(t)
    out = {"t": t, "mode": s["mode"], "x": x, "f": s["f_err"], "nn": zero,
           "d0": s["d0_err"], "d0_hat": zero, "u": s["u"], "sat_u": s["sat_u"]}
    if "sigma" in s:
        out["sigma"] = s["sigma"]
    if "r" in s:
        out["x_ref"] = np.stack([s["r"], s["r_dot"]], axis=1) if "r_dot" in s else s["r"][:, None]
    return out


class Subsample:
    """Every ``stride``-th row of a few columns (tick index ≡ 0 mod stride), at most
    ``max_rows`` rows: the stride doubles (every other kept row dropped) when it would exceed
    them. Unlike an :class:`Envelope` its rows are samples of the trajectory, as a phase plane
    needs; memory is O(max_rows) whatever the horizon."""

    def __init__(self, max_rows: int = 2 * ENVELOPE_BUCKETS) -> None:
        self.max_rows = max_rows
        self.stride = 1
        self.k: np.ndarray = np.zeros(0, dtype=np.int64)
        self.cols: dict[str, np.ndarray] = {}

    def update(self, k0: int, cols: dict[str, np.ndarray]) -> None:
        """Add rows k0 .. k0 + n − 1 (tick indices) of ``cols``."""
        n = len(next(iter(cols.values()))) if cols else 0
        if n == 0:
            return
        while (k0 + n - 1) // self.stride >= self.max_rows:
            self.stride *= 2
            keep = self.k % self.stride == 0
            self.k = self.k[keep]
            self.cols = {name: v[keep] for name, v in self.cols.items()}
        first = (-k0) % self.stride
        idx = np.arange(first, n, self.stride)
        self.k = np.concatenate([self.k, k0 + idx])
        for name, v in cols.items():
            part = np.asarray(v)[idx]
            self.cols[name] = part if name not in self.cols else np.concatenate([self.cols[name], part])
