"""Reliability: numerical faults stop the episode with a valid log, signals close files cleanly,
SIGKILL leaves a readable prefix, damaged logs never crash replay, and the same seed gives a
bit-identical MCAP data section alone, inside a sweep, and with another number of workers."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from arm_testbed import paths
from arm_testbed.cli import main
from arm_testbed.sim.montecarlo import episode_seeds
from arm_testbed.telemetry.mcap_read import read_log
from tests.conftest import ROOT, controller_file

I3 = [[[1.0, 0.0], [0.0, 1.0]]] * 3
ZERO_L = [[0.0, 0.0], [0.0, 0.0]]


def scenario_copy(tmp_path: Path, **replace: str) -> Path:
    text = (ROOT / "scenarios/example2.toml").read_text()
    text = text.replace('"models/', f'"{ROOT}/models/').replace('"controllers/', f'"{ROOT}/controllers/')
    for old, new in replace.items():
        assert old in text
        text = text.replace(old, new)
    p = tmp_path / "scn.toml"
    p.write_text(text)
    return p


def data_section(path: Path) -> list[tuple[str, int, int, bytes]]:
    """Every message of an MCAP file: (topic, log time, publish time, bytes), in file order."""
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        return [(ch.topic, m.log_time, m.publish_time, bytes(m.data))
                for _, ch, m in reader.iter_messages(log_time_order=False)]


def test_divergence_stops_with_exit_3_and_a_valid_log(tmp_path, capsys):
    ctrl = controller_file(tmp_path / "unstable.toml", K=[[5.0, 2.0]] * 3, L=ZERO_L, X1=I3,
                           kind="state_feedback")
    scn = scenario_copy(tmp_path, **{"divergence_bound = 100.0": "divergence_bound = 2.0"})
    rc = main(["run", "--scenario", str(scn), "--controller", str(ctrl), "--allow-unverified",
               "--duration", "20", "--out", str(tmp_path), "--name", "div", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 3 and out["status"] == "diverged" and 0 < out["stop_time_s"] < 20
    log = read_log(tmp_path / "div.mcap")
    assert log.complete and log.stop["reason"] == "diverged"
    assert abs(log.stop["t"] - out["stop_time_s"]) < 1e-9
    assert log.ticks == round(out["stop_time_s"] / 0.001)  # every tick up to the stop
    assert np.linalg.norm(log.columns["x"][-1]) <= 2.0 < np.linalg.norm(log.columns["x"][-1]) + 1


def test_mujoco_warning_stops_the_episode(tmp_path, capsys):
    """A command MuJoCo rejects (huge ctrl) is not silently zeroed: the episode stops, exit 3."""
    ctrl = controller_file(tmp_path / "explode.toml", K=[[1e8, 1e8]] * 3, L=ZERO_L, X1=I3,
                           kind="state_feedback")
    scn = scenario_copy(tmp_path, **{"divergence_bound = 100.0": "divergence_bound = 1.0e300",
                                     'backend = "mujoco"': 'backend = "mujoco"\ntorque_limit = 1.0e12'})
    rc = main(["run", "--scenario", str(scn), "--controller", str(ctrl), "--allow-unverified",
               "--duration", "5", "--out", str(tmp_path), "--name", "warn", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 3 and out["status"] == "mujoco_warning", out
    log = read_log(tmp_path / "warn.mcap")
    assert log.complete and "CTRL" in log.stop["detail"]


def test_sweep_counts_failures_and_continues(tmp_path, capsys):
    ctrl = controller_file(tmp_path / "unstable.toml", K=[[5.0, 2.0]] * 3, L=ZERO_L, X1=I3,
                           kind="state_feedback")
    scn = scenario_copy(tmp_path, **{"divergence_bound = 100.0": "divergence_bound = 1.5"})
    rc = main(["sweep", "--scenario", str(scn), "--controller", str(ctrl), "--allow-unverified",
               "--episodes", "5", "--duration", "8", "--out", str(tmp_path), "--json",
               "--workers", "1"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["episodes"] == 5 and out["failures"] == 5
    assert {f["reason"] for f in out["failure_list"]} == {"diverged"}


def _start_run(tmp_path: Path, name: str, duration: str = "60") -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "arm_testbed.cli", "run", "--duration", duration, "--out",
         str(tmp_path), "--name", name, "--json"],
        cwd=paths.ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_chunks(proc: subprocess.Popen, part: Path, size: int = 900_000) -> None:
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if part.exists() and part.stat().st_size > size:
            return
        time.sleep(0.02)
    raise AssertionError("the run ended or stalled before the signal could be sent")


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_closes_files_cleanly(tmp_path, sig, code):
    proc = _start_run(tmp_path, "s")
    try:
        _wait_for_chunks(proc, tmp_path / "s.mcap.part")
        sent_at = time.monotonic()
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, err
    assert time.monotonic() - sent_at < 60
    summary = json.loads(out)
    assert summary["status"] == "interrupted"
    assert "interrupted by signal" in err and "s.mcap" in err
    mcap, rrd = tmp_path / "s.mcap", tmp_path / "s.rrd"
    assert mcap.exists() and rrd.exists() and not list(tmp_path.glob("*.part"))
    with open(mcap, "rb") as fh:  # the mcap library's own reader: summary and index present
        reader = make_reader(fh)
        stats = reader.get_summary().statistics
        assert stats.message_count > 0
    log = read_log(mcap)
    assert log.complete and log.summary is not None and log.stop["reason"] == "interrupted"
    # everything up to the signal minus at most 1 s of simulated time is there
    t_stop = summary["stop_time_s"]
    assert log.columns["t"][-1] >= t_stop - 1.0 - 1e-9 and log.ticks >= 1000
    rc = subprocess.run([str(Path(sys.executable).with_name("rerun")), "rrd", "verify", str(rrd)],
                        capture_output=True, text=True, timeout=120).returncode
    assert rc == 0


def test_sigkill_prefix_is_readable_by_replay(tmp_path, capsys):
    proc = _start_run(tmp_path, "k")
    try:
        _wait_for_chunks(proc, tmp_path / "k.mcap.part")
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    assert not (tmp_path / "k.mcap").exists()  # never a complete-looking half-written file
    rc = main(["replay", str(tmp_path / "k.mcap.part"), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 1 and out["ticks"] >= 1000 and not out["complete"]


@pytest.fixture(scope="module")
def short_log(tmp_path_factory):
    d = tmp_path_factory.mktemp("short")
    assert main(["run", "--duration", "3", "--out", str(d), "--name", "r", "--no-rrd",
                 "--no-figure"]) == 0
    return d / "r.mcap"


def test_truncated_at_20_offsets_never_crashes(short_log, tmp_path, capsys):
    blob = short_log.read_bytes()
    rng = np.random.default_rng(8)
    offsets = sorted({0, 1, 7, 8, 9, *map(int, rng.integers(10, len(blob) - 1, size=20))})
    assert len(offsets) >= 20
    for cut in offsets:
        p = tmp_path / "cut.mcap"
        p.write_bytes(blob[:cut])
        rc = main(["replay", str(p), "--json"])
        cap = capsys.readouterr()
        assert rc in (1, 2), (cut, rc)
        assert "Traceback" not in cap.err and len(cap.err.strip().splitlines()) >= 1
        if rc == 1:
            out = json.loads(cap.out)
            assert not out["complete"] and out["ticks"] % 1000 == 0


def test_empty_and_foreign_files(tmp_path, capsys):
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    assert main(["replay", str(empty)]) == 2
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(os.urandom(4096))
    assert main(["replay", str(junk)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err


def test_flipped_byte_in_a_chunk(short_log, tmp_path, capsys):
    blob = bytearray(short_log.read_bytes())
    for frac in (0.3, 0.6):
        b = bytearray(blob)
        b[int(len(b) * frac)] ^= 0x5A
        p = tmp_path / "flip.mcap"
        p.write_bytes(bytes(b))
        rc = main(["replay", str(p), "--json"])
        cap = capsys.readouterr()
        assert rc == 1 and not json.loads(cap.out)["complete"]


def test_same_seed_same_data_alone_in_sweep_and_any_worker_count(tmp_path, capsys):
    """Episode 1 of a sweep, logged with 1 and with 2 workers, and the same seed run alone."""
    seed = episode_seeds(3, 4)[1]
    logs = {}
    for workers in ("1", "2"):
        d = tmp_path / f"w{workers}"
        assert main(["sweep", "--episodes", "4", "--duration", "1.5", "--seed", "3",
                     "--workers", workers, "--out", str(d), "--name", "sw", "--log-episodes",
                     "2", "--json"]) == 0
        capsys.readouterr()
        logs[workers] = d / "sw_ep0001.mcap"
    assert main(["run", "--duration", "1.5", "--seed", str(seed), "--out", str(tmp_path),
                 "--name", "alone", "--no-rrd", "--no-figure"]) == 0
    alone = data_section(tmp_path / "alone.mcap")
    assert len(alone) > 1500 * 6
    assert data_section(logs["1"]) == alone
    assert data_section(logs["2"]) == alone


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_stops_a_sweep_with_partial_statistics(tmp_path, sig, code):
    proc = subprocess.Popen(
        [sys.executable, "-m", "arm_testbed.cli", "sweep", "--episodes", "50", "--duration", "600",
         "--out", str(tmp_path), "--json"],
        cwd=paths.ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(6.0)  # imports, the gain check, then the batch is running
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, err
    summary = json.loads(out)
    assert summary["interrupted"] is True
    assert 0 < summary["ms_covers_until_s"] < 600 and summary["ms_bound"] > 0
    assert "interrupted by signal" in err
    assert "Traceback" not in err
