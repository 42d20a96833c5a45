"""`arm-testbed replay`: metrics from the log equal the run's, --verify re-simulates bit for bit
(and catches one altered value), --rrd, and damaged logs: cut at a random byte, a flipped byte,
a run killed with SIGKILL, a file that is not MCAP."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import CompressionType, Writer

from arm_testbed import paths
from arm_testbed.cli import main
from arm_testbed.sim.metrics import METRIC_KEYS
from arm_testbed.telemetry.mcap_read import read_log
from tests.mcap_rewrite import command_one_ulp_up, rewrite
from tests.phases import wait_for_part

CONTROLLER = "controllers/example2_thm4.toml"


def replay(capsys, *args: str) -> tuple[int, dict | str, str]:
    rc = main(["replay", *args])
    cap = capsys.readouterr()
    out = json.loads(cap.out) if "--json" in args and cap.out.strip() else cap.out
    return rc, out, cap.err


@pytest.fixture(scope="module")
def run_log(tmp_path_factory):
    """`arm-testbed run --json` of a 2.5 s episode: the printed summary and the MCAP path."""
    out = tmp_path_factory.mktemp("logs")
    proc = subprocess.run(
        [sys.executable, "-m", "arm_testbed.cli", "run", "--controller", CONTROLLER, "--duration", "2.5",
         "--seed", "5", "--out", str(out), "--name", "r", "--json", "--no-rrd"],
        capture_output=True, text=True, cwd=paths.ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    return summary, Path(summary["mcap"])


def test_replay_metrics_equal_the_run(run_log, capsys):
    summary, log = run_log
    rc, out, err = replay(capsys, str(log), "--json")
    assert rc == 0, err
    assert out["complete"] and out["metrics_match_run"] and out["ticks"] == 2500
    for key in METRIC_KEYS:  # bit-identical: same floats, same repr
        assert out[key] == summary[key] and repr(out[key]) == repr(summary[key]), key
    for key in ("scenario", "controller", "kind", "seed", "duration_s", "status", "torque_limit"):
        assert out[key] == summary[key], key
    rc, text, _ = replay(capsys, str(log))
    assert rc == 0 and "metrics identical to the run's" in text and "complete" in text
    # the settled-window line `run` prints
    from arm_testbed.sim.metrics import settled_line

    assert f"  {settled_line(summary)}\n" in text and "after t = 10 s:" in text


def test_the_log_names_no_absolute_path(run_log):
    """Files are named relative to the project (or by name and SHA-256 outside it), in the
    record, the run info, the summary, the attachments and the /run/log lines."""
    log = read_log(run_log[1])
    assert log.record["controller_path"] == CONTROLLER
    assert log.record["scenario_path"] == "scenarios/example2.toml"
    assert log.run_info["controller"] == CONTROLLER
    assert log.logs[0][2].startswith("arm-testbed run: scenario example2, controller "
                                     f"{CONTROLLER} [composite]")
    texts = [json.dumps(log.record), json.dumps(log.run_info), json.dumps(log.summary),
             *(t for _, _, t in log.logs), *(a.decode() for a in log.attachments.values())]
    root = str(paths.ROOT.resolve())
    assert not [t for t in texts if root in t]
    # the platform it was written on, next to the versions
    from arm_testbed.platform_fingerprint import fingerprint

    assert log.record["platform"] == fingerprint()


def strings_in(value) -> list[str]:
    """Every string in a JSON-like value (dict keys and values, list items), depth first."""
    if isinstance(value, str):
        return [value]
    if isinstance(value, dict):
        return [s for k, v in value.items() for s in (*strings_in(k), *strings_in(v))]
    if isinstance(value, (list, tuple)):
        return [s for v in value for s in strings_in(v)]
    return []


def absolute_paths(text: str) -> list[str]:
    """The words of ``text`` that are absolute paths (quotes and punctuation around them cut)."""
    words = (w.strip("\"'()[]{},;") for w in text.split())
    return [w for w in words if os.path.isabs(w) or re.match(r"^[A-Za-z]:[\\/]", w)]


def test_a_controller_given_by_absolute_path_is_logged_relative(tmp_path, capsys):
    """The controller named by its absolute path inside the project: the run's first /run/log
    line (the one a Log panel shows first) and every string of the run info name it relative to
    the project, and no string names any absolute path."""
    rc = main(["run", "--controller", str(paths.ROOT.resolve() / CONTROLLER), "--duration", "0.3",
               "--out", str(tmp_path), "--name", "a", "--json", "--no-rrd", "--no-figure"])
    capsys.readouterr()
    assert rc == 0
    log = read_log(tmp_path / "a.mcap")
    first = log.logs[0][2]
    assert first.startswith(f"arm-testbed run: scenario example2, controller {CONTROLLER} ")
    assert log.run_info["controller"] == CONTROLLER
    found = {s: absolute_paths(s) for s in [first, *strings_in(log.run_info)]}
    assert not {s: p for s, p in found.items() if p}


def test_verify_passes_on_an_untouched_log(run_log, capsys):
    rc, out, err = replay(capsys, str(run_log[1]), "--verify", "--json")
    assert rc == 0, err
    assert out["verify"] == {"identical": True, "compared_ticks": 2500, "first_difference": None,
                             "outcome": "identical", "resimulated_ticks": 2500}


def test_verify_fails_on_one_altered_value(run_log, tmp_path, capsys):
    bad = tmp_path / "altered.mcap"
    rewrite(run_log[1], bad, command_one_ulp_up(1234))
    rc, out, err = replay(capsys, str(bad), "--verify", "--json")
    assert rc == 1
    assert out["complete"]  # a valid log, just not what the recorded inputs produce
    diff = out["verify"]["first_difference"]
    assert (diff["topic"], diff["field"], diff["tick"]) == ("/controller/command", "u", 1234)
    assert diff["t"] == 1234 * 0.001
    assert "verify FAILED" in err and "/controller/command" in err and "field u" in err
    assert "t = 1.234" in err
    # its column and size: one ulp of u, relative to |u|; the largest over the run is that one
    u, r = diff["logged"], diff["resimulated"]
    assert u == float(np.nextafter(r, np.inf))
    assert diff["column"] == "u" and diff["rel_diff"] == abs(u - r) / max(abs(u), abs(r)) > 0
    assert diff["max_rel_diff"] == diff["rel_diff"] and diff["max_rel_diff_column"] == "u"
    assert diff["max_rel_diff_tick"] == 1234
    assert out["verify"]["outcome"] == "different" and out["verify"]["compared_ticks"] == 2500
    assert "column u, relative difference" in err and "largest relative difference" in err
    # the untouched copy still verifies (the rewrite itself changes nothing)
    same = tmp_path / "same.mcap"
    rewrite(run_log[1], same, lambda topic, k, data: data)
    assert replay(capsys, str(same), "--verify")[0] == 0


def test_verify_of_a_log_from_another_platform_says_so(run_log, tmp_path, capsys):
    """The log's platform fingerprint differs from this machine's: one line names what differs,
    and the comparison is still bit for bit (identical here: exit 0)."""
    def other_cpu(name, meta):
        if name == "arm_testbed.run":
            fp = json.loads(meta["platform"])
            meta["platform"] = json.dumps({**fp, "cpu_model": "Other CPU 9000",
                                           "blas_runtime": "OpenBLAS Zen"})
        return meta

    moved = tmp_path / "moved.mcap"
    rewrite(run_log[1], moved, lambda topic, k, data: data, other_cpu)
    rc, out, err = replay(capsys, str(moved), "--verify", "--json")
    assert rc == 0, err
    assert out["platform_differs"] == ["cpu_model", "blas_runtime"]
    assert out["verify"]["outcome"] == "identical" and out["verify"]["compared_ticks"] == 2500
    line = [ln for ln in err.splitlines() if "another platform" in ln]
    assert len(line) == 1 and "cpu_model 'Other CPU 9000', here" in line[0]
    assert "blas_runtime" in line[0] and "comparing bit for bit" in line[0]
    rc, text, _ = replay(capsys, str(moved))
    assert rc == 0 and "written on another platform: cpu_model, blas_runtime differ" in text
    # this machine's own log: no difference
    rc, out, _ = replay(capsys, str(run_log[1]), "--json")
    assert out["platform_differs"] == [] and out["platform"]["cpu_model"]


def _peak_kb(tmp_path: Path, *argv: str) -> int:
    """Peak RSS (kB) of `arm-testbed ARGV` in a child process (the bench's child wrapper)."""
    res = tmp_path / "child.json"
    subprocess.run([sys.executable, "-m", "arm_testbed.experiments.bench", "--child", str(res),
                    "--", *argv], cwd=paths.ROOT, check=True, timeout=600,
                   stdout=subprocess.DEVNULL)
    child = json.loads(res.read_text())
    assert child["rc"] == 0, child
    return child["ru_self_kb"]


def test_replay_memory_does_not_grow_with_the_log(tmp_path):
    """`replay --json --verify` streams the log and compares the re-simulation block by block:
    its peak RSS for a 40 s log is within 15 % of that for a 4 s log (holding the log's
    columns, messages and the re-simulation's columns would add ≈ 100 MB)."""
    peaks = {}
    for dur in (4, 40):
        subprocess.run([sys.executable, "-m", "arm_testbed.cli", "run", "--controller", CONTROLLER,
                        "--duration", str(dur), "--out", str(tmp_path), "--name", f"m{dur}",
                        "--no-rrd", "--no-figure"], cwd=paths.ROOT, check=True, timeout=300,
                       stdout=subprocess.DEVNULL)
        peaks[dur] = _peak_kb(tmp_path, "replay", str(tmp_path / f"m{dur}.mcap"), "--json",
                              "--verify")
    assert peaks[40] <= 1.15 * peaks[4], peaks


def test_rrd_from_the_mcap_alone(run_log, tmp_path, capsys):
    from test_telemetry import check_rrd

    out = tmp_path / "replayed.rrd"
    rc, res, err = replay(capsys, str(run_log[1]), "--rrd", str(out), "--json")
    assert rc == 0, err
    assert res["rrd"] == str(out)
    check_rrd(out, 2500)
    rc, _, err = replay(capsys, str(run_log[1]), "--rrd", str(out))
    assert rc == 2 and "--force" in err


def test_log_cut_at_a_random_byte_replays_its_prefix(run_log, tmp_path, capsys):
    log = run_log[1]
    blob = log.read_bytes()
    full = read_log(log)
    rng = np.random.default_rng(20190926)
    cut = int(rng.integers(len(blob) // 2, len(blob) - 1))
    part = tmp_path / "cut.mcap"
    part.write_bytes(blob[:cut])
    rc, out, err = replay(capsys, str(part), "--json")
    assert rc == 1
    assert not out["complete"] and out["ticks"] >= 1000 and out["ticks"] % 1000 == 0
    assert out["messages"] > 0 and out["time_span_s"][0] == 0.0
    line = err.strip().splitlines()[-1]
    assert "damaged or incomplete" in line and f"{out['messages']} messages" in line and "t = 0.000" in line
    prefix = read_log(part)
    for name, col in prefix.columns.items():
        assert np.array_equal(col.view(np.uint64) if col.dtype == np.float64 else col,
                              (full.columns[name][: prefix.ticks].view(np.uint64)
                               if col.dtype == np.float64 else full.columns[name][: prefix.ticks])), name
    # any cut: a clear exit 1, never a traceback
    for cut in rng.integers(8, len(blob) - 1, size=6):
        part.write_bytes(blob[: int(cut)])
        rc, out, err = replay(capsys, str(part), "--json")
        assert rc == 1 and not out["complete"], cut
        assert "damaged or incomplete" in err


def test_corrupt_byte_is_detected(run_log, tmp_path, capsys):
    blob = bytearray(run_log[1].read_bytes())
    blob[len(blob) // 2] ^= 0xFF  # inside the second chunk's compressed data
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(blob))
    rc, out, err = replay(capsys, str(bad), "--json")
    assert rc == 1 and not out["complete"] and out["ticks"] == 1000
    assert "damaged or incomplete" in err


def test_not_mcap_is_exit_2(tmp_path, capsys):
    notes = tmp_path / "notes.mcap"
    notes.write_text("this is not an MCAP file\n")
    rc, _, err = replay(capsys, str(notes))
    assert rc == 2 and "not an MCAP file" in err and len(err.strip().splitlines()) == 1
    rc, _, err = replay(capsys, str(tmp_path / "missing.mcap"))
    assert rc == 2 and "file not found" in err
    foreign = tmp_path / "foreign.mcap"  # a valid MCAP from somewhere else
    with open(foreign, "wb") as fh:
        w = Writer(fh, compression=CompressionType.LZ4)
        w.start()
        cid = w.register_channel("/chatter", "json", w.register_schema("S", "jsonschema", b"{}"))
        w.add_message(cid, 0, b'{"a": 1}', 0)
        w.finish()
    rc, _, err = replay(capsys, str(foreign))
    assert rc == 2 and "not an arm-testbed log" in err


def test_sigkill_leaves_a_part_file_that_replays(tmp_path, capsys):
    """A run killed mid-way leaves <name>.mcap.part, a valid MCAP prefix (one chunk per second of
    simulated time) that replay reads and --verify re-simulates; no complete-looking .mcap."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "arm_testbed.cli", "run", "--controller", CONTROLLER, "--duration", "30",
         "--out", str(tmp_path), "--name", "k", "--no-rrd"],
        cwd=paths.ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    part = tmp_path / "k.mcap.part"
    try:
        wait_for_part(proc, part)  # two chunks or more
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    assert not (tmp_path / "k.mcap").exists()
    rc, out, err = replay(capsys, str(part), "--json", "--verify")
    assert rc == 1 and not out["complete"], err
    assert out["ticks"] >= 1000 and out["ticks"] % 1000 == 0
    assert out["verify"]["identical"] and out["verify"]["compared_ticks"] == out["ticks"]
    # the re-simulation ends where the log does, not at the 30 s horizon
    assert out["verify"]["resimulated_ticks"] == out["ticks"]
