"""Per-episode randomised plants (arm_testbed/model/randomize.py): each distribution kind, bad
input (one line naming the file and field, exit 2), the same seed drawing the same plant and
another seed another, the law keeping its design model, the JSON keys, replay --verify of a
randomised log, a sweep's statistics locally and on --cluster local:2, the Gymnasium env's
draw per reset, and example2_uncertain's payload mismatch. Short horizons."""

from __future__ import annotations

import contextlib
import io
import json
import math

import numpy as np
import pytest
from conftest import ROOT

from arm_testbed.cli import main
from arm_testbed.control.feedforward import feedforward_model
from arm_testbed.control.law import CompositeController
from arm_testbed.harness.setup import resolve
from arm_testbed.model import randomize, scenario
from arm_testbed.model.randomize import Distribution, from_dict
from arm_testbed.sim.episode import KernelEpisode, draw_exogenous, make_plant, run_episode

PHYSICAL = {
    "payload_mass_kg": {"kind": "relative", "fraction": 0.3},
    "damping_Nms_per_rad": {"kind": "uniform", "low": 0.5, "high": 1.5},
    "coulomb_friction_Nm": {"kind": "log_uniform", "low": 0.001, "high": 0.05},
    "initial_x": [{"kind": "normal", "std": 0.1, "low": 0.6, "high": 1.0},
                  {"kind": "uniform", "low": -0.1, "high": 0.1}],
    "rate_scale": {"kind": "relative", "fraction": 0.5},
}
RAND_TOML = """payload_mass_kg = { kind = "relative", fraction = 0.3 }
damping_Nms_per_rad = { kind = "uniform", low = 0.5, high = 1.5 }
initial_x = [{ kind = "normal", std = 0.1, low = 0.6, high = 1.0 },
             { kind = "uniform", low = -0.1, high = 0.1 }]
rate_scale = { kind = "log_uniform", low = 0.5, high = 2.0 }
"""


def _cli(args):
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = main(args)
    return rc, out.getvalue()


def _randomized(spec) -> scenario.Scenario:
    return scenario.with_randomize(scenario.load("example2"), from_dict(spec))


# -- the distributions ----------------------------------------------------------------------------
def test_each_kind_draws_its_distribution():
    rng = np.random.default_rng(0)
    u = [Distribution("uniform", low=2.0, high=3.0).sample(rng, 0.0) for _ in range(4000)]
    assert 2.0 <= min(u) and max(u) <= 3.0 and abs(np.mean(u) - 2.5) < 0.02
    n = [Distribution("normal", std=0.5, low=-0.5, high=math.inf).sample(rng, 1.0)
         for _ in range(4000)]  # mean defaults to the nominal 1.0, truncated to [-0.5, inf)
    assert min(n) >= -0.5 and abs(np.median(n) - 1.0) < 0.05 and abs(np.std(n) - 0.5) < 0.05
    g = [Distribution("log_uniform", low=0.01, high=1.0).sample(rng, 0.0) for _ in range(4000)]
    assert 0.01 <= min(g) and max(g) <= 1.0
    assert abs(np.mean(np.log10(g)) + 1.0) < 0.03  # uniform in log10 over [-2, 0]
    r = [Distribution("relative", fraction=0.3).sample(rng, 2.0) for _ in range(4000)]
    assert 1.4 <= min(r) and max(r) <= 2.6 and abs(np.mean(r) - 2.0) < 0.02


def test_same_seed_same_plant_other_seed_other_plant():
    sc = _randomized(PHYSICAL)
    a, ta = randomize.true_plant(sc.randomize, sc, 7)
    b, tb = randomize.true_plant(sc.randomize, sc, 7)
    c, tc = randomize.true_plant(sc.randomize, sc, 8)
    assert ta == tb and ta != tc
    assert a.system.arm == b.system.arm and a.system.arm != c.system.arm
    np.testing.assert_array_equal(a.system.true_rates, b.system.true_rates)
    assert not np.array_equal(a.system.true_rates, c.system.true_rates)
    # the draws lie where the spec puts them; the design table is the mode table's
    design = scenario.load("example2").system
    m = np.array(ta["payload_mass_kg"]["drawn"]) / np.array(design.arm.payload_mass_kg)
    assert np.all(np.abs(m - 1) <= 0.3) and ta["payload_mass_kg"]["design"] == [0.5, 0.2, 0.3]
    assert 0.6 <= ta["initial_x"]["drawn"][0] <= 1.0
    # the MuJoCo models are the drawn plant's: payload masses as drawn, link inertia kept
    plant_a, plant_c = make_plant(a), make_plant(c)
    pid = plant_a.arm.payload_id
    masses = [float(mm.body_mass[pid]) for mm in plant_a.arm.models]
    assert masses == ta["payload_mass_kg"]["drawn"]
    assert masses != [float(mm.body_mass[pid]) for mm in plant_c.arm.models]
    nominal = make_plant(scenario.load("example2")).arm
    lid = nominal.link_id
    np.testing.assert_allclose([float(mm.body_inertia[lid][0]) for mm in plant_a.arm.models],
                               [float(mm.body_inertia[lid][0]) for mm in nominal.models],
                               rtol=1e-12)


def test_the_law_keeps_its_design_model():
    sc = _randomized(PHYSICAL)
    setup = resolve(sc)
    true = randomize.episode_plant(sc, 3)
    assert true.design is sc.system and true.system.arm != sc.system.arm
    exo = draw_exogenous(sc, 3, 0.1)
    assert exo.generator.tolist() == np.asarray(true.system.true_rates).tolist()
    ep = KernelEpisode(true, setup.params, make_plant(true), exo, 10, 10)
    design = CompositeController(setup.params, sc.system)
    for name in ("hx", "hu", "K", "L", "rho"):
        np.testing.assert_array_equal(getattr(ep.law_obj, name), getattr(design, name))
    assert not np.array_equal(CompositeController(setup.params, true.system).hx, design.hx)
    # the tracking feedforward's model (law bundle: A_i, B_i⁺, E_i) is the design's too
    for got, want in zip(ep.law[11:14], feedforward_model(sc.system), strict=True):
        np.testing.assert_array_equal(got, want)
    assert not np.array_equal(feedforward_model(true.system)[1], feedforward_model(sc.system)[1])


def test_a_zero_width_draw_is_the_nominal_plant_bit_for_bit():
    """relative with fraction 0 draws the nominal values: the episode's bits are the
    unrandomised run's (the randomiser has a Generator of its own)."""
    sc = scenario.load("example2")
    zero = _randomized({"payload_mass_kg": {"kind": "relative", "fraction": 0.0},
                        "damping_Nms_per_rad": {"kind": "relative", "fraction": 0.0}})
    params = resolve(sc).params
    a = run_episode(sc, params, seed=4, duration_s=0.5, keep_columns=True)
    b = run_episode(zero, params, seed=4, duration_s=0.5, keep_columns=True)
    assert b.randomized["payload_mass_kg"]["drawn"] == [0.5, 0.2, 0.3]
    for k in ("x", "u", "omega_hat"):
        assert a.columns[k].tobytes() == b.columns[k].tobytes(), k
    c = run_episode(_randomized(PHYSICAL), params, seed=4, duration_s=0.5, keep_columns=True)
    assert a.columns["x"].tobytes() != c.columns["x"].tobytes()


# -- bad input ------------------------------------------------------------------------------------
BAD = [
    ("unknown-param", 'payload_mas_kg = { kind = "uniform", low = 0.1, high = 0.2 }',
     "payload_mas_kg: unknown parameter"),
    ("unknown-kind", 'damping_Nms_per_rad = { kind = "gamma", low = 0.1, high = 0.2 }',
     "damping_Nms_per_rad.kind"),
    ("high-below-low", 'damping_Nms_per_rad = { kind = "uniform", low = 2, high = 1 }',
     "damping_Nms_per_rad.high"),
    ("negative-std", 'damping_Nms_per_rad = { kind = "normal", std = -1 }',
     "damping_Nms_per_rad.std"),
    ("fraction", 'payload_mass_kg = { kind = "relative", fraction = 1.5 }',
     "payload_mass_kg.fraction"),
    ("log-low", 'coulomb_friction_Nm = { kind = "log_uniform", low = 0, high = 1 }',
     "coulomb_friction_Nm.low"),
    ("never-admissible", 'payload_mass_kg = { kind = "uniform", low = -2, high = -1 }',
     "payload_mass_kg: no admissible draw"),
    ("wrong-count", 'payload_mass_kg = [{ kind = "relative", fraction = 0.1 }]',
     "payload_mass_kg: 1 distributions for 3 entries"),
    ("empty", "", "no parameter"),
]


@pytest.mark.parametrize(("label", "line", "key"), BAD, ids=[b[0] for b in BAD])
def test_bad_randomize_file_is_one_line_and_exit_2(tmp_path, capsys, label, line, key):
    f = tmp_path / f"{label}.toml"
    f.write_text(line + "\n")
    rc = main(["run", "--duration", "0.1", "--randomize", str(f), "--out", str(tmp_path / "o"),
               "--no-rrd", "--no-figure"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert f.name in err and key in err, err
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_bad_randomize_table_in_a_scenario(tmp_path, capsys):
    text = (ROOT / "scenarios/example2_uncertain.toml").read_text()
    text = text.replace('"models/', f'"{ROOT}/models/').replace('"controllers/',
                                                               f'"{ROOT}/controllers/')
    p = tmp_path / "bad.toml"
    p.write_text(text.replace('fraction = 0.3 }', 'fraction = -0.3 }'))
    rc = main(["run", "--scenario", str(p), "--duration", "0.1", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "bad.toml" in err and "randomize.payload_mass_kg.fraction" in err, err


def test_the_batched_engine_refuses_a_randomised_plant():
    from arm_testbed.sim.montecarlo import run_sweep

    sc = _randomized(PHYSICAL)
    with pytest.raises(ValueError, match="randomise"):
        run_sweep(sc, resolve(sc).params, {}, episodes=2, seed=1, duration_s=0.1,
                  engine="batched")


# -- run, replay --verify -------------------------------------------------------------------------
def test_run_json_log_and_replay_verify(tmp_path):
    from arm_testbed.telemetry.mcap_read import read_log

    f = tmp_path / "r.toml"
    f.write_text(RAND_TOML)
    args = ["run", "--duration", "1", "--seed", "5", "--randomize", str(f), "--out",
            str(tmp_path), "--no-rrd", "--no-figure", "--json"]
    rc, out = _cli([*args, "--name", "a"])
    s = json.loads(out)
    assert rc == 0 and s["status"] == "ok"
    drawn = s["randomized"]
    assert set(drawn) == {"payload_mass_kg", "damping_Nms_per_rad", "initial_x", "rate_scale",
                          "transition_rates"}
    assert drawn["damping_Nms_per_rad"]["design"] == 1.0
    assert 0.5 <= drawn["damping_Nms_per_rad"]["drawn"] <= 1.5
    assert s["randomize"]["rate_scale"] == {"kind": "log_uniform", "low": 0.5, "high": 2.0}
    log = read_log(tmp_path / "a.mcap")
    assert log.run_info["randomized"] == drawn
    assert log.columns["x"][0].tolist() != [0.8, 0.0]  # the drawn initial state (measured)
    # the same seed: the same plant; another seed: another
    again = json.loads(_cli([*args, "--name", "b"])[1])
    other = json.loads(_cli([*args[:4], "6", *args[5:], "--name", "c"])[1])
    assert again["randomized"] == drawn and again["x_rms"] == s["x_rms"]
    assert other["randomized"] != drawn
    rc, out = _cli(["replay", str(tmp_path / "a.mcap"), "--verify", "--json"])
    v = json.loads(out)
    v = v.get("verify", v)
    assert rc == 0 and v["identical"] is True and v["compared_ticks"] == 1000


def test_example2_uncertain_poses_the_payload_mismatch(tmp_path):
    rc, out = _cli(["run", "--scenario", "example2_uncertain", "--duration", "1", "--out",
                    str(tmp_path), "--name", "u", "--no-rrd", "--no-figure", "--json",
                    "--seed", "3"])
    s = json.loads(out)
    assert rc == 0 and s["status"] == "ok" and list(s["randomized"]) == ["payload_mass_kg"]
    d = s["randomized"]["payload_mass_kg"]
    ratio = np.array(d["drawn"]) / np.array(d["design"])
    assert np.all(np.abs(ratio - 1) <= 0.3) and np.any(ratio != 1)


# -- sweeps -------------------------------------------------------------------------------------
NOT_STATS = {"wall_s", "png", "cluster", "platform", "estimate"}


def test_sweep_local_and_cluster_have_the_same_statistics(tmp_path):
    f = tmp_path / "r.toml"
    f.write_text(RAND_TOML)
    common = ["sweep", "--episodes", "4", "--duration", "0.5", "--unit-episodes", "2",
              "--randomize", str(f), "--out", str(tmp_path), "--json", "--force"]
    rc, out = _cli([*common, "--name", "local"])
    assert rc == 0
    local = json.loads(out)
    rc, out = _cli([*common, "--name", "dask", "--cluster", "local:2"])
    assert rc == 0
    dask = json.loads(out)
    assert {k: v for k, v in local.items() if k not in NOT_STATS} == \
        {k: v for k, v in dask.items() if k not in NOT_STATS}
    summ = local["randomized_summary"]
    assert set(summ) >= {"payload_mass_kg[1]", "damping_Nms_per_rad", "initial_x[2]",
                         "rate_scale[3]", "transition_rates[1]"}
    eps = local["per_episode"]
    vals = [e["randomized"]["damping_Nms_per_rad"] for e in eps]
    assert summ["damping_Nms_per_rad"] == {"min": min(vals), "max": max(vals),
                                           "mean": math.fsum(vals) / len(vals)}
    assert len(set(vals)) == 4 and "--randomize" in eps[0]["run"]


# -- Gymnasium ------------------------------------------------------------------------------------
def test_gym_reset_draws_a_new_plant():
    from arm_testbed.gym_env import MarkovArmEnv

    env = MarkovArmEnv("example2", duration_s=0.05, randomize=PHYSICAL)
    _, i1 = env.reset(seed=1)
    m1 = [float(m.body_mass[env.plant.arm.payload_id]) for m in env.plant.arm.models]
    for _ in range(5):
        env.step(np.zeros(1))
    _, i2 = env.reset(seed=2)
    _, i1b = env.reset(seed=1)
    assert i1["randomized"] == i1b["randomized"] != i2["randomized"]
    assert m1 == i1["randomized"]["payload_mass_kg"]["drawn"]
    assert env.action_space.high[0] == 2.0  # the design rho
    env.close()
    plain = MarkovArmEnv("example2", duration_s=0.05)
    assert "randomized" not in plain.reset(seed=1)[1]
    plain.close()


# -- ablate, robustness ---------------------------------------------------------------------------
def test_ablate_draws_each_episodes_plant_and_robustness_refuses_a_bad_file(tmp_path, capsys):
    f = tmp_path / "r.toml"
    f.write_text(RAND_TOML)
    argv = ["ablate", "--rows", "network-layout", "--episodes", "2", "--duration", "0.3",
            "--workers", "1", "--json"]
    assert main(argv) == 0
    plain = json.loads(capsys.readouterr().out)
    assert main([*argv, "--randomize", str(f)]) == 0
    rand = json.loads(capsys.readouterr().out)
    a = [e["x_rms"] for r in plain["rows"] for e in r["per_episode"]]
    b = [e["x_rms"] for r in rand["rows"] for e in r["per_episode"]]
    assert len(a) == len(b) and all(x != y for x, y in zip(a, b, strict=True))
    eps = rand["rows"][0]["per_episode"]
    assert "--randomize" in eps[0]["run"] and "randomized" not in plain["rows"][0]["per_episode"][0]
    assert eps[0]["randomized"] != eps[1]["randomized"]  # each episode's seed, its own plant
    assert rand["rows"][1]["per_episode"][0]["randomized"] == eps[0]["randomized"]  # same seeds
    bad = tmp_path / "bad.toml"
    bad.write_text('damping_Nms_per_rad = { kind = "uniform", low = 2, high = 1 }\n')
    rc = main(["robustness", "--episodes", "1", "--duration", "0.1", "--randomize", str(bad),
               "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "bad.toml" in err and "damping_Nms_per_rad.high" in err, err


# -- the API --------------------------------------------------------------------------------------
def test_simulate_and_sweep_take_randomize():
    import arm_testbed as at

    spec = {"payload_mass_kg": {"kind": "relative", "fraction": 0.3}}
    a = at.simulate("example2", seed=3, duration_s=0.2, randomize=spec, mcap=False, rrd=False)
    b = at.simulate("example2", seed=3, duration_s=0.2, mcap=False, rrd=False)
    assert a.summary["randomized"]["payload_mass_kg"]["design"] == [0.5, 0.2, 0.3]
    assert "randomized" not in b.summary
    assert a.columns["x"].tobytes() != b.columns["x"].tobytes()
    s = at.sweep("example2", episodes=2, duration_s=0.2, workers=1, randomize=spec)
    assert set(s["randomized_summary"]) == {f"payload_mass_kg[{i}]" for i in (1, 2, 3)}
