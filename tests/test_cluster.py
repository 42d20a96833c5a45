"""Sweeps on Dask distributed (arm_testbed.sim.cluster): the same statistics as the local
sweep, bit for bit, on an in-process cluster, on `--cluster local:2` and on a hand-started
`dask scheduler` + two `dask worker` processes on 127.0.0.1 with one worker SIGKILLed mid-sweep;
idempotent task names; workers with other code refused; unreachable scheduler, missing
jobqueue extra; SIGINT with partial statistics and the started cluster closed; no Dask import
without --cluster. Short horizons (2 s episodes, units of 3) keep the file near a minute."""

from __future__ import annotations

import dataclasses
import json
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
from distributed import Client, LocalCluster

from arm_testbed import paths
from arm_testbed.cli import main
from arm_testbed.commands.runner import load_setup
from arm_testbed.errors import InputError
from arm_testbed.sim import cluster
from arm_testbed.sim.montecarlo import Merger, make_spec, run_unit, run_unit_on, sweep

#: A small sweep with several units; the L2 zero-start rows ride in units 0 and 1.
KW = dict(episodes=10, seed=5, duration_s=2.0, l2_episodes=4, unit_episodes=3)
#: Eight units, so that units are still running when the first result is in.
KILL_KW = dict(episodes=16, seed=7, duration_s=2.0, l2_episodes=2, unit_episodes=2)
#: Everything of the CLI's JSON that is not a statistic of the episodes.
NOT_STATS = {"wall_s", "png", "cluster"}


@pytest.fixture(scope="module")
def local():
    return sweep("example2", None, {}, workers=1, **KW)


def same_statistics(a, b) -> None:
    assert a.summary() == b.summary()
    for name in ("t_grid", "ms_mean", "ms_lo", "ms_hi", "x_final", "saturation", "l2_gain",
                 "left_certified"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_units_merge_in_batch_order_whatever_order_they_arrive(local):
    sc, params = load_setup("example2", None, {})
    spec = make_spec(sc, params, {}, **{k: v for k, v in KW.items()})
    units = [run_unit_on(sc, params, spec, b) for b in range(spec.n_units)]
    assert spec.n_units == 4 and [u.done for u in units] == [3, 3, 3, 1]
    assert np.isfinite([units[0].l2_gain + units[1].l2_gain[:1]]).all()  # 4 L2 runs
    assert np.isnan(units[1].l2_gain[1:] + units[2].l2_gain).all()
    random.Random(0).shuffle(units)
    m = Merger(spec)
    for u in units:
        m.add(u)
    same_statistics(m.result(), local)
    # rebuilt from the spec's bytes alone (as a worker does): the same unit, bit for bit
    again = run_unit(spec, 2)
    twice = next(u for u in units if u.batch == 2)
    np.testing.assert_array_equal(again.sum_x2, twice.sum_x2)
    assert again.x_final == twice.x_final and again.saturation == twice.saturation


def test_task_names_identify_the_sweep_and_batch():
    sc, params = load_setup("example2", None, {})
    a = make_spec(sc, params, {}, **KW)
    b = make_spec(sc, params, {}, **KW)
    c = make_spec(sc, params, {}, **{**KW, "seed": 6})
    d = make_spec(sc, params, {"kind": "sf"}, **KW)
    assert a.sha256 == b.sha256 and cluster.unit_key(a, 1) == cluster.unit_key(b, 1)
    assert len({cluster.unit_key(a, i) for i in range(a.n_units)}) == a.n_units
    assert len({a.sha256, c.sha256, d.sha256}) == 3


def test_in_process_cluster_equals_local_and_resubmission_is_idempotent(local):
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                      dashboard_address="127.0.0.1:0") as lc, Client(lc) as client:
        seen = []
        a = sweep("example2", None, {}, client=client, progress=seen.append, **KW)
        same_statistics(a, local)
        assert sum(seen) == KW["episodes"] and len(seen) == 4  # one tick per unit
        # the same sweep submitted twice at once: the same tasks (keys), computed once each
        sc, params = load_setup("example2", None, {})
        spec = make_spec(sc, params, {}, **KW)
        f1 = client.submit(cluster._unit_task, spec, 0, "no-stop", key=cluster.unit_key(spec, 0))
        f2 = client.submit(cluster._unit_task, spec, 0, "no-stop", key=cluster.unit_key(spec, 0))
        assert f1.key == f2.key and f1.result() is f2.result()
        assert len(client.who_has([f1])[f1.key]) == 1
        del f1, f2
        # a worker whose code differs from the client's (one that joined after the check)
        # refuses the unit in the task itself
        other = dataclasses.replace(spec, code=(("arm_testbed", "0.0.0-other"),))
        f3 = client.submit(cluster._unit_task, other, 0, "no-stop", key="arm-testbed-unit-other")
        with pytest.raises(cluster.WorkerMismatch, match="the client has arm_testbed 0.0.0-other"):
            f3.result()
        del f3
        # the client is left open for the caller
        assert client.status == "running"


def test_a_worker_whose_platform_could_change_results_is_refused():
    """The result fields of the platform (platform_fingerprint.RESULT_FIELDS: machine, libc and
    the numerical packages' versions) travel in the spec; a worker that differs in one is
    refused before the sweep (check_workers) and in the task (a worker that joined later). The
    CPU model and its ISA features are not result fields: a worker may differ in them."""
    import platform

    from arm_testbed.platform_fingerprint import RESULT_FIELDS, fingerprint, result_fields

    sc, params = load_setup("example2", None, {})
    spec = make_spec(sc, params, {}, **KW)
    assert dict(spec.platform) == result_fields(fingerprint())
    assert set(dict(spec.platform)) == set(RESULT_FIELDS)
    theirs = {**fingerprint(), "cpu_model": "Other CPU", "numba_cpu_features": "+sse2"}
    assert cluster.platform_mismatch(spec, theirs) == ""
    other = dataclasses.replace(spec, platform=tuple(sorted(
        {**dict(spec.platform), "machine": "other-isa", "libc": "glibc 0.1"}.items())))
    assert other.sha256 != spec.sha256
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                      dashboard_address="127.0.0.1:0") as lc, Client(lc) as client:
        assert cluster.check_workers(client, spec, "local:1") == 1
        with pytest.raises(InputError, match=(
                f"platform could change the results \\(machine worker '{platform.machine()}', "
                "client 'other-isa'; libc worker")):
            cluster.check_workers(client, other, "local:1")
        f = client.submit(cluster._unit_task, other, 0, "no-stop", key="arm-testbed-unit-platform")
        with pytest.raises(cluster.WorkerMismatch, match="platform could change the results: machine"):
            f.result()
        del f


def test_no_cluster_flag_does_not_import_dask(tmp_path):
    code = ("import sys; from arm_testbed.cli import main; "
            f"rc = main(['sweep', '--episodes', '2', '--duration', '0.5', '--out', {str(tmp_path)!r},"
            " '--json']); "
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')); "
            "print('DASK', bad, file=sys.stderr); sys.exit(rc or (3 if bad else 0))")
    p = subprocess.run([sys.executable, "-c", code], cwd=paths.ROOT, capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "DASK []" in p.stderr


def test_unreachable_scheduler_is_one_line_and_exit_2_within_the_timeout(tmp_path, capsys):
    addr = f"tcp://127.0.0.1:{_free_port()}"
    t0 = time.monotonic()
    rc = main(["sweep", "--episodes", "2", "--duration", "0.5", "--out", str(tmp_path),
               "--cluster", addr, "--connect-timeout", "1"])
    waited = time.monotonic() - t0
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "\n" not in err and addr in err and "within 1 s" in err, err
    assert waited < 1 + 8  # the timeout, plus loading the scenario and the gain check
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("arg, words", [
    ("slurm", "jobqueue"), ("pbs", "jobqueue"), ("local:0", "positive"), ("udp:x", "not local:N")])
def test_bad_cluster_targets(tmp_path, capsys, monkeypatch, arg, words):
    monkeypatch.setitem(sys.modules, "dask_jobqueue", None)  # the extra not installed
    rc = main(["sweep", "--episodes", "2", "--duration", "0.5", "--out", str(tmp_path),
               "--cluster", arg])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "\n" not in err and words in err and "--cluster" in err, err


def test_flag_without_address_reads_dask_scheduler_address(tmp_path, capsys, monkeypatch):
    addr = f"tcp://127.0.0.1:{_free_port()}"
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", addr)
    rc = main(["sweep", "--episodes", "2", "--duration", "0.5", "--out", str(tmp_path),
               "--cluster", "--connect-timeout", "1"])
    assert rc == 2 and addr in capsys.readouterr().err


def _cmdline(proc: psutil.Process) -> str:
    try:
        return " ".join(proc.cmdline())
    except psutil.Error:  # gone between the listing and the read
        return ""


def _dead(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def _start(argv: list[str], env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen(argv, cwd=paths.ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env={**os.environ, **(env or {})})


def _stop_all(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            p.kill()


def _worker(scheduler_file: Path, prelude: str = "") -> list[str]:
    """`dask worker` (one thread); ``prelude`` runs first, in the worker's own process (then
    without a nanny, so that the worker is that process)."""
    cli = ["worker", "--scheduler-file", str(scheduler_file), "--nthreads", "1",
           "--host", "127.0.0.1", "--no-dashboard"]
    if not prelude:
        return [sys.executable, "-m", "dask", *cli]
    cli.append("--no-nanny")
    code = f"{prelude}; import sys; from dask.cli import run_cli; sys.argv = ['dask'] + {cli!r}; run_cli()"
    return [sys.executable, "-c", code]


@pytest.fixture
def scheduler(tmp_path):
    """A hand-started `dask scheduler` on 127.0.0.1 (as the README's recipe)."""
    f = tmp_path / "scheduler.json"
    proc = _start([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port",
                   "0", "--no-dashboard", "--scheduler-file", str(f)])
    procs = [proc]
    for _ in range(300):
        if f.exists() and f.stat().st_size:
            break
        time.sleep(0.1)
    yield f, json.loads(f.read_text())["address"], procs
    _stop_all(procs[::-1])


def _units_finished():
    """A function for the scheduler (a closure, so sent by value): per unit (its key's batch
    suffix), how many times a computation of it finished."""

    def count(dask_scheduler) -> dict[str, int]:
        out: dict[str, int] = {}
        for t in dask_scheduler.transition_log:
            if str(t.key).startswith("arm-testbed-unit-") and t.finish == "memory":
                b = str(t.key)[str(t.key).rindex("-"):]
                out[b] = out.get(b, 0) + 1
        return out

    return count


def test_hand_started_scheduler_two_workers_one_killed_mid_sweep(scheduler):
    f, addr, procs = scheduler
    procs += [_start(_worker(f)), _start(_worker(f))]
    with Client(addr, timeout=30) as watcher:
        watcher.wait_for_workers(2, timeout=60)
        pids = watcher.run(os.getpid)
        first_unit_in, killed = threading.Event(), []

        def kill_a_busy_worker() -> None:  # mid-sweep: a unit is done and another is running
            first_unit_in.wait(timeout=120)
            while not killed and first_unit_in.is_set():
                busy = [w for w, keys in watcher.processing().items() if keys and w in pids]
                if busy:
                    os.kill(pids[busy[0]], signal.SIGKILL)
                    killed.append(pids[busy[0]])
                time.sleep(0.05)

        killer = threading.Thread(target=kill_a_busy_worker)
        killer.start()
        try:
            res = sweep("example2", None, {}, cluster=addr,
                        progress=lambda _done: first_unit_in.set(), **KILL_KW)
        finally:
            first_unit_in.clear()
            killer.join()
        assert killed and _dead(killed[0])
        same_statistics(res, sweep("example2", None, {}, workers=1, **KILL_KW))
        # the killed worker's running unit ran again; results are fetched and released on
        # arrival, so the dead worker held at most one finished result in transit
        finished = watcher.run_on_scheduler(_units_finished())
        assert sorted(finished) == [f"-{b}" for b in range(8)]
        assert sum(finished.values()) <= 8 + 1, finished
        # the nanny restarted the killed worker: still two, one with a new process
        watcher.wait_for_workers(2, timeout=60)
        assert killed[0] not in watcher.run(os.getpid).values()


def test_workers_with_other_code_or_without_the_project_are_refused(scheduler):
    f, addr, procs = scheduler
    for prelude, words in (
            ("import arm_testbed; arm_testbed.__version__ = '0.0.0-other'", "0.0.0-other"),
            ("import sys; sys.modules['arm_testbed'] = None", "cannot import arm_testbed")):
        w = _start(_worker(f, prelude))
        procs.append(w)
        with Client(addr, timeout=30) as client:
            client.wait_for_workers(1, timeout=60)
            with pytest.raises(InputError, match="refused") as exc:
                sweep("example2", None, {}, client=client, **{**KW, "episodes": 2})
            assert words in str(exc.value) and "this client has" in str(exc.value)
            _stop_all([w])
            while client.scheduler_info(n_workers=-1)["workers"]:
                time.sleep(0.1)


def test_stop_returns_the_running_units_partial_statistics_within_a_second(local):
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                      dashboard_address="127.0.0.1:0") as lc, Client(lc) as client:
        flag = {"at": None}
        threading.Timer(3.0, lambda: flag.update(at=time.monotonic())).start()
        res = sweep("example2", None, {}, client=client, stop=lambda: flag["at"] is not None,
                    **{**KW, "duration_s": 600.0})
        returned = time.monotonic() - flag["at"]
    s = res.summary()
    assert s["interrupted"] is True and s["episodes"] == 0
    assert 0 < s["ms_covers_until_s"] < 600 and s["ms_bound"] > 0  # 2 units' partial sums
    assert returned < cluster.GRACE_S + 1.0


def test_sigint_on_local_cluster_exits_130_and_closes_it(tmp_path):
    # 2 units of 2 × 6000 s: minutes of work even on a fast machine, so the signal always lands
    # while the units run (with 600 s a fast CI machine finished the sweep before the signal)
    proc = subprocess.Popen(
        [sys.executable, "-m", "arm_testbed.cli", "sweep", "--episodes", "4", "--duration",
         "6000", "--unit-episodes", "2", "--cluster", "local:2", "--out", str(tmp_path),
         "--json"], cwd=paths.ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        me = psutil.Process(proc.pid)
        workers, spawned = [], []
        for _ in range(600):  # the LocalCluster's 2 worker processes are up (each nanny lives
            # in this process and spawns one; multiprocessing's resource tracker is a 3rd child)
            workers = [c for c in me.children(recursive=True) if "python" in c.name().lower()]
            spawned = [c for c in workers if "spawn_main" in _cmdline(c)]
            if len(spawned) >= 2:
                break
            time.sleep(0.1)
        assert len(spawned) == 2, [_cmdline(c) for c in workers]
        time.sleep(6.0)  # the workers import the project and start their units
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err, err
    s = json.loads(out)
    assert s["interrupted"] is True and s["cluster"] == "local:2"
    if "ms_covers_until_s" in s:  # the running units had begun their ticks: partial sums
        assert 0 < s["ms_covers_until_s"] < 6000
    else:  # stopped before a unit's first block came back: the one-object "no statistics" form
        assert s["episodes"] == 0 and s["episodes_requested"] == 4
    time.sleep(1.0)
    assert all(_dead(w.pid) for w in workers)  # the cluster is gone


def _distributed_log_level() -> int:
    import logging

    return logging.getLogger("distributed.batched").getEffectiveLevel()


def test_local_cluster_workers_log_errors_only():
    """A worker whose scheduler went away on a stop logs "Batched Comm Closed" with its
    traceback at INFO: the started workers' distributed loggers are at ERROR, so a stopped
    sweep's stderr is its own one line (the nanny's silence_logs alone leaves them at INFO)."""
    import logging

    conn = cluster.connect("local:1")
    try:
        assert conn.client.submit(_distributed_log_level, pure=False).result(timeout=60) \
            >= logging.ERROR
    finally:
        conn.close()


def test_ode_backend_units_on_an_in_process_cluster_equal_the_local_sweep():
    kw = dict(episodes=2, seed=3, duration_s=0.5, unit_episodes=1)
    a = sweep("example1", None, {}, workers=1, **kw)  # local: the same units in this process
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                      dashboard_address="127.0.0.1:0") as lc, Client(lc) as client:
        b = sweep("example1", None, {}, client=client, **kw)
    assert a.summary()["engine"] == "episodes" and a.summary()["work_units"] == 2
    same_statistics(a, b)


def test_spec_rebuilds_absolute_and_parent_relative_paths_from_content(tmp_path):
    """The scenario's files travel as bytes: an absolute MJCF path and a "../../" mode-table
    path are rebuilt in the worker's temporary folder, and the unit's numbers are the same."""
    (tmp_path / "m").mkdir()
    (tmp_path / "scen" / "sub").mkdir(parents=True)
    mjcf = tmp_path / "m" / "arm.xml"
    mjcf.write_bytes((paths.MODELS / "single_link_arm.xml").read_bytes())
    (tmp_path / "m" / "table.toml").write_bytes((paths.MODELS / "single_link_arm.toml").read_bytes())
    text = (paths.SCENARIOS / "example2.toml").read_text()
    text = text.replace('"models/single_link_arm.xml"', f'"{mjcf}"')
    text = text.replace('"models/single_link_arm.toml"', '"../../m/table.toml"')
    text = text.replace('"controllers/example2_thm4.toml"',
                        f'"{paths.CONTROLLERS / "example2_thm4.toml"}"')
    scn = tmp_path / "scen" / "sub" / "mine.toml"
    scn.write_text(text)
    sc, params = load_setup(str(scn), None, {})
    spec = make_spec(sc, params, {}, episodes=2, seed=1, duration_s=0.5, l2_episodes=1)
    here = run_unit_on(sc, params, spec, 0)
    mjcf.unlink()  # the worker needs none of the client's files
    there = run_unit(spec, 0)
    np.testing.assert_array_equal(here.sum_x2, there.sum_x2)
    assert here.x_final == there.x_final
    np.testing.assert_array_equal(here.l2_gain, there.l2_gain)  # NaN past the L2 episodes
