"""The figure's series a long log carries (telemetry/figure_store.py): written by the run's MCAP
writer from the rows it logs, the same arrays `figures` builds by decoding the log, so that
`figures` draws the same PNGs without decoding; refused (decoded instead) wherever the log or
the attachment is not what the writer wrote; and `figures` drawing the phase plane in a forked
child that reports its failure."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from arm_testbed.cli import main
from arm_testbed.commands import figures as figures_cmd
from arm_testbed.errors import OutputError
from arm_testbed.telemetry import figure_store
from arm_testbed.telemetry.mcap_read import LogStream
from tests.phases import signal_at_phase

LONG_S = "33"  # 33 000 ticks at 1 kHz: at least figure_store.MIN_TICKS


def _figures(capsys, log, out, *extra) -> dict:
    assert main(["figures", str(log), "--out", str(out), "--json", *extra]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.fixture(scope="module")
def long_log(tmp_path_factory):
    out = tmp_path_factory.mktemp("long")
    assert main(["run", "--duration", LONG_S, "--seed", "2", "--out", str(out), "--name", "long",
                 "--no-rrd"]) == 0
    return out


def test_a_long_log_carries_the_series_and_figures_draws_the_same_pngs(long_log, tmp_path,
                                                                       capsys):
    assert int(float(LONG_S) * 1000) >= figure_store.MIN_TICKS
    log = LogStream(long_log / "long.mcap")
    assert figure_store.ATTACHMENT in log.attachments
    stored = _figures(capsys, long_log / "long.mcap", tmp_path / "stored")
    decoded = _figures(capsys, long_log / "long.mcap", tmp_path / "decoded", "--decode")
    assert (stored["series"], decoded["series"]) == ("stored", "decoded")
    assert stored["ticks"] == decoded["ticks"] == 33000 and stored["complete"]
    for name in ("long.png", "long_phase.png"):
        assert (tmp_path / "stored" / name).read_bytes() == (tmp_path / "decoded" / name).read_bytes()
    # Fig. 8 as `run` drew it from its own envelope (a full-rate log: the same rows)
    assert (tmp_path / "stored" / "long.png").read_bytes() == (long_log / "long.png").read_bytes()


def test_the_stored_arrays_are_the_decoded_ones_bit_for_bit(long_log):
    log = LogStream(long_log / "long.mcap")
    fig8, phase, ticks = figure_store.read(log)
    series = figure_store.FigureSeries(reference="x_ref" in log.shapes)
    for b in log.blocks():
        if b.ticks:
            series.update(b.k0, b.columns)
    assert ticks == series.ticks == log.ticks
    for got, want in ((fig8, series.fig8()), (phase, series.phase_columns())):
        assert set(got) == set(want)
        for k in want:
            assert got[k].shape == want[k].shape and np.array_equal(got[k], want[k]), k
            assert got[k].tobytes() == np.asarray(want[k], dtype=got[k].dtype).tobytes(), k


def test_a_short_log_carries_none(short_log, tmp_path, capsys):
    assert figure_store.ATTACHMENT not in LogStream(short_log).attachments
    assert _figures(capsys, short_log, tmp_path)["series"] == "decoded"


def test_a_decimated_log_stores_the_series_of_its_logged_ticks(tmp_path, capsys, monkeypatch):
    """At --log-rate 100 the series are those of every 10th tick, as decoding gives: the
    threshold lowered so that a 12 s run (1 200 logged ticks) carries them."""
    monkeypatch.setattr(figure_store, "MIN_TICKS", 1000)
    assert main(["run", "--duration", "12", "--seed", "4", "--out", str(tmp_path), "--name",
                 "dec", "--log-rate", "100", "--no-rrd", "--no-figure"]) == 0
    capsys.readouterr()
    stored = _figures(capsys, tmp_path / "dec.mcap", tmp_path / "s")
    decoded = _figures(capsys, tmp_path / "dec.mcap", tmp_path / "d", "--decode")
    assert (stored["series"], stored["ticks"], decoded["ticks"]) == ("stored", 1200, 1200)
    for name in ("dec.png", "dec_phase.png"):
        assert (tmp_path / "s" / name).read_bytes() == (tmp_path / "d" / name).read_bytes()


def test_a_log_that_is_not_the_writers_is_decoded(long_log):
    """The rules of figure_store.read on the real log: each broken in turn gives None."""
    def fresh():
        return LogStream(long_log / "long.mcap")

    assert figure_store.read(fresh()) is not None
    log = fresh()
    log.data_crc_checked = False  # a writer that left the data CRC out
    assert figure_store.read(log) is None
    log = fresh()
    log.summary = None  # the run did not finish writing
    assert figure_store.read(log) is None
    log = fresh()
    log.problems.append("damaged")
    assert figure_store.read(log) is None
    log = fresh()  # ticks cut out afterwards (mcap filter keeps attachments)
    state = next(c for c, ch in log.channels.items() if ch.topic == "/arm/state")
    log.statistics.channel_message_counts[state] -= 1
    assert figure_store.read(log) is None


def test_malformed_attachments_are_refused(long_log):
    data = LogStream(long_log / "long.mcap").attachments[figure_store.ATTACHMENT]
    assert figure_store.decode(data) is not None
    import zstandard

    body = zstandard.ZstdDecompressor().decompress(data[len(figure_store.MAGIC):])

    def pack(raw: bytes) -> bytes:
        return figure_store.MAGIC + zstandard.ZstdCompressor().compress(raw)

    (size,) = np.frombuffer(body[:8], dtype="<u8")
    head = json.loads(body[8:8 + int(size)])

    def with_head(h: dict) -> bytes:
        text = json.dumps(h).encode()
        return pack(np.uint64(len(text)).tobytes() + text + body[8 + int(size):])

    bad = [
        b"not the magic" + data[len(figure_store.MAGIC):],
        data[:-20],  # a cut frame
        pack(body[:-8]),  # an array short
        pack(body + b"\0" * 8),  # bytes left over
        with_head({**head, "format": 2}),
        with_head({**head, "arrays": [[n, "|O", s] for n, _, s in head["arrays"]]}),
        with_head({**head, "arrays": [a for a in head["arrays"] if a[0] != "fig8/u"]}),
        figure_store.MAGIC + zstandard.ZstdCompressor(write_content_size=False).compress(body),
    ]
    for i, b in enumerate(bad):
        assert figure_store.decode(b) is None, i


def test_the_phase_plane_child_reports_a_failed_write(tmp_path):
    """_draw_both's child: its error comes back as ours (a full disk: OutputError naming the
    file), a clean exit as None, and a child still drawing is killed and reaped when the parent
    stops, its half-written .part.png removed."""
    def forked(draw):
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:
            figures_cmd._child(r, w, draw)
        os.close(w)
        return pid, [r]

    def full_disk():
        raise OSError(28, "No space left on device")

    target = tmp_path / "x_phase.png"
    pid, r = forked(full_disk)
    err = figures_cmd._reap(pid, r, path=target)
    assert isinstance(err, OutputError) and str(target) in str(err)
    assert "No space left on device" in str(err)
    pid, r = forked(lambda: None)
    assert figures_cmd._reap(pid, r, path=target) is None
    part = tmp_path / "x_phase.png.part.png"
    pid, r = forked(lambda: (part.write_bytes(b"half"), time.sleep(60)))
    while not part.exists():
        time.sleep(0.01)
    t0 = time.monotonic()
    figures_cmd._kill(pid, r, target)
    assert time.monotonic() - t0 < 10 and not part.exists()
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)  # reaped: no zombie left


@pytest.mark.parametrize("sig, phase", [
    (signal.SIGINT, "drawing the figures"),  # matplotlib's import (no child yet)
    (signal.SIGTERM, "drawing Fig. 8 beside the phase plane's process"),  # the child drawing
    (signal.SIGINT, "drawing Fig. 8 beside the phase plane's process")])
def test_a_signal_while_drawing_stops_both_processes(long_log, tmp_path, sig, phase):
    """SIGINT/SIGTERM (to the command's process only, as `kill` sends it) while the PNGs are
    drawn: the command exits within a second with the signal's code and one line, the forked
    child is gone (killed and reaped, not left running on its own), and no half-written PNG is
    left."""
    out = tmp_path / "out"
    rc, elapsed, _, err = signal_at_phase(
        ["figures", str(long_log / "long.mcap"), "--out", str(out), "--json"], phase, sig,
        after_s=0.1)
    assert rc == 128 + sig, err
    assert elapsed < 1.0 and "Traceback" not in err and f"interrupted by signal {sig}" in err
    assert not list(out.glob("*.part.png")) if out.exists() else True
    # the child was stopped: it did not finish its PNG (≥ 0.5 s of work after the fork) after
    # the command had ended, and no process of the command is left
    assert not (out / "long_phase.png").exists()
    left = [d for d in Path("/proc").iterdir() if d.name.isdigit()
            and str(out).encode() in _cmdline(d)]
    assert not left, left


def _cmdline(proc_dir: Path) -> bytes:
    try:
        return (proc_dir / "cmdline").read_bytes()
    except OSError:  # ended meanwhile
        return b""
