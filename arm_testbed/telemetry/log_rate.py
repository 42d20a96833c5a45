"""The rate a run's logs are written at (``--log-rate full|HZ``): every control tick, or every
k-th one.

Semantics: a decimated log holds every tick channel *sampled* (not averaged, not filtered) at
the control ticks k = 0, s, 2s, … with the stride s = control rate / HZ, a positive integer; each
message is the tick's exact value, so a decimated log is the full log with rows left out, bit
for bit. Events (mode switches, the scene, /run/log lines) are never decimated. The MCAP
records the rate in its metadata record ``arm_testbed.log_rate`` (:func:`metadata`); a log
without it (written before) is a full-rate log.
"""

from __future__ import annotations

import json
import math

import numpy as np

from arm_testbed.errors import InputError

#: The metadata record that states the rate of each channel.
LOG_RATE_METADATA = "arm_testbed.log_rate"
FULL = "full"


def parse_stride(text: str | int | float | None, control_hz: float, source: str = "--log-rate",
                 ) -> int:
    """The stride (control ticks per logged tick) of a ``--log-rate`` value: ``full`` (or None)
    is 1; a rate HZ must divide the control rate ``control_hz`` (Hz) into a positive integer.
    InputError naming ``source`` otherwise."""
    if text is None:
        return 1
    s = str(text).strip().lower()
    if s == FULL:
        return 1
    try:
        hz = float(s)
    except ValueError:
        raise InputError(source, None, f"{text!r} is neither 'full' nor a rate in Hz") from None
    if not math.isfinite(hz) or hz <= 0:
        raise InputError(source, None, f"{text!r}: a rate must be a positive number of Hz")
    ratio = control_hz / hz
    stride = round(ratio)
    if stride < 1 or abs(ratio - stride) > 1e-9 * max(1.0, ratio):
        raise InputError(source, None, f"{hz:g} Hz does not divide the control rate "
                         f"{control_hz:g} Hz into whole ticks (use full or a divisor such as "
                         f"{control_hz / 10:g})")
    return int(stride)


def sampled_rows(k0: int, n: int, stride: int) -> np.ndarray:
    """Indices into rows ``k0 .. k0 + n − 1`` (global control ticks) of those logged: the ticks
    that are multiples of ``stride``."""
    first = (-k0) % stride
    return np.arange(first, n, stride, dtype=np.int64)


def sample(cols: dict[str, np.ndarray], k0: int, n: int, stride: int
           ) -> tuple[dict[str, np.ndarray], int]:
    """The logged rows of a block of ``n`` rows starting at tick ``k0``: (columns, count)."""
    if stride == 1:
        return cols, n
    idx = sampled_rows(k0, n, stride)
    return {k: np.asarray(v)[idx] for k, v in cols.items()}, len(idx)


def metadata(stride: int, control_hz: float, tick_topics, event_topics) -> dict[str, str]:
    """The ``arm_testbed.log_rate`` record: the stride, the rate (Hz) of each tick topic, the
    event topics (logged as they happen)."""
    hz = control_hz / stride
    return {
        "stride": str(stride),
        "control_hz": repr(float(control_hz)),
        "rate_hz": repr(float(hz)),
        "semantics": "sample: each logged tick's exact values, every stride-th control tick "
                     "from t = 0; events are never decimated",
        "topics_hz": json.dumps({t: hz for t in tick_topics}),
        "event_topics": json.dumps(list(event_topics)),
    }


def read(meta: dict[str, str] | None, control_dt_s: float | None) -> tuple[int, float | None]:
    """(stride, rate Hz) of a log from its metadata record (None: a log from before the
    record, read as full rate at 1 / control_dt_s)."""
    control_hz = 1.0 / control_dt_s if control_dt_s else None
    if not meta:
        return 1, control_hz
    try:
        stride = int(meta["stride"])
        hz = float(meta["rate_hz"])
    except (KeyError, ValueError):
        return 1, control_hz
    return max(stride, 1), hz


def rate_line(log) -> str:
    """Which rate a log's ticks were read at, in words (``replay``, ``figures``)."""
    hz = log.log_rate_hz
    rate = f"{hz:g} Hz" if hz else "?"
    if log.log_stride == 1:
        return f"log rate: full ({rate}, every control tick)"
    return (f"log rate: {rate}, every {log.log_stride}th control tick (sampled, events at full "
            "rate)")
