"""`--log-rate full|HZ`: zstd logs, decimated logs (every channel sampled at every k-th tick,
events kept), the rate in the metadata, `replay`/`figures` saying it, `--verify` of the logged
ticks, bad values refused, sweep / API / Gymnasium recordings, and logs from before (LZ4, no
rate record) still read as full rate."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader

from arm_testbed.cli import main
from arm_testbed.errors import InputError
from arm_testbed.telemetry import log_rate
from arm_testbed.telemetry.mcap_log import (
    LOG_TOPIC,
    MODE_TOPIC,
    SCENE_TOPIC,
    TICK_TOPICS,
)
from arm_testbed.telemetry.mcap_read import read_log
from tests.mcap_rewrite import command_one_ulp_up, rewrite

DURATION = "2"
SEED = "3"


def _run(out: Path, name: str, *extra: str) -> dict:
    rc = main(["run", "--duration", DURATION, "--seed", SEED, "--out", str(out), "--name", name,
               "--no-figure", "--json", *extra])
    assert rc == 0
    return {"mcap": out / f"{name}.mcap", "rrd": out / f"{name}.rrd"}


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """A full-rate run and the same run at --log-rate 100 (stride 10)."""
    out = tmp_path_factory.mktemp("rate")
    full = _run(out, "full", "--no-rrd")
    dec = _run(out, "dec", "--log-rate", "100")
    return {"full": full, "dec": dec}


def messages(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    """Per topic: (log time ns, payload) of every message, in order."""
    out: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
    with open(path, "rb") as fh:
        for _, ch, m in make_reader(fh).iter_messages(log_time_order=False):
            out[ch.topic].append((m.log_time, bytes(m.data)))
    return out


def metadata(path: Path) -> dict[str, dict[str, str]]:
    with open(path, "rb") as fh:
        return {m.name: dict(m.metadata) for m in make_reader(fh).iter_metadata()}


def test_chunks_are_zstd_and_the_full_log_states_its_rate(logs):
    path = logs["full"]["mcap"]
    with open(path, "rb") as fh:
        kinds = {r.compression for r in StreamReader(fh, emit_chunks=True).records
                 if isinstance(r, Chunk)}
    assert "zstd" in kinds and "lz4" not in kinds
    meta = metadata(path)[log_rate.LOG_RATE_METADATA]
    assert meta["stride"] == "1" and float(meta["rate_hz"]) == 1000.0
    assert set(json.loads(meta["topics_hz"])) >= set(TICK_TOPICS)
    log = read_log(path)
    assert log.complete, log.problems
    assert log.ticks == 2000


def test_decimated_log_is_the_full_log_sampled(logs):
    """Every 10th tick's messages, the very bytes of the full log's; events all kept."""
    full, dec = messages(logs["full"]["mcap"]), messages(logs["dec"]["mcap"])
    for topic in TICK_TOPICS:
        assert len(full[topic]) == 2000 and len(dec[topic]) == 200, topic
        assert dec[topic] == full[topic][::10], topic
    for topic in (MODE_TOPIC, SCENE_TOPIC):
        assert dec[topic] == full[topic], topic
    assert dec[LOG_TOPIC] == full[LOG_TOPIC]
    meta = metadata(logs["dec"]["mcap"])[log_rate.LOG_RATE_METADATA]
    assert meta["stride"] == "10" and float(meta["rate_hz"]) == 100.0
    hz = json.loads(meta["topics_hz"])
    assert all(hz[t] == 100.0 for t in TICK_TOPICS)
    assert set(json.loads(meta["event_topics"])) == {MODE_TOPIC, SCENE_TOPIC, LOG_TOPIC}
    a, b = read_log(logs["full"]["mcap"]), read_log(logs["dec"]["mcap"])
    assert b.complete, b.problems
    for col, v in a.columns.items():
        assert np.array_equal(b.columns[col], v[::10]), col
    assert logs["dec"]["rrd"].stat().st_size > 0


def test_replay_and_figures_say_the_rate(logs, tmp_path, capsys):
    assert main(["replay", str(logs["dec"]["mcap"]), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["log_rate_hz"] == 100.0 and out["log_stride"] == 10 and out["ticks"] == 200
    assert out["metrics_match_run"] is None  # the samples' metrics are not the run's
    assert main(["replay", str(logs["dec"]["mcap"])]) == 0
    assert "log rate: 100 Hz, every 10th control tick" in capsys.readouterr().out
    assert main(["replay", str(logs["full"]["mcap"]), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["log_rate_hz"] == 1000.0 and out["log_stride"] == 1 and out["metrics_match_run"]
    assert main(["figures", str(logs["dec"]["mcap"]), "--out", str(tmp_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["log_rate_hz"] == 100.0 and out["log_stride"] == 10


def test_verify_compares_the_logged_ticks(logs, tmp_path, capsys):
    assert main(["replay", str(logs["dec"]["mcap"]), "--verify", "--json"]) == 0
    v = json.loads(capsys.readouterr().out)["verify"]
    assert v["outcome"] == "identical" and v["compared_ticks"] == 200
    bad = tmp_path / "altered.mcap"
    rewrite(logs["dec"]["mcap"], bad, command_one_ulp_up(37))
    assert main(["replay", str(bad), "--verify", "--json"]) == 1
    diff = json.loads(capsys.readouterr().out)["verify"]["first_difference"]
    assert (diff["topic"], diff["field"], diff["tick"]) == ("/controller/command", "u", 370)


@pytest.mark.parametrize("value", ["abc", "0", "-5", "300", "2000", "nan"])
def test_bad_log_rate_is_one_line_exit_2(value, tmp_path, capsys):
    for cmd in (["run", "--duration", "0.01", "--out", str(tmp_path)],
                ["sweep", "--episodes", "2", "--duration", "0.01", "--out", str(tmp_path),
                 "--log-episodes", "1"]):
        rc = main([*cmd, "--log-rate", value])
        err = capsys.readouterr().err
        assert rc == 2, err
        assert len(err.strip().splitlines()) == 1 and "--log-rate" in err, err
    assert not list(tmp_path.glob("*.mcap"))


def test_sweep_logs_episodes_at_the_rate(tmp_path, capsys):
    rc = main(["sweep", "--episodes", "2", "--duration", "1", "--out", str(tmp_path), "--name",
               "sw", "--log-episodes", "1", "--log-rate", "50", "--json"])
    err = capsys.readouterr().err
    assert rc == 0, err
    log = read_log(tmp_path / "sw_ep0000.mcap")
    assert log.complete, log.problems
    assert log.ticks == 50 and np.allclose(np.diff(log.columns["t"]), 0.02)
    assert main(["replay", str(tmp_path / "sw_ep0000.mcap"), "--verify", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["verify"]["compared_ticks"] == 50


def test_api_log_rate(tmp_path):
    from arm_testbed import api

    res = api.simulate(duration_s=1.0, out=tmp_path, name="api", rrd=False, log_rate=200)
    log = read_log(res.mcap)
    assert log.ticks == 200 and log.complete
    assert np.array_equal(log.columns["u"], res.columns["u"][::5])  # the kept run's columns
    with pytest.raises(InputError, match="log_rate"):
        api.simulate(duration_s=0.01, out=tmp_path, name="bad", log_rate=3)


def test_gym_recording_at_a_rate(tmp_path):
    from arm_testbed.gym_env import MarkovArmEnv

    env = MarkovArmEnv(duration_s=0.3, record_dir=tmp_path, record_name="g", record_log_rate=100)
    env.reset(seed=1)
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(np.array([-1.0]))
        done = term or trunc
    env.close()
    log = read_log(tmp_path / "g_ep0000.mcap")
    assert log.complete, log.problems
    assert log.ticks == 30 and log.log_stride == 10 and np.all(log.columns["u"] == -1.0)
    with pytest.raises(InputError, match="record_log_rate"):
        MarkovArmEnv(duration_s=0.3, record_dir=tmp_path, record_log_rate=7)


def test_an_old_lz4_log_without_the_rate_reads_as_full_rate(logs, tmp_path, capsys):
    """A log as written before zstd and the rate record (LZ4 chunks, no arm_testbed.log_rate):
    read at full rate, the same columns, and it still verifies bit for bit."""
    old = tmp_path / "old.mcap"
    rewrite(logs["full"]["mcap"], old,
            alter_meta=lambda name, meta: None if name == log_rate.LOG_RATE_METADATA else meta)
    assert log_rate.LOG_RATE_METADATA not in metadata(old)
    with open(old, "rb") as fh:
        assert {r.compression for r in StreamReader(fh, emit_chunks=True).records
                if isinstance(r, Chunk)} == {"lz4"}
    a, b = read_log(logs["full"]["mcap"]), read_log(old)
    assert b.complete, b.problems
    for col, v in a.columns.items():
        assert np.array_equal(b.columns[col].view(np.uint8), v.view(np.uint8)), col
    assert main(["replay", str(old), "--verify", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["log_rate_hz"] == 1000.0 and out["log_stride"] == 1
    assert out["verify"]["outcome"] == "identical" and out["verify"]["compared_ticks"] == 2000


def test_bench_row_log_bytes_per_sim_s(tmp_path):
    """The row at the quick sizes: bytes per simulated second of both files, both rates."""
    from arm_testbed.experiments.bench.common import QUICK, Context
    from arm_testbed.experiments.bench.log_size import log_bytes_per_sim_s

    row = log_bytes_per_sim_s(Context(QUICK, True, tmp_path)).to_json()
    assert row["mcap"] > row["mcap_100hz"] > 0 and row["rrd"] > row["rrd_100hz"] > 0
    assert row["ratio"] == max(row["mcap"], row["rrd"]) / 1e3
    assert row["met"] == (row["ratio"] <= 150.0)
