"""`replay --verify` of a run stopped before its horizon: a run stopped by a signal verifies as
identical (the stop came from outside), and the re-simulation ends where the log ends instead of
running the rest of the horizon (a 24 h run stopped after 4 h re-simulates 4 h)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

from arm_testbed import paths
from arm_testbed.cli import main
from tests.phases import wait_for_part

HORIZON_S = 600.0  # long enough that the signal lands well before the end
PD = "examples/pd_controller.py:PD"


def _interrupted_run(tmp_path, *extra: str):
    """A run stopped by SIGINT once its log holds a few seconds (its kernels compiled, its
    blocks being written): it closes its files, exit 130."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "arm_testbed.cli", "run", "--duration", str(HORIZON_S), "--out",
         str(tmp_path), "--name", "s", "--no-rrd", "--no-figure", *extra],
        cwd=paths.ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_part(proc, tmp_path / "s.mcap.part", 1_500_000)  # a few chunks
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130 and "files closed" in err, err
    return tmp_path / "s.mcap"


def _verify(capsys, log, *extra: str) -> tuple[int, dict, str]:
    rc = main(["replay", str(log), "--verify", "--json", *extra])
    cap = capsys.readouterr()
    return rc, json.loads(cap.out), cap.err


def test_a_run_stopped_by_a_signal_verifies_up_to_its_stop(tmp_path, capsys):
    log = _interrupted_run(tmp_path)
    rc, s, err = _verify(capsys, log)
    assert rc == 0, err
    assert s["complete"] and s["status"] == "interrupted"
    v = s["verify"]
    assert v["outcome"] == "identical" and v["compared_ticks"] == s["ticks"] > 0
    # the built-in law stops at a block's start, the re-simulation at the same one
    assert v["resimulated_ticks"] == s["ticks"] < HORIZON_S * 1000


def test_a_plugin_run_stopped_between_two_blocks_verifies(tmp_path, capsys):
    """A plug-in run polls for signals every 100 ticks, so it stops inside a block; the
    re-simulation stops at the end of that block, and the logged ticks are all compared."""
    log = _interrupted_run(tmp_path, "--controller", PD)
    rc, s, err = _verify(capsys, log, "--controller", PD)
    assert rc == 0, err
    v = s["verify"]
    assert v["outcome"] == "identical" and v["compared_ticks"] == s["ticks"] > 0
    assert s["ticks"] <= v["resimulated_ticks"] < s["ticks"] + 1000


def test_a_tampered_stop_still_fails(tmp_path, capsys):
    """The tolerance is for the signal's stop only: the logged rows are still compared bit for
    bit, so an altered value in an interrupted run's log fails."""
    from tests.mcap_rewrite import command_one_ulp_up, rewrite

    log = _interrupted_run(tmp_path)
    bad = tmp_path / "bad.mcap"
    rewrite(log, bad, command_one_ulp_up(5))
    rc, s, err = _verify(capsys, bad)
    assert rc == 1 and s["verify"]["outcome"] == "different", err
    assert s["verify"]["first_difference"]["tick"] == 5
