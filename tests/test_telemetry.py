"""Telemetry: the MCAP log (mcap's own reader, every channel back bit for bit, schemas Rerun and
Foxglove understand) and the Rerun recording (`rerun rrd verify`, one row per control tick),
from real episodes on the MuJoCo arm; `run`'s output flags and `view`."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from conftest import env_tool
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from arm_testbed.cli import main
from arm_testbed.commands import runner
from arm_testbed.sim.episode import run_episode
from arm_testbed.telemetry import mcap_log
from arm_testbed.telemetry.mcap_read import read_log
from arm_testbed.telemetry.outputs import RunOutputs, Telemetry
from arm_testbed.telemetry.rerun_log import rerun_binary

CONTROLLER = "controllers/example2_thm4.toml"
DURATION = 2.5  # three chunks: 1000 + 1000 + 500 ticks
RERUN = rerun_binary()  # what `view` runs


def rerun_cli(*args: str) -> subprocess.CompletedProcess:
    """The environment's own Rerun CLI (next to the interpreter, not found through PATH)."""
    return subprocess.run([str(env_tool("rerun")), *args], capture_output=True, text=True, timeout=120)


def bits_equal(a: np.ndarray, b: np.ndarray) -> bool:
    if a.shape != b.shape or a.dtype != b.dtype:
        return False
    if a.dtype == np.float64:
        return bool(np.array_equal(a.view(np.uint64), b.view(np.uint64)))
    return bool(np.array_equal(a, b))


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """One real episode with both outputs, and the in-memory result it came from."""
    out = tmp_path_factory.mktemp("logs")
    sc, params = runner.load_setup("example2", Path(CONTROLLER))
    outputs = RunOutputs(out, "run", force=False)
    outputs.check()
    tel = Telemetry(outputs, sc=sc, params=params, seed=3, duration_s=DURATION,
                    run_info={"scenario": sc.name})
    result = run_episode(sc, params, seed=3, duration_s=DURATION, on_block=tel.on_block,
                         keep_columns=True)
    paths = tel.close(result, {"status": "ok"})
    return {"result": result, "mcap": Path(paths["mcap"]), "rrd": Path(paths["rrd"]), "dir": out,
            "sc": sc, "params": params}


# -- MCAP ----------------------------------------------------------------------------------------
def test_mcap_library_reads_summary_and_index(logged):
    n = logged["result"].recorder.rows
    with open(logged["mcap"], "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        topics = {c.topic for c in summary.channels.values()}
        assert set(mcap_log.TICK_TOPICS) <= topics
        assert {"/arm/mode", "/arm/scene", "/run/log"} <= topics
        # one chunk per second of simulated time (the flush), compressed, indexed per channel
        assert len(summary.chunk_indexes) == int(np.ceil(DURATION))
        for ci in summary.chunk_indexes:
            assert ci.compression in ("lz4", "zstd")
            assert ci.message_end_time - ci.message_start_time < 1_000_000_000
            assert ci.message_index_offsets
        counts = Counter(ch.topic for _, ch, _ in reader.iter_messages())
        assert sum(counts.values()) == summary.statistics.message_count
        for topic in mcap_log.TICK_TOPICS:
            assert counts[topic] == n
        # log times are nanoseconds of simulated time
        times = [m.log_time for _, ch, m in reader.iter_messages(topics=["/arm/state"])]
        assert times == [int(round(k * 1e6)) for k in range(n)]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert {"arm_testbed.run", "arm_testbed.summary"} <= set(meta)
        record = json.loads(meta["arm_testbed.run"]["record"])
        assert record["seed"] == 3 and record["duration_s"] == DURATION
        assert record["transition_rates"] == logged["result"].exogenous.generator.tolist()
        names = {a.name for a in reader.iter_attachments()}
        assert {"scenario.toml", "controller.toml", "mode_table.toml", "model.xml",
                "run_record.json"} <= names


def test_every_channel_reads_back_bit_identical(logged):
    result = logged["result"]
    data = read_log(logged["mcap"])
    assert data.complete, data.problems
    assert data.ticks == result.recorder.rows
    from arm_testbed.telemetry.recorder import UNLOGGED_COLUMNS

    for name, column in result.columns.items():
        if name in UNLOGGED_COLUMNS:  # the kernel's y, sigma, u_applied_cmd: no topic yet
            continue
        assert name in data.columns, name
        assert bits_equal(data.columns[name], column), name
    switches = [e for e in result.recorder.events if e["kind"] == "mode_switch"
                and e["t"] <= data.ticks * result.control_dt_s]
    assert data.events == switches
    ns = np.rint(result.columns["t"] * 1e9).astype(np.uint64)
    for topic in mcap_log.TICK_TOPICS:
        assert np.array_equal(data.log_times[topic], ns), topic
    assert data.scenes == 1 + len(switches)
    assert data.logs[0][2].startswith("arm-testbed run")
    assert any(text.startswith("mode ") for _, _, text in data.logs)


def test_schemas_decode_with_the_file_alone(logged):
    """Every channel carries a protobuf FileDescriptorSet a general tool decodes; the pose is a
    Foxglove FrameTransform with every field set (Rerun needs the translation)."""
    factory = DecoderFactory()
    with open(logged["mcap"], "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        names = {summary.channels[cid].topic: summary.schemas[summary.channels[cid].schema_id].name
                 for cid in summary.channels}
        assert names["/arm/pose"] == "foxglove.FrameTransform"
        assert names["/run/log"] == "foxglove.Log"
        assert names["/arm/scene"] == "foxglove.SceneUpdate"
        assert names["/arm/state"] == "arm_testbed.ArmState"
        seen = set()
        for schema, channel, message in reader.iter_messages():
            if channel.topic in seen:
                continue
            seen.add(channel.topic)
            assert channel.message_encoding == "protobuf" and schema.encoding == "protobuf"
            msg = factory.decoder_for(channel.message_encoding, schema)(message.data)
            if channel.topic == "/arm/pose":
                for f in ("timestamp", "translation", "rotation"):
                    assert msg.HasField(f)
                assert (msg.parent_frame_id, msg.child_frame_id) == ("world", "payload")
                assert msg.timestamp.ToNanoseconds() == message.log_time
        assert seen == {c.topic for c in summary.channels.values()}


def test_bulk_chunks_equal_mcap_add_message(logged, tmp_path):
    """The vectorised chunk writer produces the very bytes mcap's Writer.add_message would."""
    result = logged["result"]
    cols = result.columns
    record = {"format": "test", "torque_limit": 2.0, "seed": 3, "scenario_toml": "x = 1\n"}
    files = []
    for bulk in (True, False):
        path = tmp_path / f"bulk{int(bulk)}.mcap"
        log = mcap_log.McapLog(path, record=record, run_info={}, shapes=result.recorder.shapes,
                               geometry={"link_length_m": 0.2, "payload_radius_m": [0.05, 0.04]},
                               bulk=bulk, create_time_ns=0)
        assert log._bulk is bulk
        log.write(cols, 0, 700, [log.mode_message(0.0, 0, 1), log.log_message(0.0, "start")])
        log.write(cols, 700, 1700, [log.mode_message(0.9005, 1, 2), log.scene_message(0.9005, 2)])
        log.write(cols, 1700, result.recorder.rows, [log.log_message(2.4999, "end")])
        log.close({"status": "ok"})
        files.append(path.read_bytes())
    assert files[0] == files[1]


def test_check_complete_streams_the_crcs_and_finds_the_summary(logged, tmp_path):
    """The O(1)-memory check the 24 h bench uses: a whole log passes; one cut short, one with a
    flipped byte in a chunk, and one closed without the run's summary (aborted) do not."""
    from arm_testbed.telemetry.mcap_read import check_complete

    data = logged["mcap"].read_bytes()
    assert check_complete(logged["mcap"])
    (tmp_path / "cut.mcap").write_bytes(data[:-100])
    flipped = bytearray(data)
    flipped[len(data) // 2] ^= 0xFF
    (tmp_path / "flip.mcap").write_bytes(bytes(flipped))
    r = logged["result"]
    log = mcap_log.McapLog(tmp_path / "aborted.mcap", record={}, run_info={},
                           shapes=r.recorder.shapes, geometry={})
    log.write(r.columns, 0, 500)
    log.close()  # no summary: an aborted run
    for name in ("cut", "flip", "aborted"):
        assert not check_complete(tmp_path / f"{name}.mcap"), name


def test_logged_messages_equal_the_stored_reference(tmp_path):
    """Message by message, the bytes `run` logs equal those of the stored reference runs (the
    built-in law with mode switches; a plug-in with signals()), whatever encodes them."""
    from tests import mcap_reference as ref

    want = json.loads(ref.REFERENCE.read_text())
    for case in ref.CASES:
        got = ref.describe(ref.run_case(case, tmp_path))
        assert got == want[case[0]], case[0]


def _read_both_ways(path: Path, monkeypatch):
    """The log read with the compiled decoder and with protobuf alone (the fallback path)."""
    from arm_testbed.telemetry import mcap_assemble

    fast = read_log(path)
    with monkeypatch.context() as m:
        m.setattr(mcap_assemble.Assembler, "_tick_decoder", lambda self: None)
        slow = read_log(path)
    return fast, slow


def _same_read(fast, slow) -> None:
    assert list(fast.columns) == list(slow.columns)
    for k in fast.columns:
        assert bits_equal(fast.columns[k], slow.columns[k]), k
    for t in slow.log_times:
        assert bits_equal(fast.log_times[t], slow.log_times[t]), t
    for f in ("events", "logs", "messages", "topic_counts", "time_span_ns", "complete",
              "problems", "scenes"):
        assert getattr(fast, f) == getattr(slow, f), f


def test_compiled_decoder_reads_the_reference_logs_as_protobuf_does(tmp_path, monkeypatch):
    """The reference runs' logs (the built-in law with switches; a plug-in with signals()):
    every chunk's tick messages read by the compiled decoder, columns, log times, events and
    counts bit for bit those of the per-message protobuf path."""
    from arm_testbed.telemetry.mcap_read import LogStream
    from tests import mcap_reference as ref

    for case in ref.CASES:
        path = ref.run_case(case, tmp_path)
        fast, slow = _read_both_ways(path, monkeypatch)
        assert fast.complete and fast.ticks > 0
        _same_read(fast, slow)
        if case[0].startswith("plugin"):
            assert any(k.startswith("signals/") for k in fast.columns)
        stream = LogStream(path)
        n = sum(1 for _ in stream.blocks())
        assert stream.compiled_chunks == len(stream._chunk_offsets) == n


def test_compiled_decoder_reads_a_load_torque_log_as_protobuf_does(tmp_path, monkeypatch):
    """A run that poses a load logs the optional /disturbance/load topic: the compiled decoder
    reads it (every chunk), with the same columns as protobuf; d_load is the logged torque."""
    from arm_testbed.cli import main as cli

    assert cli(["run", "--scenario", "scenarios/example2_uncertain.toml", "--duration", "1.5",
                "--out", str(tmp_path), "--name", "load", "--no-rrd", "--no-figure"]) == 0
    path = tmp_path / "load.mcap"
    fast, slow = _read_both_ways(path, monkeypatch)
    _same_read(fast, slow)
    assert np.abs(fast.columns["d_load"]).max() > 0
    from arm_testbed.telemetry.mcap_read import LogStream

    stream = LogStream(path)
    n = sum(1 for _ in stream.blocks())
    assert stream.compiled_chunks == len(stream._chunk_offsets) == n


def test_a_layout_the_compiled_decoder_does_not_know_reads_through_protobuf(logged, tmp_path,
                                                                            monkeypatch):
    """A log whose messages protobuf itself serialised (zero fields left out, as an encoder
    other than the compiled one may write them) reads the same columns as the original."""
    from mcap.writer import Writer

    from arm_testbed.telemetry.mcap_read import LogStream

    src, dst = logged["mcap"], tmp_path / "protobuf.mcap"
    with open(src, "rb") as fh, open(dst, "wb") as out:
        r = make_reader(fh, decoder_factories=[DecoderFactory()])
        summ = r.get_summary()
        w = Writer(out)
        w.start()
        for sid, sch in sorted(summ.schemas.items()):
            assert w.register_schema(sch.name, sch.encoding, sch.data) == sid
        for cid, ch in sorted(summ.channels.items()):
            assert w.register_channel(ch.topic, ch.message_encoding, ch.schema_id) == cid
        for m in r.iter_metadata():
            w.add_metadata(m.name, m.metadata)
        for _, ch, msg, dec in r.iter_decoded_messages(log_time_order=False):
            w.add_message(ch.id, msg.log_time, dec.SerializeToString(), msg.publish_time,
                          msg.sequence)
        w.finish()
    stream = LogStream(dst)
    list(stream.blocks())
    assert stream.compiled_chunks == 0
    got, want = read_log(dst), read_log(src)
    for k in want.columns:
        assert bits_equal(got.columns[k], want.columns[k]), k
    _same_read(*_read_both_ways(dst, monkeypatch))


def test_writer_threads_do_not_change_the_bytes(tmp_path, monkeypatch):
    """The writers on threads of their own (the default) and in the episode's thread write the
    same MCAP data: every chunk (compressed bytes) and message index, byte for byte (the summary
    metadata differs: it holds the run's wall time)."""
    from mcap.records import Chunk, MessageIndex
    from mcap.stream_reader import StreamReader

    logs = {}
    for overlap in (True, False):
        monkeypatch.setenv("ARM_TESTBED_WRITER_THREADS", str(int(overlap)))
        assert main(["run", "--duration", "3.5", "--seed", "4", "--out", str(tmp_path), "--name",
                     f"o{int(overlap)}", "--no-figure", "--no-rrd", "--json"]) == 0
        with open(tmp_path / f"o{int(overlap)}.mcap", "rb") as fh:
            logs[overlap] = [r for r in StreamReader(fh, skip_magic=False, emit_chunks=True).records
                             if isinstance(r, Chunk | MessageIndex)]
    assert sum(isinstance(r, Chunk) for r in logs[True]) == 4  # 3 whole blocks and the rest
    assert logs[True] == logs[False]

@pytest.mark.parametrize("compression", ["lz4", "zstd"])
def test_small_chunk_that_lz4_cannot_shrink_is_written_uncompressed(logged, tmp_path, compression):
    """A block of ticks is compressed (zstd, or LZ4 as logs were before); an events-only chunk
    (the closing log line) that LZ4 would not shrink is stored uncompressed (pymcap-cli doctor:
    CHUNK_COMPRESSION_INEFFICIENT), zstd's smaller frame does shrink it, and every message reads
    back either way."""
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    result = logged["result"]
    path = tmp_path / "chunks.mcap"
    log = mcap_log.McapLog(path, record={"format": "test"}, run_info={},
                           shapes=result.recorder.shapes,
                           geometry={"link_length_m": 0.2, "payload_radius_m": [0.05]},
                           create_time_ns=0, compression=compression)
    log.write(result.columns, 0, 1000, [log.scene_message(0.0, 1)])
    log.write(result.columns, 1000, 1000, [log.log_message(1.0, "end")])
    log.close({"status": "ok"})
    with open(path, "rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    small = "" if compression == "lz4" else "zstd"
    assert [c.compression for c in chunks] == [compression, small]
    assert len(chunks[0].data) < chunks[0].uncompressed_size
    if compression == "lz4":
        assert len(chunks[1].data) == chunks[1].uncompressed_size
    else:
        assert len(chunks[1].data) < chunks[1].uncompressed_size
    with open(path, "rb") as f:
        topics = Counter(ch.topic for _, ch, _ in make_reader(f).iter_messages())
    assert topics[mcap_log.LOG_TOPIC] == 1 and topics[mcap_log.SCENE_TOPIC] == 1
    assert topics["/arm/state"] == 1000


def test_rerun_imports_the_mcap(logged, tmp_path):
    out = tmp_path / "from_mcap.rrd"
    conv = rerun_cli("mcap", "convert", str(logged["mcap"]), "-o", str(out))
    assert conv.returncode == 0, conv.stderr
    ver = rerun_cli("rrd", "verify", str(out))
    assert ver.returncode == 0, ver.stderr
    printed = rerun_cli("rrd", "print", str(out)).stdout
    assert re.search(r"- /arm/pose - data columns: \[.*Transform3D:translation", printed)
    assert re.search(r"- /run/log - data columns: \[TextLog", printed)
    assert "arm_testbed.ArmState:message" in printed


# -- Rerun ---------------------------------------------------------------------------------------
def rrd_rows(path: Path) -> dict[str, int]:
    """Per-tick rows per entity, from `rerun rrd print` (static rows and blueprint left out)."""
    printed = rerun_cli("rrd", "print", str(path))
    assert printed.returncode == 0, printed.stderr
    rows: Counter = Counter()
    per_tick = ("Scalars:scalars", "Transform3D:quaternion", "Ellipsoids3D:centers", "TextLog:text")
    for m in re.finditer(r"with (\d+) rows \([^)]*\) - (\S+) - data columns: \[([^\]]*)\]",
                         printed.stdout):
        if any(c in m.group(3) for c in per_tick):
            rows[m.group(2)] += int(m.group(1))
    return dict(rows)


SIGNAL_ENTITIES = ("/signals/x/x1", "/signals/x/x2", "/signals/mode", "/signals/d0", "/signals/f",
                   "/signals/u/u", "/signals/theta_norm", "/signals/theta", "/signals/d3",
                   "/signals/disturbance", "/world/link", "/world/payload")


def check_rrd(path: Path, ticks: int) -> None:
    ver = rerun_cli("rrd", "verify", str(path))
    assert ver.returncode == 0, ver.stderr
    rows = rrd_rows(path)
    for entity in SIGNAL_ENTITIES:
        assert rows.get(entity, 0) == ticks, entity  # one row per control tick
    assert rows["/signals/u/rho"] >= 2
    assert rows["/events"] >= 1
    stats = rerun_cli("rrd", "stats", str(path))
    assert stats.returncode == 0
    for entity in ("/world/link", "/world/payload", "/signals/u/rho", "/viewport"):
        assert entity in stats.stdout, entity


def test_rrd_verifies_with_one_row_per_tick(logged):
    check_rrd(logged["rrd"], logged["result"].recorder.rows)


# -- the run command -----------------------------------------------------------------------------
def run_cli(capsys, *args: str) -> tuple[int, str, str]:
    rc = main(["run", "--controller", CONTROLLER, "--duration", "0.3", *args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_run_writes_both_files_and_reports_them(tmp_path, capsys):
    rc, out, _ = run_cli(capsys, "--out", str(tmp_path), "--name", "a", "--json")
    assert rc == 0
    s = json.loads(out)
    assert s["mcap"] == str(tmp_path / "a.mcap") and s["rrd"] == str(tmp_path / "a.rrd")
    assert s["png"] == str(tmp_path / "a.png")
    assert s["figure_s"] > 0  # the time the PNG took after the episode
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.mcap", "a.png", "a.rrd"]  # no .part
    for key in ("x_rms", "status", "wall_s", "seed", "kind"):
        assert key in s
    rc, out, _ = run_cli(capsys, "--out", str(tmp_path), "--name", "b", "--json", "--no-rrd")
    s = json.loads(out)
    assert rc == 0 and s["rrd"] is None and Path(s["mcap"]).exists()
    rc, out, _ = run_cli(capsys, "--out", str(tmp_path), "--name", "c", "--json", "--no-mcap", "--no-rrd",
                         "--no-figure")
    s = json.loads(out)
    assert rc == 0 and s["mcap"] is None and s["rrd"] is None and s["png"] is None
    assert s["figure_s"] is None
    assert not list(tmp_path.glob("c.*"))


def test_existing_log_needs_force(tmp_path, capsys):
    assert run_cli(capsys, "--out", str(tmp_path), "--name", "a", "--no-rrd")[0] == 0
    before = (tmp_path / "a.mcap").read_bytes()
    rc, out, err = run_cli(capsys, "--out", str(tmp_path), "--name", "a", "--seed", "7")
    assert rc == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and "--force" in err and "a.mcap" in err
    assert (tmp_path / "a.mcap").read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.mcap", "a.png"]  # nothing written
    rc, _, _ = run_cli(capsys, "--out", str(tmp_path), "--name", "a", "--seed", "7", "--force")
    assert rc == 0 and (tmp_path / "a.mcap").read_bytes() != before
    assert read_log(tmp_path / "a.mcap").record["seed"] == 7


def test_spawn_without_a_display_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    rc, out, err = run_cli(capsys, "--out", str(tmp_path), "--name", "s", "--spawn")
    assert rc == 2 and "display" in err and len(err.strip().splitlines()) == 1
    assert not list(tmp_path.iterdir())


# -- view ----------------------------------------------------------------------------------------
def test_view_builds_the_viewer_command(logged, capsys):
    rc = main(["view", str(logged["rrd"]), "--dry-run"])
    out = capsys.readouterr().out.strip()
    assert rc == 0
    import shlex

    cmd = shlex.split(out)
    assert cmd[-1] == str(logged["rrd"])
    assert cmd[:-1] == RERUN
    assert Path(cmd[0]).is_relative_to(sys.prefix)  # the environment's own viewer, not one on PATH
    exe = Path(cmd[0])
    assert exe.exists() and os.access(exe, os.X_OK)
    assert subprocess.run([*cmd[:-1], "--version"], capture_output=True, timeout=60).returncode == 0


def test_view_rejects_missing_and_foreign_files(tmp_path, capsys):
    assert main(["view", str(tmp_path / "none.rrd"), "--dry-run"]) == 2
    (tmp_path / "notes.txt").write_text("hi")
    assert main(["view", str(tmp_path / "notes.txt"), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert "file not found" in err and "not a recording" in err
