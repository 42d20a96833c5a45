"""Uncertainty a scenario can pose: the load torque at the joint (``[disturbance] load``, column
``d_load``) and the stochastic signal kinds (model/stochastic.py), on the real MuJoCo arm, the
ODE reference, the MCAP log and ``replay --verify``."""

from __future__ import annotations

import contextlib
import io
import json
import math

import numpy as np
import pytest

from arm_testbed.cli import main
from arm_testbed.control.params import load_controller
from arm_testbed.model import scenario
from arm_testbed.model.disturbance import Signal
from arm_testbed.model.stochastic import sample
from arm_testbed.sim.episode import run_episode
from tests.conftest import ROOT

T = 0.001  # the control period of the statistics (s)
N = 200_000  # ticks of each long sample (200 s)


def _autocorr(v: np.ndarray, lag: int) -> float:
    a = v - v.mean()
    return float(np.dot(a[:-lag], a[lag:]) / np.dot(a, a))


# -- each kind's statistics over a long sample -------------------------------------------------
def test_white_noise_statistics():
    """std 0.5 held one period: mean 0, variance 0.25, uncorrelated; held 5 periods: constant
    over each hold, lag-1 autocorrelation 1 − 1/5."""
    v = sample(Signal("white_noise", amplitude=0.5), T, N, np.random.default_rng(1))
    assert abs(v.mean()) < 4 * 0.5 / math.sqrt(N)
    assert abs(v.var() / 0.25 - 1) < 0.02
    assert abs(_autocorr(v, 1)) < 0.01
    h = sample(Signal("white_noise", amplitude=0.5, hold_s=0.005), T, N, np.random.default_rng(2))
    assert np.all(h.reshape(-1, 5) == h.reshape(-1, 5)[:, :1])
    assert abs(_autocorr(h, 1) - 0.8) < 0.02
    assert abs(_autocorr(h, 5)) < 0.02
    assert abs(h.var() / 0.25 - 1) < 0.05


def test_colored_noise_statistics():
    """Gauss–Markov std 0.3, τ = 20 ms: stationary variance 0.09 from the first tick, lag-τ
    autocorrelation e^(−1), lag-2τ e^(−2) (exact discretisation)."""
    tau = 0.02
    v = sample(Signal("colored_noise", amplitude=0.3, time_constant_s=tau), T, N,
               np.random.default_rng(3))
    assert abs(v.mean()) < 0.02
    assert abs(v.var() / 0.09 - 1) < 0.08
    assert abs(_autocorr(v, 20) - math.exp(-1)) < 0.03
    assert abs(_autocorr(v, 40) - math.exp(-2)) < 0.03
    # the first sample is already stationary: over many short runs Var v_0 = std²
    first = np.array([sample(Signal("colored_noise", amplitude=0.3, time_constant_s=tau), T, 1,
                             np.random.default_rng(s))[0] for s in range(2000)])
    assert abs(first.var() / 0.09 - 1) < 0.1


def test_random_walk_statistics():
    """σ = 0.5/√s: W_0 = 0, increments of variance σ² T, uncorrelated; with a bound the walk
    stays in [−bound, bound] and spreads over it."""
    sig = 0.5
    w = sample(Signal("random_walk", amplitude=sig), T, N, np.random.default_rng(4))
    assert w[0] == 0.0
    inc = np.diff(w)
    assert abs(inc.var() / (sig * sig * T) - 1) < 0.02
    assert abs(_autocorr(inc, 1)) < 0.01
    b = sample(Signal("random_walk", amplitude=sig, walk_bound=0.2), T, N,
               np.random.default_rng(5))
    assert np.max(np.abs(b)) <= 0.2
    assert np.max(b) > 0.18 and np.min(b) < -0.18
    # reflected Brownian motion on an interval is uniform there in the long run
    assert abs(b.var() / (0.4 ** 2 / 12) - 1) < 0.3


def test_random_steps_statistics():
    """Rate 5/s over 200 s: about 1000 level changes (Poisson: ±10 %), levels uniform in
    [−0.7, 0.7] (mean 0, variance A²/3), 0 before the first arrival."""
    v = sample(Signal("random_steps", amplitude=0.7, rate_per_s=5.0), T, N,
               np.random.default_rng(6))
    assert v[0] == 0.0
    changes = np.count_nonzero(np.diff(v))
    assert abs(changes / (5.0 * N * T) - 1) < 0.1
    levels = v[1:][np.diff(v) != 0]
    assert np.max(np.abs(levels)) <= 0.7
    assert abs(levels.mean()) < 0.05
    assert abs(levels.var() / (0.7 ** 2 / 3) - 1) < 0.1


def test_random_pulses_statistics():
    """Rate 2/s, width 50 ms: on a fraction 1 − e^(−λw) of the time (an arrival in the last w),
    with amplitudes in [−0.4, 0.4]; about λ·t pulses start."""
    v = sample(Signal("random_pulses", amplitude=0.4, rate_per_s=2.0, width_s=0.05), T, N,
               np.random.default_rng(7))
    on = v != 0.0
    want = 1 - math.exp(-2.0 * 0.05)
    assert abs(on.mean() / want - 1) < 0.1
    assert np.max(np.abs(v)) <= 0.4
    starts = np.count_nonzero(on[1:] & ~on[:-1])
    assert abs(starts / (2.0 * N * T) - 1) < 0.15


def test_block_size_does_not_change_the_draws():
    """The draws are one row per tick: any split into blocks gives the same bits."""
    s = Signal("random_pulses", amplitude=0.4, rate_per_s=40.0, width_s=0.01)
    a = sample(s, T, 5000, np.random.default_rng(8), block_ticks=5000)
    b = sample(s, T, 5000, np.random.default_rng(8), block_ticks=7)
    assert a.tobytes() == b.tobytes()


# -- episodes ---------------------------------------------------------------------------------
def scenario_file(tmp_path, disturbance: str, extra: str = "", name: str = "unc"):
    """A copy of example2_uncertain with its [disturbance] lines replaced (absolute paths)."""
    text = (ROOT / "scenarios/example2_uncertain.toml").read_text()
    head, _ = text.split("[disturbance]")
    head = head.replace('"models/', f'"{ROOT}/models/').replace('"controllers/',
                                                               f'"{ROOT}/controllers/')
    head = head.replace('name = "example2_uncertain"', f'name = "{name}"')
    p = tmp_path / f"{name}.toml"
    p.write_text(head + "[disturbance]\n" + disturbance + "\n" + extra)
    return p


STOCHASTIC = """d2 = { kind = "colored_noise", std = 0.05, time_constant_s = 0.2 }
F = { kind = "random_steps", amplitude = 0.8, rate_per_s = 2.0 }
load = { kind = "random_pulses", amplitude = 0.5, rate_per_s = 3.0, width_s = 0.1 }
"""
NOISY = """[sensing]
pos_noise = { kind = "white_noise", std = 0.001, hold_s = 0.002 }
vel_noise_std_rad_s = 0.01
"""


def _episode(path, seed, duration=2.0, **kw):
    sc = scenario.load(path)
    params = load_controller(sc.controller_path, sc.system, sc.physics_dt_s)
    return run_episode(sc, params, seed=seed, duration_s=duration, keep_columns=True, **kw)


def test_one_seed_gives_the_same_bits_another_seed_others(tmp_path):
    """Stochastic F, d2, load and sensor noise: the same seed, bit-identical columns (also with
    another block size); another seed, other draws."""
    p = scenario_file(tmp_path, STOCHASTIC, NOISY)
    a = _episode(p, 3).columns
    b = _episode(p, 3, block_s=0.37).columns
    c = _episode(p, 4).columns
    assert set(a) == set(b)
    for k in a:
        assert a[k].tobytes() == b[k].tobytes(), k
    for k in ("d_load", "d2", "F", "x", "y"):
        assert a[k].tobytes() != c[k].tobytes(), k
    for k in ("d_load", "F"):
        assert np.count_nonzero(np.diff(a[k])) > 0, k
    assert np.max(np.abs(a["d_load"])) <= 0.5 and np.max(np.abs(a["F"])) <= 0.8
    # the angle's noise is the white-noise signal (held 2 ticks), the velocity's the Gaussian one
    e = a["y"][:, 0] - a["x"][:, 0]
    np.testing.assert_allclose(e[0::2], e[1::2], rtol=0, atol=1e-12)  # (q + v) − q, rounded
    assert 0.0005 < e.std() < 0.002
    assert np.count_nonzero(a["y"][:, 1] - a["x"][:, 1]) > 0


def test_the_load_torque_reaches_the_joint_and_nothing_else(tmp_path):
    """A constant load: logged as d_load, the arm moves otherwise than without it, the matched
    disturbance the controller estimates (d0, f) is unchanged at the first tick; the MuJoCo arm
    and the ODE reference agree with the load applied."""
    from arm_testbed.plant.ode import OdePlant

    base = "d2 = \"zero\"\nF = \"zero\"\nf = \"x1_sin_x2\"\n"
    p0 = scenario_file(tmp_path, base, name="noload")
    p1 = scenario_file(tmp_path, base + "load = { kind = \"constant\", value = 0.3 }\n",
                       name="load")
    a, b = _episode(p0, 1, 1.0).columns, _episode(p1, 1, 1.0).columns
    assert np.all(a["d_load"] == 0.0) and np.all(b["d_load"] == 0.3)
    assert a["x"][0].tobytes() == b["x"][0].tobytes()
    assert a["d0"][0] == b["d0"][0] and a["f"][0] == b["f"][0]
    assert np.max(np.abs(a["x"] - b["x"])) > 1e-3
    sc = scenario.load(p1)
    params = load_controller(sc.controller_path, sc.system, sc.physics_dt_s)
    ode = run_episode(sc, params, seed=1, duration_s=1.0, plant=OdePlant(sc),
                      keep_columns=True).columns
    assert np.all(ode["d_load"] == 0.3)
    np.testing.assert_allclose(ode["x"], b["x"], atol=2e-4)


def test_ode_reference_draws_the_stochastic_signals_like_the_arm(tmp_path):
    """On the ODE reference the stochastic signals are drawn in the same order from the same
    seed: the logged d2, F and d_load equal the MuJoCo arm's bit for bit, and the states agree."""
    from arm_testbed.plant.ode import OdePlant

    p = scenario_file(tmp_path, STOCHASTIC)
    sc = scenario.load(p)
    params = load_controller(sc.controller_path, sc.system, sc.physics_dt_s)
    arm = run_episode(sc, params, seed=2, duration_s=1.0, keep_columns=True).columns
    ode = run_episode(sc, params, seed=2, duration_s=1.0, plant=OdePlant(sc),
                      keep_columns=True).columns
    for k in ("d2", "F", "d_load"):
        assert arm[k].tobytes() == ode[k].tobytes(), k
    np.testing.assert_allclose(ode["x"], arm["x"], atol=5e-4)


def _cli(args):
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = main(args)
    return rc, out.getvalue()


def test_replay_verify_reproduces_a_run_with_a_stochastic_load(tmp_path):
    """The log carries d_load on /disturbance/load; replay reads it back bit for bit and
    `replay --verify` re-draws every stochastic signal identically."""
    from arm_testbed.telemetry.mcap_read import read_log

    p = scenario_file(tmp_path, STOCHASTIC, NOISY)
    rc, out = _cli(["run", "--scenario", str(p), "--seed", "9", "--duration", "2.5", "--out",
                    str(tmp_path), "--name", "r", "--no-rrd", "--no-figure", "--json"])
    assert rc == 0
    summary = json.loads(out)
    ran = _episode(p, 9, 2.5).columns
    assert summary["d_load_rms"] == pytest.approx(float(np.sqrt(np.mean(ran["d_load"] ** 2))))
    assert summary["d_load_rms"] > 0
    log = read_log(tmp_path / "r.mcap")
    assert "/disturbance/load" in log.topic_counts
    assert log.columns["d_load"].tobytes() == ran["d_load"].tobytes()
    rc, out = _cli(["replay", str(tmp_path / "r.mcap"), "--verify", "--json"])
    verdict = json.loads(out)["verify"]
    assert rc == 0 and verdict["outcome"] == "identical", verdict
    assert verdict["compared_ticks"] == 2500


def test_a_run_without_a_load_logs_no_load_topic(tmp_path):
    """`d_load_rms` is 0 and the log has no /disturbance/load (its bytes are as before)."""
    from arm_testbed.telemetry.mcap_read import read_log

    rc, out = _cli(["run", "--duration", "0.5", "--out", str(tmp_path), "--name", "z",
                    "--no-rrd", "--no-figure", "--json"])
    assert rc == 0 and json.loads(out)["d_load_rms"] == 0.0
    log = read_log(tmp_path / "z.mcap")
    assert "/disturbance/load" not in log.topic_counts
    assert np.all(log.columns["d_load"] == 0.0)


def test_example2_uncertain_runs(tmp_path):
    rc, out = _cli(["run", "--scenario", "example2_uncertain", "--duration", "2", "--out",
                    str(tmp_path), "--name", "u", "--no-rrd", "--no-figure", "--json"])
    s = json.loads(out)
    assert rc == 0 and s["status"] == "ok" and s["scenario"] == "example2_uncertain"
    assert 0.05 < s["d_load_rms"] < 0.5  # std 0.2 N·m, correlated over 0.5 s: 2 s is short


# -- bad input ----------------------------------------------------------------------------------
BAD = [
    ("negative-std", 'load = { kind = "white_noise", std = -0.1 }', "disturbance.load.std"),
    ("zero-time-constant", 'load = { kind = "colored_noise", std = 0.1, time_constant_s = 0 }',
     "disturbance.load.time_constant_s"),
    ("unknown-key", 'load = { kind = "random_steps", amplitude = 0.1, rate_per_s = 1, widht_s = 1 }',
     "disturbance.load.widht_s"),
    ("zero-rate", 'load = { kind = "random_pulses", amplitude = 0.1, rate_per_s = 0, width_s = 1 }',
     "disturbance.load.rate_per_s"),
    ("walk-bound-negative", 'd2 = { kind = "random_walk", std_per_sqrt_s = 0.1, bound = -1 }',
     "disturbance.d2.bound"),
    ("F-unbounded", 'F = { kind = "white_noise", std = 0.1 }', "disturbance.F.kind"),
    ("F-walk-too-wide", 'F = { kind = "random_walk", std_per_sqrt_s = 0.1, bound = 2 }',
     "disturbance.F.bound"),
    ("load-kind", 'load = { kind = "brownian", std = 0.1 }', "disturbance.load.kind"),
    ("load-type", "load = 3", "disturbance.load"),
]


@pytest.mark.parametrize("line,key", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_stochastic_parameters_exit_2_with_one_line(tmp_path, capsys, line, key):
    p = scenario_file(tmp_path, line)
    rc = main(["run", "--scenario", str(p), "--duration", "0.1", "--out", str(tmp_path / "o"),
               "--no-rrd", "--no-figure"])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert "unc.toml" in err and key in err, err
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_bad_sensor_noise_signal(tmp_path, capsys):
    p = scenario_file(tmp_path, "", "[sensing]\npos_noise_std_rad = 0.01\n"
                      'pos_noise = { kind = "white_noise", std = 0.01 }\n')
    rc = main(["run", "--scenario", str(p), "--duration", "0.1", "--out", str(tmp_path / "o"),
               "--no-rrd", "--no-figure"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "sensing.pos_noise" in err and len(err.splitlines()) == 1, err


# -- disturbance plug-ins -------------------------------------------------------------------------
PLUGINS = ROOT / "tests/load_plugins.py"


def test_disturbance_plugin_applies_its_torque_and_is_recorded(tmp_path):
    """`run --disturbance file.py:Class`: the torque (on the true state, once per tick) is
    d_load, the plant moves otherwise, the spec and SHA-256 are in the JSON and the log; the
    same seed repeats the run bit for bit."""
    import hashlib

    from arm_testbed.plant.disturbance_plugin import load_disturbance
    from arm_testbed.telemetry.mcap_read import read_log

    params = tmp_path / "p.toml"
    params.write_text("[params]\nc = 0.3\noffset_std = 0.1\n")
    rc, out = _cli(["run", "--duration", "1", "--seed", "5", "--out", str(tmp_path), "--name",
                    "d", "--no-rrd", "--no-figure", "--json", "--disturbance",
                    f"{PLUGINS}:Viscous", "--disturbance-params", str(params)])
    assert rc == 0
    s = json.loads(out)
    sha = hashlib.sha256(PLUGINS.read_bytes()).hexdigest()
    assert s["disturbance"]["sha256"] == sha and s["disturbance"]["kwargs"] == {
        "c": 0.3, "offset_std": 0.1}
    log = read_log(tmp_path / "d.mcap")
    assert log.run_info["disturbance"]["sha256"] == sha
    d = log.columns["d_load"]
    offset = float(np.random.default_rng(5).normal(0.0, 0.1))
    want = -0.3 * log.columns["x"][:, 1] + offset
    assert d.tobytes() == want.tobytes()
    assert s["d_load_rms"] == pytest.approx(float(np.sqrt(np.mean(d ** 2))))
    sc = scenario.load("example2")
    params_ = load_controller(sc.controller_path, sc.system, sc.physics_dt_s)
    spec = load_disturbance(f"{PLUGINS}:Viscous", params)
    a = run_episode(sc, params_, seed=5, duration_s=1.0, keep_columns=True, disturbance=spec)
    b = run_episode(sc, params_, seed=5, duration_s=1.0, keep_columns=True)
    assert a.columns["d_load"].tobytes() == d.tobytes()
    assert a.columns["x"].tobytes() == log.columns["x"].tobytes()
    assert np.max(np.abs(a.columns["x"] - b.columns["x"])) > 1e-4
    # replay --verify asks for the plug-in again (tests/test_disturbance_plugins.py)
    rc, out = _cli(["replay", str(tmp_path / "d.mcap"), "--verify", "--json"])
    v = json.loads(out)["verify"]
    assert v["outcome"] == "not_verified" and v["flag"].startswith("--disturbance")


def test_disturbance_object_in_the_api(tmp_path):
    """An object with reset/torque passed to run_episode: called once per tick."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("load_plugins_api", PLUGINS)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    obj = mod.Viscous(0.1, 0.0)
    sc = scenario.load("example2")
    params = load_controller(sc.controller_path, sc.system, sc.physics_dt_s)
    res = run_episode(sc, params, seed=1, duration_s=0.5, keep_columns=True, disturbance=obj)
    assert obj.calls == 500 and res.stop_reason is None
    assert np.count_nonzero(res.columns["d_load"]) > 0
    import arm_testbed as at

    r = at.simulate("example2", seed=1, duration_s=0.5, disturbance=obj)
    assert r.columns["d_load"].tobytes() == res.columns["d_load"].tobytes()
    assert r.summary["disturbance"]["class"] == "Viscous" and obj.calls == 500


@pytest.mark.parametrize("cls", ["NanAt", "RaisesAt"])
def test_a_failing_disturbance_stops_with_disturbance_error(tmp_path, cls):
    """NaN or an exception: stop reason disturbance_error at that tick, exit 3, the log
    complete with the rows before it."""
    from arm_testbed.telemetry.mcap_read import read_log

    rc, out = _cli(["run", "--duration", "1", "--out", str(tmp_path), "--name", "f",
                    "--no-rrd", "--no-figure", "--json", "--disturbance", f"{PLUGINS}:{cls}"])
    s = json.loads(out)
    assert rc == 3 and s["status"] == "disturbance_error"
    assert s["stop_time_s"] == pytest.approx(0.5)
    log = read_log(tmp_path / "f.mcap")
    assert log.complete and log.stop["reason"] == "disturbance_error"
    assert len(log.columns["t"]) == 500 and np.all(log.columns["d_load"] == 0.1)


def test_bad_disturbance_plugins_exit_2(tmp_path, capsys):
    for args, phrase in ((["--disturbance", f"{PLUGINS}:NoTorque"], "torque"),
                         (["--disturbance", f"{PLUGINS}:Missing"], "Missing"),
                         (["--disturbance", "no/such/file.py:X"], "not found"),
                         (["--disturbance-params", str(PLUGINS)], "--disturbance")):
        rc = main(["run", "--duration", "0.1", "--out", str(tmp_path / "o"), "--no-rrd",
                   "--no-figure", *args])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and len(err.splitlines()) == 1 and phrase in err, (args, err)
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_a_disturbance_plugin_named_in_the_scenario(tmp_path, capsys):
    """`[disturbance] plugin = "file.py:Class"` (relative to the scenario's folder) with
    `plugin_params`: `run` imports it because the scenario names it and logs the same torque as
    `--disturbance`; `sweep` runs it too (tests/test_disturbance_plugins.py: every command)."""
    import shutil

    shutil.copy(PLUGINS, tmp_path / "plug.py")
    (tmp_path / "p.toml").write_text("[params]\nc = 0.3\noffset_std = 0.1\n")
    p = scenario_file(tmp_path, 'plugin = "plug.py:Viscous"\nplugin_params = "p.toml"')
    rc, out = _cli(["run", "--scenario", str(p), "--duration", "0.5", "--seed", "5", "--out",
                    str(tmp_path), "--name", "s", "--no-rrd", "--no-figure", "--json"])
    s = json.loads(out)
    assert rc == 0 and s["disturbance"]["kwargs"] == {"c": 0.3, "offset_std": 0.1}
    rc, out = _cli(["run", "--scenario", str(p), "--duration", "0.5", "--seed", "5", "--out",
                    str(tmp_path), "--name", "c", "--no-rrd", "--no-figure", "--json",
                    "--disturbance", f"{tmp_path / 'plug.py'}:Viscous", "--disturbance-params",
                    str(tmp_path / "p.toml")])
    assert rc == 0 and json.loads(out)["d_load_rms"] == s["d_load_rms"] > 0
    capsys.readouterr()
    rc, out = _cli(["sweep", "--scenario", str(p), "--episodes", "2", "--duration", "0.1",
                    "--out", str(tmp_path / "sw"), "--json"])
    assert rc == 0 and json.loads(out)["disturbance"]["kwargs"] == {"c": 0.3, "offset_std": 0.1}
    bad = scenario_file(tmp_path, 'plugin_params = "p.toml"', name="bad")
    rc = main(["run", "--scenario", str(bad), "--duration", "0.1", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "bad.toml" in err and "disturbance.plugin_params" in err, err
