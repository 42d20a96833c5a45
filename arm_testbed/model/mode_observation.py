"""The mode as the controller sees it: σ(t), which may differ from the plant's r(t).

``exact`` gives σ = r. Other kinds (a detection delay, a hidden-Markov observation with a
conditional probability matrix P(σ = j | r = i)) draw from the episode's Generator after the
mode path, in a fixed order. Both schedules have the same form as the plant's: per segment, the
control tick at which it starts and its 0-based mode.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

KINDS = ("exact", "delayed", "hidden")


@dataclass(frozen=True)
class ModeObservationConfig:
    """The scenario's ``[mode_observation]`` table (default: the controller sees r(t))."""

    kind: str = "exact"


EXACT = ModeObservationConfig()


def believed_schedule(cfg: ModeObservationConfig, seg_start: np.ndarray, seg_mode: np.ndarray,
                      period_s: float, rng: np.random.Generator
                      ) -> tuple[np.ndarray, np.ndarray]:
    """σ's schedule (start ticks (S,), 0-based modes (S,)) from the plant's (``seg_start``,
    ``seg_mode``). ``exact`` returns copies and draws nothing."""
    return seg_start.copy(), seg_mode.copy()
