"""Disturbance plug-ins (plant/disturbance_plugin.py) beyond `run`: `sweep` (one episode at a
time, locally and on `--cluster local:2` with the same statistics), `robustness`, `ablate`, the
Gymnasium env and `replay --verify` (the plug-in named again, its SHA-256 checked), on the real
MuJoCo arm with short horizons."""

from __future__ import annotations

import contextlib
import io
import json
import shutil

import numpy as np
import pytest

from arm_testbed.cli import main
from arm_testbed.control.params import load_controller
from arm_testbed.errors import InputError
from arm_testbed.harness.setup import load_setup
from arm_testbed.model import scenario
from arm_testbed.plant.disturbance_plugin import load_disturbance
from arm_testbed.sim.episode import run_episode
from tests.conftest import ROOT

PLUGINS = ROOT / "tests/load_plugins.py"
VISCOUS = f"{PLUGINS}:Viscous"
#: Keys of the sweep JSON that differ between a local and a cluster sweep by design.
NOT_STATISTICS = {"cluster", "wall_s", "estimate", "platform", "png"}


def _cli(args):
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = main(args)
    return rc, out.getvalue()


def _episode(seed: int, duration: float, overrides: dict | None = None, spec=VISCOUS):
    sc, params = load_setup("example2", None, overrides or {})
    return run_episode(sc, params, seed=seed, duration_s=duration,
                       disturbance=load_disturbance(spec))


def test_sweep_runs_the_plugin_per_episode_locally_and_on_a_cluster_alike(tmp_path):
    """`sweep --disturbance`: the episodes engine, a fresh instance per episode reset with the
    episode's seed (episode 0 equals `run_episode` with that seed bit for bit), the spec and
    SHA-256 in the JSON, the run lines carry the flag; `--cluster local:2` gives the same
    statistics (the plug-in's bytes travel in the spec)."""
    base = ["sweep", "--episodes", "3", "--duration", "0.3", "--unit-episodes", "2",
            "--disturbance", VISCOUS, "--json", "--force"]
    rc, out = _cli([*base, "--out", str(tmp_path / "a")])
    assert rc == 0
    local = json.loads(out)
    assert local["disturbance"]["class"] == "Viscous" and len(local["disturbance"]["sha256"]) == 64
    ep0 = local["per_episode"][0]
    assert "--disturbance" in ep0["run"]
    direct = _episode(ep0["seed"], 0.3)
    assert ep0["x_final"] == direct.metrics["x_final"]
    plain = run_episode(*load_setup("example2", None), seed=ep0["seed"], duration_s=0.3)
    assert plain.metrics["x_final"] != direct.metrics["x_final"]  # the torque reached the arm
    rc, out = _cli([*base, "--out", str(tmp_path / "b"), "--cluster", "local:2"])
    assert rc == 0
    cl = json.loads(out)
    assert {k: v for k, v in local.items() if k not in NOT_STATISTICS} == {
        k: v for k, v in cl.items() if k not in NOT_STATISTICS}


def test_the_batched_engine_refuses_a_disturbance_plugin():
    from arm_testbed.sim.montecarlo import run_sweep

    sc, params = load_setup("example2", None)
    with pytest.raises(ValueError, match="batched engine"):
        run_sweep(sc, params, {}, episodes=1, seed=1, duration_s=0.01, engine="batched",
                  disturbance=load_disturbance(VISCOUS))


def test_a_scenario_naming_a_plugin_sweeps_with_it(tmp_path):
    """`[disturbance] plugin` of a scenario the user named: the sweep imports it (and ships it
    to the cluster's workers, whose copy of the scenario names a file they do not have)."""
    shutil.copy(PLUGINS, tmp_path / "plug.py")
    (tmp_path / "p.toml").write_text("[params]\nc = 0.3\noffset_std = 0.1\n")
    text = (ROOT / "scenarios/example2.toml").read_text()
    text = text.replace('"models/', f'"{ROOT}/models/').replace('"controllers/',
                                                              f'"{ROOT}/controllers/')
    p = tmp_path / "plugged.toml"
    p.write_text(text.replace("[disturbance]", '[disturbance]\nplugin = "plug.py:Viscous"\n'
                              'plugin_params = "p.toml"', 1))
    rc, out = _cli(["sweep", "--scenario", str(p), "--episodes", "2", "--duration", "0.2",
                    "--unit-episodes", "1", "--cluster", "local:2", "--json", "--out",
                    str(tmp_path / "o")])
    assert rc == 0
    s = json.loads(out)
    assert s["disturbance"]["kwargs"] == {"c": 0.3, "offset_std": 0.1}
    assert s["failures"] == 0 and s["episodes"] == 2


def test_robustness_and_ablate_run_the_plugin_in_every_episode(tmp_path):
    """`robustness --disturbance` and `ablate --disturbance` (worker processes): an episode
    equals `run_episode` with the plug-in on its seed; a failing plug-in is a failure."""
    rc, out = _cli(["robustness", "--only", "load_std", "--levels", "0.1", "--controllers",
                    "composite", "--episodes", "1", "--duration", "0.2", "--workers", "2",
                    "--disturbance", VISCOUS, "--json", "--out", str(tmp_path)])
    assert rc == 0
    r = json.loads(out)
    ideal = next(c for c in r["cells"] if c["imperfection"] == "ideal")
    e = ideal["per_episode"][0]
    assert e["x_final"] == _episode(e["seed"], 0.2, {"kind": "composite"}).metrics["x_final"]
    assert r["disturbance"]["class"] == "Viscous"
    rc, out = _cli(["ablate", "--rows", "network", "--episodes", "1", "--duration", "0.2",
                    "--workers", "2", "--disturbance", VISCOUS, "--json"])
    assert rc == 0
    a = json.loads(out)
    row = a["rows"][0]
    e = row["per_episode"][0]
    want = _episode(e["seed"], 0.2, {"kind": "composite", "observer_input": "applied"})
    assert e["x_final"] == want.metrics["x_final"] and "--disturbance" in e["run"]
    assert a["disturbance"]["class"] == "Viscous"
    at = tmp_path / "at.toml"
    at.write_text("[params]\nat_s = 0.1\n")
    rc, out = _cli(["ablate", "--rows", "network", "--episodes", "1", "--duration", "0.2",
                    "--workers", "1", "--disturbance", f"{PLUGINS}:RaisesAt",
                    "--disturbance-params", str(at), "--json"])
    rows = json.loads(out)["rows"]
    assert rc == 0 and all(r["failures"] == 1 for r in rows)


def test_bad_disturbance_input_exits_2_in_every_command(tmp_path, capsys):
    for cmd in (["sweep", "--episodes", "1"], ["robustness", "--episodes", "1"],
                ["ablate", "--episodes", "1"]):
        for args, phrase in ((["--disturbance", f"{PLUGINS}:NoTorque"], "torque"),
                             (["--disturbance", "no/such/file.py:X"], "not found"),
                             (["--disturbance-params", str(PLUGINS)], "--disturbance")):
            rc = main([*cmd, "--duration", "0.1", "--out", str(tmp_path / "o"), *args]
                      if cmd[0] != "ablate" else [*cmd, "--duration", "0.1", *args])
            err = capsys.readouterr().err.strip()
            assert rc == 2 and len(err.splitlines()) == 1 and phrase in err, (cmd, args, err)
    rc = main(["sweep", "--scenario", "example1", "--episodes", "2", "--duration", "0.1",
               "--out", str(tmp_path / "o"), "--disturbance", VISCOUS])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "MuJoCo arm" in err, err


def test_the_gym_env_ticks_the_plugin_on_the_true_state():
    """`MarkovArm-v0(disturbance=...)`: a fresh instance per reset, reset with the episode's
    seed, one torque call per step; it moves the arm; a plug-in that raises ends the episode
    with stop reason disturbance_error; a bad spec is one InputError."""
    import importlib.util

    from arm_testbed.gym_env import MarkovArmEnv

    spec = importlib.util.spec_from_file_location("load_plugins_gym", PLUGINS)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    obj = mod.Viscous(0.5, 0.2)
    runs = {}
    for name, dist in (("plain", None), ("object", obj), ("file", VISCOUS)):
        env = MarkovArmEnv("example2", duration_s=0.1, disturbance=dist,
                           disturbance_params=None)
        obs, _ = env.reset(seed=7)
        xs = [obs]
        for _ in range(50):
            obs, _, term, trunc, _ = env.step(np.zeros(1))
            xs.append(obs)
        runs[name] = np.array(xs)
        env.close()
    assert obj.calls == 50
    assert np.array_equal(runs["object"][0], runs["plain"][0])  # x(0): nothing acted yet
    assert not np.array_equal(runs["object"], runs["plain"])
    assert not np.array_equal(runs["file"], runs["plain"])
    env = MarkovArmEnv("example2", duration_s=0.1, disturbance=mod.RaisesAt(0.02))
    env.reset(seed=1)
    term = trunc = False
    while not (term or trunc):
        _, _, term, trunc, info = env.step(np.zeros(1))
    assert term and info["stop_reason"] == "disturbance_error"
    assert info["t"] == pytest.approx(0.02, abs=1.5e-3)
    with pytest.raises(InputError):
        MarkovArmEnv("example2", disturbance=f"{PLUGINS}:NoTorque")


def test_replay_verify_of_a_plugin_run(tmp_path, capsys):
    """Without --disturbance: one line naming the flag, exit 2; with the file that ran:
    identical bit for bit; with another file (SHA-256 differs): not verified, exit 2, nothing
    imported; --disturbance on a log without one, or a missing file: exit 2."""
    params = tmp_path / "p.toml"
    params.write_text("[params]\nc = 0.3\noffset_std = 0.1\n")
    rc, _ = _cli(["run", "--duration", "0.3", "--seed", "5", "--out", str(tmp_path), "--name",
                  "d", "--no-rrd", "--no-figure", "--disturbance", VISCOUS,
                  "--disturbance-params", str(params)])
    assert rc == 0
    log = str(tmp_path / "d.mcap")
    capsys.readouterr()
    rc = main(["replay", log, "--verify"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "--disturbance" in err, err
    rc, out = _cli(["replay", log, "--verify", "--json", "--disturbance", VISCOUS])
    v = json.loads(out)["verify"]
    assert rc == 0 and v["outcome"] == "identical" and v["compared_ticks"] == 300
    other = tmp_path / "other.py"
    other.write_text(PLUGINS.read_text() + "\n# another file\n")
    rc, out = _cli(["replay", log, "--verify", "--json", "--disturbance", f"{other}:Viscous"])
    v = json.loads(out)["verify"]
    assert rc == 2 and v["outcome"] == "not_verified" and "SHA-256" in v["reason"]
    capsys.readouterr()
    rc, _ = _cli(["run", "--duration", "0.1", "--out", str(tmp_path), "--name", "plain",
                  "--no-rrd", "--no-figure"])
    capsys.readouterr()
    for args, phrase in (([str(tmp_path / "plain.mcap"), "--disturbance", VISCOUS],
                          "no disturbance plug-in"),
                         ([log, "--disturbance", "no/such/file.py:X"], "not found"),
                         ([log, "--disturbance-params", str(params)], "--disturbance")):
        rc = main(["replay", *args, "--verify"])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and len(err.splitlines()) == 1 and phrase in err, (args, err)


def test_a_ready_object_stays_in_this_process():
    """The API's ready object: a sweep runs it here; a cluster is refused with one line."""
    import importlib.util

    import arm_testbed as at

    spec = importlib.util.spec_from_file_location("load_plugins_sweep", PLUGINS)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    obj = mod.Viscous(0.2, 0.0)
    s = at.sweep("example2", episodes=2, duration_s=0.05, disturbance=obj, workers=2)
    assert s["disturbance"]["class"] == "Viscous" and s["episodes"] == 2
    assert obj.calls == 50  # the last of the episode's two runs (x(0) and the zero start)
    sc = scenario.load("example2")
    params = load_controller(sc.controller_path, sc.system, sc.physics_dt_s)
    from arm_testbed.sim.montecarlo import run_sweep

    with pytest.raises(InputError, match="cluster"):
        run_sweep(sc, params, {}, episodes=1, seed=1, duration_s=0.01, cluster="local:1",
                  disturbance=obj)


def test_the_vector_env_refuses_a_plugin_it_could_not_tick():
    """MarkovArmVec-v0 steps every arm in one compiled call: a disturbance plug-in (a Python call
    per arm and tick) is refused rather than silently left out."""
    from arm_testbed.gym_vector import MarkovArmVecEnv

    with pytest.raises(ValueError, match="SyncVectorEnv"):
        MarkovArmVecEnv(2, duration_s=0.1, disturbance=VISCOUS)
