"""The figure's series a long log carries, so that ``figures`` redraws it without decoding
every tick.

``figures LOG`` draws Fig. 8 from the bounded min/max :class:`~arm_testbed.telemetry.recorder.
Envelope` of the log's ticks and the phase plane from a bounded :class:`~arm_testbed.telemetry.
recorder.Subsample` of them (memory O(1) in the horizon). Built from the blocks of the *logged*
ticks (the columns the log carries, at its log rate) by :class:`FigureSeries`, they are the same
arrays whether the run's MCAP writer builds them from the rows it writes or ``figures`` builds
them from the rows it decodes: the log is lossless, so the decoded rows are the written ones,
bit for bit (tests/test_telemetry.py). The writer stores them in the attachment
:data:`ATTACHMENT` when the run ends; ``figures`` reads them (:func:`read`) instead of decoding
the log, unless ``--decode``, and draws the same PNGs either way (tests/test_figure_store.py).

When they are used: only from a log whose summary was written (the run finished writing it),
read through its index, with the data section's CRC present and matching (so no byte of the
file differs from what the writer wrote), and with the attachment's tick count equal to the
summary's count of ``/arm/state`` messages. Anything else (a ``.part`` file, damage, a log
written before, a short log) is decoded as before.

Which logs carry it: those whose expected logged ticks reach :data:`MIN_TICKS` (32.8 s at
1 kHz). The attachment is bounded whatever the horizon: at most ≈ 8 190 envelope points and
8 192 phase-plane rows, ≈ 1.3 MB before compression (0.35 MB compressed for the 70 s main job,
1 % of its 37 MB log); below that length decoding is fast and the attachment would be a large
share of the file.

Format (little-endian, nothing executed on reading): :data:`MAGIC`, then one zstd frame of: the
header's length (8 bytes), a JSON header ``{"format": 1, "ticks": N, "arrays": [[name, dtype,
shape], ...]}``, then each array's bytes in that order, C order, dtype ``<f8`` or ``<i8``; names
``fig8/<column>`` and ``phase/<column>``. A frame that would decompress to more than
:data:`MAX_BYTES`, or does not state its size, is refused.
"""

from __future__ import annotations

import json
import struct

import numpy as np
import zstandard

from arm_testbed.telemetry.recorder import (
    ENVELOPE_BUCKETS,
    FIGURE_COLUMNS,
    Envelope,
    Subsample,
    figure_columns,
    figure_series,
)

#: The attachment's name and media type in the MCAP log.
ATTACHMENT = "figure_series.bin"
MEDIA_TYPE = "application/vnd.arm-testbed.figure-series"
MAGIC = b"arm-testbed figure series\n"
FORMAT = 1
#: Logs of at least this many logged ticks carry the attachment.
MIN_TICKS = 8 * ENVELOPE_BUCKETS
#: The columns the phase plane reads (ω, ω̂: the certified set's V(z)), where the log has them.
PHASE_COLUMNS = ("x", "mode", "omega", "omega_hat")
#: Every column :meth:`FigureSeries.update` reads (where the log has it).
COLUMNS = tuple(dict.fromkeys((*FIGURE_COLUMNS, *PHASE_COLUMNS)))
#: The columns Fig. 8's drawing needs (figure_columns), and those the phase plane needs.
FIG8_REQUIRED = ("t", "mode", "x", "f", "nn", "d0", "d0_hat", "u", "sat_u")
PHASE_REQUIRED = ("x", "mode")
_DTYPES = ("<f8", "<i8")
#: The most bytes an attachment may decompress to (its arrays are bounded: ≈ 1.3 MB).
MAX_BYTES = 64 << 20
_LEVEL = 3  # zstd level: 630 kB -> 355 kB for the main job, in ~5 ms
_STATE_TOPIC = "/arm/state"  # one message per logged tick


class FigureSeries:
    """Fig. 8's envelope and the phase plane's subsample of a log's ticks, fed block by block
    (``update``: rows k0 .. k0 + n − 1 of the logged ticks, the log's columns)."""

    def __init__(self, reference: bool) -> None:
        self.reference = reference  # a tracking run: Fig. 8 draws r and ṙ of x_ref
        self.envelope = Envelope()
        self.phase = Subsample()
        self.ticks = 0

    def update(self, k0: int, cols: dict[str, np.ndarray]) -> None:
        n = len(cols["t"])
        if n == 0:
            return
        self.envelope.update(k0, cols["t"], figure_series(cols, self.reference))
        self.phase.update(k0, {k: cols[k] for k in PHASE_COLUMNS if k in cols})
        self.ticks = k0 + n

    def fig8(self) -> dict[str, np.ndarray]:
        return figure_columns(self.envelope)

    def phase_columns(self) -> dict[str, np.ndarray]:
        return self.phase.cols


def encode(series: FigureSeries) -> bytes:
    """The attachment's bytes (see the module docstring)."""
    arrays = [(f"fig8/{k}", v) for k, v in series.fig8().items()]
    arrays += [(f"phase/{k}", v) for k, v in series.phase_columns().items()]
    parts, spec = [], []
    for name, v in arrays:
        a = np.ascontiguousarray(v)
        dtype = "<i8" if a.dtype.kind in "iub" else "<f8"
        a = a.astype(dtype, copy=False)
        spec.append([name, dtype, list(a.shape)])
        parts.append(a.tobytes())
    header = json.dumps({"format": FORMAT, "ticks": int(series.ticks), "arrays": spec}).encode()
    body = b"".join([struct.pack("<Q", len(header)), header, *parts])
    return MAGIC + zstandard.ZstdCompressor(level=_LEVEL).compress(body)


def decode(data: bytes) -> tuple[dict, dict, int] | None:
    """(Fig. 8's columns, the phase plane's columns, ticks) from the attachment's bytes; None
    where they are not a well-formed attachment of this format."""
    try:
        if not data.startswith(MAGIC):
            return None
        frame = data[len(MAGIC):]
        if not 0 <= zstandard.frame_content_size(frame) <= MAX_BYTES:  # -1: not stated
            return None
        data = zstandard.ZstdDecompressor().decompress(frame)
        pos = 0
        (size,) = struct.unpack_from("<Q", data, pos)
        pos += 8
        head = json.loads(data[pos:pos + size])
        pos += size
        if head.get("format") != FORMAT or not isinstance(head.get("ticks"), int):
            return None
        out: dict[str, dict[str, np.ndarray]] = {"fig8": {}, "phase": {}}
        for name, dtype, shape in head["arrays"]:
            group, _, col = str(name).partition("/")
            if group not in out or not col or dtype not in _DTYPES or len(shape) not in (1, 2):
                return None
            count = 1
            for d in shape:
                if not isinstance(d, int) or d < 0:
                    return None
                count *= d
            nbytes = 8 * count
            if pos + nbytes > len(data):
                return None
            out[group][col] = np.frombuffer(data, dtype=dtype, count=count,
                                            offset=pos).reshape(shape).copy()
            pos += nbytes
        if pos != len(data) or not _consistent(out["fig8"], FIG8_REQUIRED, "t") or not \
                _consistent(out["phase"], PHASE_REQUIRED, "x"):
            return None
        return out["fig8"], out["phase"], head["ticks"]
    except (ValueError, TypeError, KeyError, struct.error, UnicodeDecodeError,
            zstandard.ZstdError):
        return None


def _consistent(cols: dict[str, np.ndarray], required: tuple[str, ...], first: str) -> bool:
    """Every required column present, all of them as long as ``first``."""
    if not all(k in cols for k in required):
        return False
    n = len(cols[first])
    return all(len(v) == n for v in cols.values())


def read(log) -> tuple[dict, dict, int] | None:
    """The stored series of an open :class:`~arm_testbed.telemetry.mcap_read.LogStream`, when
    they may be used (module docstring), else None (decode the log)."""
    data = log.attachments.get(ATTACHMENT)
    if data is None or log.reader != "indexed" or log.problems or not log.data_crc_checked \
            or log.summary is None or log.statistics is None:
        return None
    got = decode(data)
    if got is None:
        return None
    ids = [cid for cid, ch in log.channels.items() if ch.topic == _STATE_TOPIC]
    counts = getattr(log.statistics, "channel_message_counts", {}) or {}
    if len(ids) != 1 or counts.get(ids[0]) != got[2]:
        return None
    return got
