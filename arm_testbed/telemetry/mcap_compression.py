"""The MCAP log's chunk compression: which codec new logs use, zstd's level (``mcap.writer``
has no level option: :func:`zstd_at_level` gives it one, for the whole process), and the small
chunk written uncompressed when the codec does not shrink it. Readers take LZ4, zstd and none
(arm_testbed/telemetry/mcap_read.py)."""

from __future__ import annotations

from contextlib import contextmanager

import lz4.frame
import mcap.writer
import zstandard
from mcap.writer import CompressionType, Writer

#: Chunk compression of new logs ("zstd", "lz4" or "none").
COMPRESSION = "zstd"
#: zstd level of the chunks. Measured on a 10 s default run (7.5 MB of records, 11 chunks, 2 shared
#: cores): LZ4 0.643 of the records at 5.8 ms a chunk; zstd 1: 0.555 at 12.7 ms; 3 (the library's
#: default): 0.551 at 29.9 ms; 9: 0.548 at 64 ms; 19: 0.508 at 1.3 s. Level 1 has nearly all of the
#: gain at under half the time of 3.
ZSTD_LEVEL = 1
COMPRESSION_TYPES = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                      "none": CompressionType.NONE}


#: Chunks smaller than this (bytes of records) are tried with the compressor first and written
#: uncompressed when it does not shrink them (a short last block or an events-only chunk: pymcap-cli doctor's
#: CHUNK_COMPRESSION_INEFFICIENT); a block of ticks always shrinks, and is not tried twice.
SMALL_CHUNK_BYTES = 1 << 16


@contextmanager
def uncompressed_if_no_gain(w: Writer, records: bytes):
    """While the writer finishes the chunk holding ``records``: no compression if it would not
    make it smaller. The choice depends on the bytes alone (the log stays deterministic); where
    the writer lacks the private attribute, chunks are compressed as before."""
    attr = "_Writer__compression"
    current = getattr(w, attr, None)
    squeeze = {CompressionType.LZ4: lz4.frame.compress,
               CompressionType.ZSTD: mcap.writer.zstandard.compress}.get(current)
    if squeeze is None or len(records) >= SMALL_CHUNK_BYTES or len(squeeze(records)) < len(records):
        yield
        return
    setattr(w, attr, CompressionType.NONE)
    try:
        yield
    finally:
        setattr(w, attr, current)


class _LeveledZstd:
    """``zstandard`` as ``mcap.writer`` sees it, but compressing at :data:`ZSTD_LEVEL` (the
    library calls ``zstandard.compress(data)``, its default level 3, and has no level option)."""

    def __init__(self, module) -> None:
        self._module = module

    def compress(self, data: bytes) -> bytes:
        return self._module.compress(data, ZSTD_LEVEL)

    def __getattr__(self, name: str):
        return getattr(self._module, name)


def zstd_at_level() -> None:
    """Make ``mcap.writer`` compress zstd chunks at :data:`ZSTD_LEVEL` (once, for the process:
    every writer gets the same level, so bytes never depend on which wrote first). Where the
    library has no ``zstandard`` global, its own level is used (still zstd, still readable)."""
    mod = getattr(mcap.writer, "zstandard", None)
    if mod is zstandard:
        mcap.writer.zstandard = _LeveledZstd(zstandard)
