"""Reliability: numerical faults stop the episode with a valid log, signals close files cleanly,
SIGKILL leaves a readable prefix, damaged logs never crash replay, and the same seed gives a
bit-identical MCAP data section alone, inside a sweep, and with another number of workers."""

from __future__ import annotations

import json
import os
import resource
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
from tests.conftest import ROOT, controller_file, inertia_matrix
from tests.phases import signal_at_phase, wait_for_part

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


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_closes_files_cleanly(tmp_path, sig, code):
    proc = _start_run(tmp_path, "s")
    try:
        wait_for_part(proc, tmp_path / "s.mcap.part")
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
        wait_for_part(proc, tmp_path / "k.mcap.part")
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    assert not (tmp_path / "k.mcap").exists()  # never a complete-looking half-written file
    rc = main(["replay", str(tmp_path / "k.mcap.part"), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 1 and out["ticks"] >= 1000 and not out["complete"]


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
    # the signal lands 2 s into the batch (its first blocks are done), however slow the start-up
    rc, _, out, err = signal_at_phase(["sweep", "--episodes", "50", "--duration", "600",
                                       "--out", str(tmp_path), "--json"], "sweep episodes", sig,
                                      after_s=2.0)
    assert rc == code, err
    summary = json.loads(out)
    assert summary["interrupted"] is True
    assert 0 < summary["ms_covers_until_s"] < 600 and summary["ms_bound"] > 0
    assert "interrupted by signal" in err
    assert "Traceback" not in err


# -- issue 16: reliability gaps found from outside ------------------------------------------------
def _assert_stopped(rc: int, elapsed: float, err: str, sig: int, phase: str) -> None:
    assert rc == 128 + sig, err
    assert elapsed < 1.0, f"{elapsed:.2f} s from the signal to the exit during {phase}"
    assert "Traceback" not in err, err
    assert f"interrupted by signal {sig}" in err, err


def test_signal_during_setup(tmp_path):
    rc, elapsed, _, err = signal_at_phase(["run", "--duration", "5", "--out", str(tmp_path)],
                                          "setup", signal.SIGTERM)
    _assert_stopped(rc, elapsed, err, signal.SIGTERM, "setup")
    assert not list(tmp_path.iterdir())


def test_signal_while_sampling_a_huge_mode_path(tmp_path):
    """The issue's `run --duration 1e9` (forced past the estimate): the path is sampled in
    compiled chunks with a check between them, so a signal stops it at once."""
    rc, elapsed, _, err = signal_at_phase(
        ["run", "--duration", "1e9", "--force", "--no-mcap", "--no-rrd", "--no-figure",
         "--out", str(tmp_path)], "sampling the mode path", signal.SIGINT)
    _assert_stopped(rc, elapsed, err, signal.SIGINT, "sampling the mode path")
    assert "during sampling the mode path" in err


def _random_scenario(path: Path, s: int, n: int) -> Path:
    """An explicit-matrix (ODE) scenario of a random MJS, as the synthesis benchmark draws it."""
    from arm_testbed.experiments.bench.random_problems import random_system

    sysm = random_system(s, n, np.random.default_rng([7, s, n]))

    def mat(a) -> str:
        return json.dumps(np.asarray(a).tolist())

    def rates(a) -> str:
        return "[" + ", ".join("[" + ", ".join('"?"' if np.isnan(v) else repr(float(v))
                                               for v in row) + "]" for row in a) + "]"

    lines = ["[scenario]", 'name = "random"', 'backend = "ode"', "duration_s = 1.0",
             "[system]", f"torque_limit = {sysm.torque_limit!r}"]
    for m in sysm.modes:
        lines.append("[[system.modes]]")
        lines += [f"{k} = {mat(getattr(m, k))}" for k in ("A", "B", "E", "M", "N", "W", "G", "V",
                                                          "C1", "C2")]
    lines += ["[system.rates]", f"generator = {rates(sysm.rates.known)}",
              f"true = {rates(sysm.true_rates)}", "[system.initial]", f"x = {mat(sysm.x0)}",
              f"omega = {mat(sysm.omega0)}"]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_signal_during_synthesis_solve(tmp_path):
    """A Clarabel solve of seconds (4 modes, 8 states) runs off the main thread; the signal
    is handled while it runs; nothing is written."""
    scn = _random_scenario(tmp_path / "random.toml", 4, 8)
    out = tmp_path / "gains.toml"
    rc, elapsed, _, err = signal_at_phase(["synth", "--scenario", str(scn), "--gamma", "1",
                                           "--out", str(out)], "LMI solve", signal.SIGINT)
    _assert_stopped(rc, elapsed, err, signal.SIGINT, "LMI solve")
    assert not out.exists() and not list(tmp_path.glob(".gains.toml.*"))


def test_signal_during_sweep_start_up(tmp_path):
    rc, elapsed, _, err = signal_at_phase(
        ["sweep", "--episodes", "2000", "--duration", "600", "--out", str(tmp_path), "--json"],
        "sweep", signal.SIGTERM)
    _assert_stopped(rc, elapsed, err, signal.SIGTERM, "sweep start-up")


def test_signal_while_writing_logs_within_a_second(tmp_path):
    """Writing phase: the tick loop stops at the next tick, both files are finished and
    renamed, and the process is gone within a second."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "arm_testbed.cli", "run", "--duration", "60", "--out",
         str(tmp_path), "--name", "w", "--json", "--no-figure"],
        cwd=paths.ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_part(proc, tmp_path / "w.mcap.part")
        sent = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
        elapsed = time.monotonic() - sent
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err
    assert elapsed < 1.0, f"{elapsed:.2f} s"
    assert json.loads(out)["status"] == "interrupted"
    assert read_log(tmp_path / "w.mcap").complete
    assert (tmp_path / "w.rrd").exists() and not list(tmp_path.glob("*.part"))


def test_horizon_shorter_than_one_control_period_is_exit_2(tmp_path, capsys):
    rc = main(["run", "--duration", "1e-9", "--out", str(tmp_path / "logs")])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert "--duration" in err and "shorter than one control period" in err
    assert not (tmp_path / "logs").exists()


@pytest.mark.parametrize("flags, why", [([], "free on"), (["--no-mcap", "--no-rrd"], "memory")])
def test_huge_horizon_is_refused_with_the_estimate(flags, why, tmp_path, capsys):
    rc = main(["run", "--duration", "1e9", "--no-figure", *flags, "--out",
               str(tmp_path / "logs")])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    line = err.strip()
    assert "command line: --duration" in line and why in line and "--force" in line
    assert "1000000000000 ticks" in line and "mode switches" in line
    assert ("MCAP" in line) == (not flags)
    assert not (tmp_path / "logs").exists()


def test_expected_switches_match_sampled_paths(example2):
    from arm_testbed.model import markov
    from arm_testbed.sim import budget

    gen = example2.system.true_rates
    T = 50.0
    counts = [markov.sample_path(gen, 0, T, np.random.default_rng(s)).n_switches
              for s in range(3000)]
    mean, se = np.mean(counts), np.std(counts) / np.sqrt(len(counts))
    assert abs(budget.expected_switches(gen, 0, T) - mean) < 4 * se


def _reference_sample_path(generator, initial_mode, horizon_s, rng):
    """The mode-path sampler as it was (a Python loop): the compiled one must draw the same."""
    times, modes, t, i = [0.0], [int(initial_mode)], 0.0, int(initial_mode)
    while True:
        rate = -generator[i, i]
        if rate <= 0:
            break
        t += rng.exponential(1.0 / rate)
        if t >= horizon_s:
            break
        p = np.clip(generator[i], 0.0, None)
        p[i] = 0.0
        i = int(rng.choice(len(p), p=p / p.sum()))
        times.append(t)
        modes.append(i)
    return np.array(times), np.array(modes)


def test_compiled_path_sampler_draws_the_same_paths(example2):
    from arm_testbed.model import markov

    gen = example2.system.true_rates
    for seed in range(40):
        t_ref, m_ref = _reference_sample_path(gen, seed % 3, 400.0, np.random.default_rng(seed))
        for chunk in (1, 5, markov.PATH_CHUNK):
            p = markov.sample_path(gen, seed % 3, 400.0, np.random.default_rng(seed), chunk=chunk)
            assert np.array_equal(p.times, t_ref) and np.array_equal(p.modes, m_ref)


def test_log_size_constants_match_a_real_run(tmp_path, capsys):
    """The estimate's bytes per tick (models/log_sizes.toml) against two real runs: not below
    what is written, and not more than 1.5x above it."""
    from arm_testbed.sim import budget

    sizes = {}
    for d in ("1", "3"):
        assert main(["run", "--duration", d, "--out", str(tmp_path), "--name", f"r{d}",
                     "--no-figure", "--json"]) == 0
        summary = json.loads(capsys.readouterr().out)
        sizes[d] = {k: (tmp_path / f"r{d}.{k}").stat().st_size for k in ("mcap", "rrd")}
    est = summary["estimate"]
    assert est["ticks"] == 3000 and est["numbers_per_tick"] > 0
    assert est["mcap_bytes"] >= sizes["3"]["mcap"] and est["rrd_bytes"] >= sizes["3"]["rrd"]
    c = budget.load_sizes()
    for k, per in (("mcap", c.mcap_per_number), ("rrd", c.rrd_per_number)):
        measured = (sizes["3"][k] - sizes["1"][k]) / 2000 / est["numbers_per_tick"]
        assert measured <= per * c.margin <= 1.5 * measured, (k, measured, per)


def test_shipped_mjcf_is_mode_1(example2):
    """The raw models/single_link_arm.xml, compiled by MuJoCo alone (no loader): the total
    inertia about the axis is J_1, the gravity torque m_1 g L sin q, the damping D and the
    motor limit ρ of the mode table, so MuJoCo's own viewer simulates the paper's mode 1."""
    import mujoco

    arm, rho = example2.system.arm, example2.system.torque_limit
    model = mujoco.MjModel.from_xml_path(str(ROOT / "models/single_link_arm.xml"))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    assert inertia_matrix(model, data)[0, 0] == pytest.approx(arm.inertia_kgm2[0], rel=1e-12)
    mgl = arm.payload_mass_kg[0] * arm.gravity_m_s2 * arm.payload_distance_m
    for q in (0.3, -1.2, 2.5):
        data.qpos[0], data.qvel[0] = q, 0.0
        mujoco.mj_forward(model, data)
        assert data.qfrc_bias[0] / np.sin(q) == pytest.approx(mgl, rel=1e-12)
    assert model.dof_damping[0] == arm.damping_Nms_per_rad
    assert tuple(model.actuator_ctrlrange[0]) == (-rho, rho)
    assert tuple(model.actuator_forcerange[0]) == (-rho, rho)
    assert model.opt.timestep == example2.physics_dt_s
    assert tuple(model.opt.gravity) == (0.0, 0.0, -arm.gravity_m_s2)


def _file_size_limit(limit: int):
    def preexec() -> None:  # writes past the limit fail with EFBIG instead of killing us
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return preexec


def _run_limited(tmp_path: Path, *flags: str, limit: int = 1_000_000, threads: bool = True):
    env = {**os.environ, "ARM_TESTBED_WRITER_THREADS": "1" if threads else "0"}
    return subprocess.run(
        [sys.executable, "-m", "arm_testbed.cli", "run", "--duration", "4", "--no-figure",
         "--out", str(tmp_path), "--name", "f", *flags],
        cwd=paths.ROOT, capture_output=True, text=True, timeout=300,
        preexec_fn=_file_size_limit(limit), env=env)


@pytest.mark.parametrize("threads", [True, False], ids=["writer-threads", "episode-thread"])
def test_full_disk_while_writing_the_mcap(tmp_path, capsys, threads):
    r = _run_limited(tmp_path, threads=threads)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 1 and len(lines) == 1, r.stderr
    assert "f.mcap.part" in lines[0] and "EFBIG" in lines[0] and "Traceback" not in r.stderr
    assert not (tmp_path / "f.mcap").exists()
    part = tmp_path / "f.mcap.part"
    assert part.stat().st_size < 1_000_000  # cut back to the last complete chunk
    rc = main(["replay", str(part), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 1 and not out["complete"] and out["ticks"] == 1000  # the first second


@pytest.mark.parametrize("attempt", [1, 2, 3])
def test_full_disk_while_writing_the_rrd(tmp_path, attempt):
    """Rerun's Rust sink reports the failed write only at flush: the run says so in one
    line naming the .rrd.part, exit 1. Three attempts: about one run in eight used to hang in
    Rerun's disconnect after its file writer stopped (rerun_log.DISCONNECT_LIMIT_S)."""
    r = _run_limited(tmp_path, "--no-mcap")
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 1 and len(lines) == 1, r.stderr
    assert "f.rrd.part" in lines[0] and "Traceback" not in r.stderr
    assert not (tmp_path / "f.rrd").exists()


def test_a_call_that_never_returns_is_left_behind():
    """interrupt.call_bounded: a library call that waits for ever (Rerun's disconnect after a
    failed write) is waited for at most its limit and left on a daemon thread; a call that
    returns is waited for, and what it raises is raised in the caller."""
    import threading

    from arm_testbed.interrupt import call_bounded

    never = threading.Event()
    assert call_bounded(never.wait, 0.2, "stuck") is False  # returned, though the call did not
    stuck = [t for t in threading.enumerate() if t.name == "stuck"]
    assert stuck and all(t.daemon for t in stuck)  # it cannot hold the process up
    never.set()
    done = []
    assert call_bounded(lambda: done.append(1), 5.0, "quick") is True and done == [1]

    def fails():
        raise OSError("EFBIG")

    with pytest.raises(OSError, match="EFBIG"):
        call_bounded(fails, 5.0, "fails")


def test_full_disk_while_replay_writes_an_rrd(short_log, tmp_path):
    r = subprocess.run([sys.executable, "-m", "arm_testbed.cli", "replay", str(short_log),
                        "--rrd", str(tmp_path / "r.rrd")], cwd=paths.ROOT, capture_output=True,
                       text=True, timeout=300, preexec_fn=_file_size_limit(100_000))
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 1 and len(lines) == 1, r.stderr
    assert "r.rrd" in lines[0] and "Traceback" not in r.stderr
    assert not (tmp_path / "r.rrd").exists()


@pytest.mark.parametrize("where", ["proc", "under_a_file"])
def test_out_folder_that_cannot_be_written(where, tmp_path, capsys):
    if where == "proc":
        out = Path("/proc/arm-testbed-nowhere")
    else:
        (tmp_path / "file").write_text("x")
        out = tmp_path / "file" / "logs"
    rc = main(["run", "--duration", "0.01", "--out", str(out), "--no-figure"])
    err = capsys.readouterr().err
    assert rc == 1 and len(err.strip().splitlines()) == 1, err
    assert str(out) in err and "Traceback" not in err


def test_a_signal_during_an_extension_import_is_the_signal_not_an_import_error():
    """A signal that lands in a C extension's initialisation (matplotlib's Agg backend, seen in
    a `run` stopped while drawing the figure) surfaces as ``ImportError: initialization failed``
    raised from the Interrupted: the CLI answers the signal (its exit code), and any other
    error is re-raised as it was."""
    import pytest

    from arm_testbed import cli, interrupt

    sig = interrupt.Interrupted(signal.SIGTERM, "drawing the figure")
    try:
        try:
            raise sig
        except interrupt.Interrupted as exc:
            raise ImportError("initialization failed") from exc
    except ImportError as wrapped:
        assert cli._signal_cause(wrapped) is sig
    other = ValueError("not a signal")
    with pytest.raises(ValueError, match="not a signal"):
        cli._signal_cause(other)
