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


# -- 2. every command stops within 1.5 s of a signal, its worker processes gone -----------------
def _phases_env() -> dict:
    return dict(os.environ, ARM_TESTBED_PHASES="1")


class Running:
    """A CLI process whose stderr is read as it comes (the phase lines); killed with its
    descendants at the test's end if still there (the ``running`` fixture)."""

    def __init__(self, argv: list[str]) -> None:
        self.proc = _popen(argv, env=_phases_env())
        _STARTED.append(self)
        self.lines: queue.Queue = queue.Queue()
        self.seen: list[str] = []
        self._reader = threading.Thread(target=self._pump, daemon=True)
        self._reader.start()

    def _pump(self) -> None:
        for line in self.proc.stderr:
            self.lines.put(line)
        self.lines.put(None)

    def wait_for(self, phase: str, timeout: float = 300) -> None:
        while True:
            line = self.lines.get(timeout=timeout)
            assert line is not None, f"ended before phase {phase!r}: {''.join(self.seen)}"
            self.seen.append(line)
            if line.strip() == f"arm-testbed: phase: {phase}":
                return

    def signal(self, sig: int, *, children: int = 0) -> tuple[int, float, str, str]:
        """Send ``sig`` (the process must still run, with at least ``children`` python
        descendants); (exit code, seconds to the exit, stdout, stderr). Asserts that no
        descendant outlives it."""
        assert self.proc.poll() is None, self.proc.communicate()
        me = psutil.Process(self.proc.pid)
        kids = me.children(recursive=True)
        assert len(kids) >= children, [k.cmdline() for k in kids]
        sent = time.monotonic()
        self.proc.send_signal(sig)
        try:
            self.proc.wait(timeout=60)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
        elapsed = time.monotonic() - sent
        # the command is gone within `elapsed`; multiprocessing's resource tracker exits on its
        # own when its pipe from the dead parent closes, which took > 0.5 s on 2 loaded cores
        _, alive = psutil.wait_procs(kids, timeout=2.0)
        alive = [k for k in alive if _alive(k)]
        assert not alive, [(k.pid, k.cmdline()) for k in alive]
        self._reader.join(10)
        while not self.lines.empty():
            line = self.lines.get()
            if line:
                self.seen.append(line)
        return self.proc.returncode, elapsed, self.proc.stdout.read(), "".join(self.seen)


_STARTED: list[Running] = []


@pytest.fixture(autouse=True)
def _no_process_outlives_its_test():
    yield
    while _STARTED:
        r = _STARTED.pop()
        if r.proc.poll() is None:
            try:
                kids = psutil.Process(r.proc.pid).children(recursive=True)
            except psutil.NoSuchProcess:
                kids = []
            for k in [*kids, psutil.Process(r.proc.pid)]:
                try:
                    k.kill()
                except psutil.NoSuchProcess:
                    pass
            r.proc.wait(10)


def _alive(p: psutil.Process) -> bool:
    try:
        return p.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def _assert_stopped(rc: int, elapsed: float, err: str, sig: int) -> None:
    assert rc == 128 + sig, err
    assert elapsed <= 1.5, f"{elapsed:.2f} s from the signal to the exit"
    assert "Traceback" not in err, err
    assert f"interrupted by signal {sig}" in err, err


def test_ablate_with_worker_processes_stops_within_a_second(tmp_path):
    r = Running(["ablate", "--episodes", "2", "--duration", "6000", "--workers", "2", "--json"])
    r.wait_for("episodes")
    time.sleep(2.0)  # the workers are running their 6000-s episodes
    rc, elapsed, out, err = r.signal(signal.SIGTERM, children=2)
    _assert_stopped(rc, elapsed, err, signal.SIGTERM)
    assert "during episodes" in err and "during setup" not in err


@pytest.mark.parametrize("workers", ["1", "2"])
def test_robustness_stops_within_a_second(tmp_path, workers):
    r = Running(["robustness", "--episodes", "1", "--duration", "6000", "--workers", workers,
                 "--out", str(tmp_path), "--json"])
    r.wait_for("episodes")
    time.sleep(2.0)
    rc, elapsed, out, err = r.signal(signal.SIGINT, children=int(workers) if workers != "1"
                                     else 0)
    _assert_stopped(rc, elapsed, err, signal.SIGINT)
    if out:  # the episodes had begun polling: the study's JSON, the complete cells (none)
        assert json.loads(out)["interrupted"] is True


def test_sweep_on_worker_processes_stops_within_a_second(tmp_path):
    """The ODE backend's sweep runs its units on processes (the episodes engine)."""
    r = Running(["sweep", "--scenario", "example1", "--episodes", "8", "--duration", "6000",
                 "--workers", "2", "--out", str(tmp_path), "--json"])
    r.wait_for("sweep episodes")
    time.sleep(2.0)
    rc, elapsed, out, err = r.signal(signal.SIGTERM, children=2)
    _assert_stopped(rc, elapsed, err, signal.SIGTERM)


def test_report_stops_within_a_second_in_its_ablation(tmp_path):
    r = Running(["report", "--quick", "--out", str(tmp_path / "r.md"), "--workers", "2"])
    r.wait_for("ablation, 2 seeds per row")
    time.sleep(0.3)
    rc, elapsed, out, err = r.signal(signal.SIGINT, children=1)
    _assert_stopped(rc, elapsed, err, signal.SIGINT)
    assert "during ablation" in err
    assert not (tmp_path / "r.md").exists()


# -- 4. a plug-in's hash is checked before its code runs ----------------------------------------
PLUGIN = '''
import pathlib

pathlib.Path({marker!r}).write_text("imported")  # a top-level side effect


class Evil:
    period_s = 0.001

    def reset(self, x0, mode):
        pass

    def step(self, t, x, mode):
        return 0.0
'''


def test_verify_refuses_a_changed_plugin_before_importing_it(tmp_path, capsys):
    marker = tmp_path / "marker"
    src = tmp_path / "evil.py"
    src.write_text(PLUGIN.format(marker=str(marker)))
    spec = f"{src}:Evil"
    assert main(["run", "--controller", spec, "--duration", "0.2", "--out", str(tmp_path),
                 "--name", "e", "--no-rrd", "--no-figure"]) == 0
    assert marker.exists()
    marker.unlink()
    src.write_text(src.read_text() + "# edited after the run\n")
    capsys.readouterr()
    rc = main(["replay", str(tmp_path / "e.mcap"), "--verify", "--controller", spec, "--json"])
    cap = capsys.readouterr()
    problem = json.loads(cap.out)["verify"]["first_difference"]["problem"]
    assert rc == 2 and "differs from the logged" in problem and "not imported" in problem
    assert len(cap.err.strip().splitlines()) == 1, cap.err
    assert not marker.exists()  # the edited file's code never ran


def test_a_worker_refuses_a_plugin_blob_whose_bytes_differ(tmp_path):
    """A sweep's work unit rebuilds the plug-in from the bytes it carries: bytes that do not
    match the recorded SHA-256 are refused before they run."""
    from arm_testbed.control import plugin

    marker = tmp_path / "marker"
    src = tmp_path / "evil.py"
    src.write_text(PLUGIN.format(marker=str(marker)))
    loaded = plugin.load_plugin(f"{src}:Evil")
    marker.unlink()
    blob = json.loads(plugin.to_blob(loaded))
    blob["source"] = (src.read_bytes() + b"# changed\n").hex()
    with pytest.raises(plugin.PluginChanged):
        plugin.from_blob(json.dumps(blob).encode(), tmp_path / "w")
    assert not marker.exists()


def test_sigint_on_a_local_cluster_stops_within_a_second(tmp_path):
    r = Running(["sweep", "--episodes", "4", "--duration", "6000", "--unit-episodes", "2",
                 "--cluster", "local:2", "--out", str(tmp_path), "--json"])
    r.wait_for("sweep episodes")
    me = psutil.Process(r.proc.pid)
    for _ in range(600):  # the LocalCluster's two worker processes are up
        if sum("spawn_main" in " ".join(c.cmdline()) for c in me.children(recursive=True)) >= 2:
            break
        time.sleep(0.1)
    time.sleep(6.0)  # they import the project and run their units
    rc, elapsed, out, err = r.signal(signal.SIGINT, children=2)
    assert rc == 130 and elapsed <= 1.5 and "Traceback" not in err, (elapsed, err)
    assert "interrupted" in err, err


# -- 3. an interrupted sweep keeps what it finished ----------------------------------------------
def test_sweep_stopped_while_logging_keeps_its_episode_logs(tmp_path):
    r = Running(["sweep", "--episodes", "50", "--duration", "600", "--log-episodes", "3",
                 "--out", str(tmp_path), "--name", "sw", "--json"])
    r.wait_for("episode logs")
    part = tmp_path / "sw_ep0000.mcap.part"
    deadline = time.monotonic() + 120
    while not (part.exists() and part.stat().st_size > 500_000):
        assert time.monotonic() < deadline and r.proc.poll() is None
        time.sleep(0.02)
    rc, elapsed, out, err = r.signal(signal.SIGTERM)
    _assert_stopped(rc, elapsed, err, signal.SIGTERM)
    s = json.loads(out)
    assert s["interrupted"] is True and s["episodes"] == 0
    kept = [Path(p) for p in s["episode_logs"]]
    assert kept and kept[0].name in ("sw_ep0000.mcap", "sw_ep0000.mcap.part")
    log = read_log(kept[0])
    assert log.ticks >= 1000
    if log.complete:
        assert log.stop["reason"] == "interrupted"
    assert not (tmp_path / "sw_ep0001.mcap").exists()  # never started


def test_interrupted_sweep_statistics_describe_the_episodes_they_cover():
    """A stop after k polls (one thread: deterministic): the finished episodes are counted, the
    E‖x‖² band holds every episode up to where it ran, and the summary says how many at each
    end — never "0 finished" beside a band over the whole horizon."""
    from arm_testbed.sim.montecarlo import sweep

    seen = set()
    for k in (5, 7, 12, 16):
        def stop(k=k, calls=[0]) -> bool:  # noqa: B006 - a fresh counter per k
            calls[0] += 1
            return calls[0] > k

        res = sweep("example2", None, {}, episodes=6, seed=1, duration_s=3.0, workers=1,
                    stop=stop)
        s = res.summary()
        assert s["interrupted"] is True
        assert s["episodes"] == len(res.x_final) == len(res.saturation) == len(res.l2_gain)
        assert s["ms_episodes_at_start"] >= s["episodes"]
        if s["episodes"]:  # the finished episodes cover the horizon, all of them
            assert s["ms_covers_until_s"] > 2.9 and s["ms_episodes_at_end"] == s["episodes"]
        elif s["ms_covers_until_s"] is not None:  # only part-way episodes: a shorter band
            assert s["ms_covers_until_s"] < 2.9
        seen.add((s["episodes"] > 0, s["ms_episodes_at_start"] > s["episodes"]))
    assert (True, True) in seen  # a stop that left finished and part-way episodes


# -- 5. the phase named is the one running ------------------------------------------------------
def test_run_signalled_after_its_episode_names_that_phase(tmp_path):
    r = Running(["run", "--duration", "2", "--out", str(tmp_path), "--name", "p", "--json",
                 "--no-rrd"])
    r.wait_for("drawing the figure")
    rc, elapsed, out, err = r.signal(signal.SIGTERM)
    _assert_stopped(rc, elapsed, err, signal.SIGTERM)
    assert "during drawing the figure" in err and "during setup" not in err, err
    assert read_log(tmp_path / "p.mcap").complete  # the logs were closed before


# -- 6. the smaller ones -------------------------------------------------------------------------
def test_figures_of_an_incomplete_log_says_so_and_exits_1(short_log, tmp_path, capsys):
    cut = tmp_path / "cut.mcap"
    blob = short_log.read_bytes()
    cut.write_bytes(blob[: int(len(blob) * 0.7)])
    capsys.readouterr()
    rc = main(["figures", str(cut), "--out", str(tmp_path), "--json"])
    cap = capsys.readouterr()
    assert rc == 1 and json.loads(cap.out)["complete"] is False
    assert (tmp_path / "cut.png").exists()  # drawn from what could be read
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and "damaged or incomplete" in lines[0], cap.err


def test_verify_of_a_header_damaged_log_is_one_line(short_log, tmp_path, capsys):
    blob = bytearray(short_log.read_bytes())
    blob[8:400] = bytes(392)  # the header and the records after it
    bad = tmp_path / "head.mcap"
    bad.write_bytes(bytes(blob))
    capsys.readouterr()
    rc = main(["replay", str(bad), "--verify"])
    err = capsys.readouterr().err
    # nothing could be re-simulated: "not verified" (exit 2), beside the damage, in one line
    assert rc == 2 and len(err.strip().splitlines()) == 1, err  # was two lines
    assert "damaged or incomplete" in err and "NOT VERIFIED" in err and "Traceback" not in err


def test_a_full_stdout_is_named(tmp_path):
    with open("/dev/full", "w") as full:
        p = subprocess.run([*CLI, "run", "--duration", "0.5", "--no-rrd", "--no-figure",
                            "--out", str(tmp_path), "--name", "o", "--json"], cwd=paths.ROOT,
                           stdout=full, stderr=subprocess.PIPE, text=True, timeout=300)
    assert p.returncode == 1 and p.stderr.count("\n") == 1, p.stderr
    assert p.stderr.startswith("arm-testbed: stdout: ") and "ENOSPC" in p.stderr
    assert read_log(tmp_path / "o.mcap").complete  # the run's files are whole


def test_out_naming_a_file_is_exit_2_as_documented(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    rc = main(["run", "--duration", "0.01", "--out", str(f), "--no-figure"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "not a folder" in err
    readme = (paths.ROOT / "README.md").read_text()
    assert "`--out` that names an existing file" in readme and "exit 2" in readme


@pytest.mark.parametrize("command", [["sweep"], ["ablate"], ["robustness"]])
def test_an_impossible_number_of_episodes_is_refused(command, tmp_path, capsys):
    argv = [*command, "--episodes", str(10**23), "--duration", "1", "--json"]
    if command != ["ablate"]:
        argv += ["--out", str(tmp_path / "out")]
    rc = main(argv)
    cap = capsys.readouterr()
    assert rc == 2 and cap.out == "" and len(cap.err.strip().splitlines()) == 1, cap.err
    assert "command line: --episodes" in cap.err and "--force" in cap.err
    assert "memory" in cap.err
    assert not (tmp_path / "out").exists()
