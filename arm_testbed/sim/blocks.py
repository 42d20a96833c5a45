"""Stepping an episode one block of ticks at a time, shared by single runs (the compiled
built-in law), plug-in runs (a Python loop over the compiled stages), the Gymnasium env and the
ODE reference loop: the episode's result, the block sink (what happens to each block), the
outcome of a block (rows, stop), the stop reasons with their messages, and the switch events.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from arm_testbed.sim.metrics import COLUMNS as METRIC_COLUMNS
from arm_testbed.sim.metrics import SETTLED_FROM_S, MetricsStream
from arm_testbed.telemetry.recorder import (
    FIGURE_COLUMNS,
    Envelope,
    Recorder,
    figure_columns,
    figure_series,
)

#: Stop reasons (``EpisodeResult.stop_reason``; None: the episode ran to its horizon).
NONFINITE = "nonfinite"
DIVERGED = "diverged"
MUJOCO_WARNING = "mujoco_warning"
CONTROLLER_ERROR = "controller_error"
DISTURBANCE_ERROR = "disturbance_error"  # a disturbance plug-in raised or returned NaN
INTERRUPTED = "interrupted"
LIMIT_VIOLATION = "limit_violation"  # [limits] stop_on_violation: the joint left its limits
#: The stop details that do not depend on the state.
PLANT_NONFINITE_DETAIL = "plant state is NaN or inf"
CONTROLLER_NONFINITE_DETAIL = "controller state is NaN or inf"
SIGNAL_DETAIL = "stopped by signal"


def diverged_detail(norm: float, bound: float) -> str:
    """The detail of a ``diverged`` stop: ‖x‖ (rad, rad/s) over the divergence bound."""
    return f"||x|| = {norm:.3g} > divergence_bound = {bound:g}"


@dataclass(frozen=True)
class BlockOutcome:
    """One block of ticks: the rows it recorded and why it stopped (None: it did not).

    Attributes
    ----------
    rows : int
        Ticks recorded in the block.
    stop : (reason, t, detail) or None
        The stop reason, its time (s) and detail.
    """

    rows: int
    stop: tuple[str, float, str] | None = None


@dataclass
class EpisodeResult:
    scenario: str
    seed: int
    duration_s: float  # requested horizon
    physics_dt_s: float
    control_dt_s: float
    exogenous: object  # arm_testbed.sim.episode.Exogenous
    recorder: Recorder  # the block buffer; ``rows``: ticks recorded; ``events``
    wall_s: float
    stop_reason: str | None = None  # None: ran to the end
    stop_time_s: float | None = None
    stop_detail: str = ""
    controller_state: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)  # sim/metrics.py keys, streamed over blocks
    envelope: Envelope | None = None  # bounded copy of the figure's signals
    signal_names: tuple[str, ...] = ()  # a Python controller's signals() (columns signals/NAME)
    kept: dict[str, np.ndarray] | None = None
    disturbance: dict | None = None  # a disturbance plug-in's record (spec, SHA-256), if any
    randomized: dict | None = None  # a drawn plant's design and drawn values (model/randomize)

    @property
    def columns(self) -> dict[str, np.ndarray]:
        """Every recorded row (only with ``run_episode(..., keep_columns=True)``)."""
        if self.kept is None:
            raise RuntimeError("the episode kept only its last block: run it with "
                               "keep_columns=True for whole columns, or use on_block")
        return self.kept

    def figure_columns(self) -> dict[str, np.ndarray]:
        """Columns for :func:`arm_testbed.commands.figures.draw_run` from the envelope."""
        assert self.envelope is not None
        return figure_columns(self.envelope)


#: The columns the metrics stream and the figure's envelope read.
SINK_COLUMNS = tuple(dict.fromkeys((*METRIC_COLUMNS, *FIGURE_COLUMNS)))


class BlockSink:
    """What happens to each block: the caller's callbacks, the metrics stream, the envelope,
    the optional whole columns, a Python controller's signals."""

    def __init__(self, result: EpisodeResult, rho: float, keep: bool, on_block,
                 settled_from_s: float = SETTLED_FROM_S, task=None) -> None:
        self.result = result
        self.metrics = MetricsStream(rho, settled_from_s, task)
        self.reference = task is not None and task.ref.posed  # the figure draws x_ref
        self.envelope = Envelope()
        result.envelope = self.envelope
        self.keep: list[dict] | None = [] if keep else None
        self.on_block = on_block
        self.signal_names: list[str] = []
        self.extra: dict[str, np.ndarray] = {}

    def signals(self, j: int, values: dict, B: int) -> None:
        """Row j's values of a Python controller's ``signals()`` (block of B rows)."""
        if not self.signal_names and values:
            self.signal_names = [str(n) for n in values]
            self.extra = {n: np.full(B, np.nan) for n in self.signal_names}
        extra = self.extra
        for n in self.signal_names:
            v = values.get(n, math.nan)
            extra[n][j] = v if type(v) is float else (
                float(v) if isinstance(v, int | float | np.number) else math.nan)

    def block(self, k0: int) -> None:
        """Hand the recorder's block (``block_rows`` rows from tick k0) on."""
        rec = self.result.recorder
        # without a consumer of whole blocks, only the columns the metrics and envelope read
        cols = rec.view(None if self.on_block is not None or self.keep is not None
                        else SINK_COLUMNS)
        for n, v in self.extra.items():
            cols[f"signals/{n}"] = v[: rec.block_rows].copy()
        if rec.block_rows:
            self.metrics.update(cols)  # view() returns copies: the stream may keep them
            self.envelope.update(k0, cols["t"], figure_series(cols, self.reference))
            if self.keep is not None:
                self.keep.append(cols)  # view() returns copies
        if self.on_block is not None:
            self.on_block(self.result, cols)
        for v in self.extra.values():
            v[:] = np.nan

    def finish(self) -> None:
        """The streamed metrics into the result (and the kept columns, if asked for)."""
        self.result.metrics = self.metrics.result()
        if self.keep is not None:
            rec = self.result.recorder
            names = list(rec.shapes) + [f"signals/{n}" for n in self.signal_names]
            parts = self.keep
            empty = rec.view() if not parts else {}
            self.result.kept = {
                n: (np.concatenate([p[n] for p in parts]) if parts else empty.get(n, np.zeros(0)))
                for n in names}


def switch_events(rec: Recorder, path) -> None:
    """Append the mode path's switches (``mode_switch`` events, modes 1-based) to the
    recorder's events."""
    for k_switch, t_switch in enumerate(path.times[1:], start=1):
        rec.events.append({"t": float(t_switch), "kind": "mode_switch",
                           "from": int(path.modes[k_switch - 1]) + 1,
                           "to": int(path.modes[k_switch]) + 1})


def record_stop(result: EpisodeResult, reason: str, t: float, detail: str) -> None:
    """Stop the episode: its reason (a stop reason of this module), time (s) and detail, and
    a ``stop`` event."""
    result.stop_reason = reason
    result.stop_time_s = float(t)
    result.stop_detail = detail
    result.recorder.events.append({"t": float(t), "kind": "stop", "reason": reason,
                                   "detail": detail})
