"""Nothing lost under concurrency and signals: runs that share a folder (and a name) keep their
files or are refused at start; every command stops within a second and a half of a signal with
its worker processes gone; an interrupted sweep keeps what it finished; a plug-in's hash is
checked before its code runs; the smaller one-line-error rules."""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import pytest

from arm_testbed import paths
from arm_testbed.cli import main
from arm_testbed.telemetry.mcap_read import read_log

CLI = [sys.executable, "-m", "arm_testbed.cli"]


def _popen(argv: list[str], **kw) -> subprocess.Popen:
    return subprocess.Popen([*CLI, *argv], cwd=paths.ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


# -- 1. runs into one folder ---------------------------------------------------------------------
def _concurrent_runs(folder: Path, runs: list[tuple[str | None, int]], *flags: str
                     ) -> list[tuple[int, str, str, int]]:
    """Start every run at once (name or None for the default, seed); (rc, out, err, seed)."""
    procs = []
    for name, seed in runs:
        argv = ["run", "--duration", "4", "--seed", str(seed), "--out", str(folder), "--json",
                *flags]
        if name is not None:
            argv += ["--name", name]
        procs.append((_popen(argv), seed))
    out = []
    for p, seed in procs:
        o, e = p.communicate(timeout=600)
        out.append((p.returncode, o, e, seed))
    return out


def _check_outcomes(folder: Path, results, capsys) -> list[dict]:
    """Every run kept all its files (they are its own: its seed, complete, replay exits 0) or
    was refused at start (exit 2, one line, nothing on stdout). The kept summaries."""
    kept = []
    for rc, out, err, seed in results:
        assert rc in (0, 2), (rc, err)
        if rc == 2:
            assert out == "" and len(err.strip().splitlines()) == 1, err
            assert "another run" in err or "exists; pass --force" in err, err
            continue
        s = json.loads(out)
        assert s["seed"] == seed
        for key in ("mcap", "rrd", "png"):
            if s.get(key):
                assert Path(s[key]).is_file(), (key, s[key])
        log = read_log(Path(s["mcap"]))
        assert log.complete and log.record["seed"] == seed
        assert main(["replay", s["mcap"], "--json"]) == 0
        assert json.loads(capsys.readouterr().out)["seed"] == seed
        kept.append(s)
    assert not list(folder.glob("*.part")) and not list(folder.glob(".*.lock"))
    assert len({s["mcap"] for s in kept}) == len(kept)  # no two runs claim one file
    return kept


def test_two_runs_of_one_name_one_keeps_its_files_the_other_is_refused(tmp_path, capsys):
    """With the .rrd and the PNG: the issue's `--name same` pair."""
    res = _concurrent_runs(tmp_path, [("same", 5), ("same", 7)])
    kept = _check_outcomes(tmp_path, res, capsys)
    assert len(kept) == 1 and [r[0] for r in res].count(2) == 1
    assert kept[0]["rrd"] and kept[0]["png"]


def test_two_default_names_started_together_both_keep_their_files(tmp_path, capsys):
    res = _concurrent_runs(tmp_path, [(None, 1), (None, 1)], "--no-rrd", "--no-figure")
    kept = _check_outcomes(tmp_path, res, capsys)
    assert len(kept) == 2


def test_eight_runs_same_and_default_names(tmp_path, capsys):
    runs = [("same", s) for s in (1, 2, 3, 4)] + [(None, 1)] * 4
    res = _concurrent_runs(tmp_path, runs, "--no-rrd", "--no-figure")
    kept = _check_outcomes(tmp_path, res, capsys)
    same = [s for s in kept if Path(s["mcap"]).name == "same.mcap"]
    assert len(same) == 1 and len(kept) == 5  # one of the four "same", every default name


def test_force_overwrites_a_finished_run_but_not_a_live_one(tmp_path, capsys):
    flags = ["--no-rrd", "--no-figure", "--out", str(tmp_path), "--name", "f"]
    assert main(["run", "--duration", "0.5", *flags]) == 0
    assert main(["run", "--duration", "0.5", *flags]) == 2  # finished: refused without --force
    assert "exists; pass --force" in capsys.readouterr().err
    assert main(["run", "--duration", "0.5", "--seed", "9", "--force", *flags]) == 0
    assert read_log(tmp_path / "f.mcap").record["seed"] == 9
    capsys.readouterr()
    from arm_testbed.telemetry.outputs import RunOutputs

    held = RunOutputs(tmp_path, "f", rrd=False, force=True)
    held.claim()  # a live run holds the name: --force does not take it
    try:
        p = subprocess.run([*CLI, "run", "--duration", "0.5", "--force", *flags],
                           cwd=paths.ROOT, capture_output=True, text=True, timeout=300)
    finally:
        held.release()
    assert p.returncode == 2 and p.stdout == "" and p.stderr.count("\n") == 1, p.stderr
    assert f"another run (pid {os.getpid()})" in p.stderr
    assert read_log(tmp_path / "f.mcap").record["seed"] == 9  # untouched
