"""The saturation-aware certified set: compensation bounds, the LMIs with their numpy re-check,
the check-gains keys and the synth flags' bad input (real cvxpy + Clarabel solves)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import ROOT, cli, write

from arm_testbed.control.params import load_controller
from arm_testbed.model.disturbance import Signal
from arm_testbed.synthesis import compensation, invariant_set
from arm_testbed.synthesis.lmi import recheck

DESIGN = ROOT / "controllers" / "example2_design.toml"


def test_d0_bound_from_the_exosystem_amplitude(example2):
    sy = example2.system
    # ‖V‖ max 1.2 (mode 2); ‖ω(0)‖ = 0.5; ‖G‖ = 0.1 and ∫|d2| <= 0.1 / 1
    assert compensation.d0_bound(sy, example2.disturbances.d2) == pytest.approx(1.2 * 0.51)
    assert compensation.d0_bound(sy, Signal(kind="sine", amplitude=0.1)) is None  # persistent


def test_xi_bound_is_above_every_sample(example2):
    p = load_controller(DESIGN, example2.system)
    bar = compensation.xi_norm_bound(p.rbf.centres, p.rbf.width, p.rbf.normalize)
    rng = np.random.default_rng(0)
    x = rng.uniform(-2, 2, size=(5000, 2))
    d2 = ((x[:, None, :] - p.rbf.centres[None]) ** 2).sum(-1)
    assert np.sqrt(np.exp(-d2 / p.rbf.width**2).sum(1)).max() <= bar
    assert compensation.xi_norm_bound(p.rbf.centres, 0.5, True) == 1.0


@pytest.mark.parametrize("condition", ["polytopic", "sector"])
def test_design_gains_set_is_certified_and_rechecked(example2, condition):
    sy = example2.system
    p = load_controller(DESIGN, sy)
    spec = invariant_set.spec_of(sy, example2.disturbances, p.L, p.observer_input, condition)
    z0 = invariant_set.initial_point(sy)
    r = invariant_set.analyse(spec, p.K, compensation.law_of(p), p.P1, z0)
    assert r.ok and r.status == "optimal" and not r.failing
    assert 0.2 < r.beta < 1.0  # x(0) = [0.8, 0] is outside the largest set for these gains
    assert not r.contains(z0) and r.contains(r.beta * 0.999 * z0)
    assert r.network_bound_on_set <= r.network_bound
    assert r.compensation_bound == pytest.approx(r.d0_bound + r.network_bound)
    assert r.budget == pytest.approx(sy.torque_limit - r.compensation_bound)
    assert all(m > 0 for m in r.margins.values())
    # the polytopic H_i keep |H_i z| <= rho - c on the set: max over the set is sqrt(H X H')
    if condition == "polytopic":
        for h in r.aux:
            h = np.array(h)
            assert math.sqrt(h @ r.X @ h) <= r.budget * (1 + 1e-6)


def test_recheck_rejects_a_perturbed_set(example2):
    """The numpy re-check is what accepts a set: a set scaled beyond its level fails it."""
    sy = example2.system
    p = load_controller(DESIGN, sy)
    spec = invariant_set.spec_of(sy, example2.disturbances, p.L, p.observer_input)
    z0 = invariant_set.initial_point(sy)
    r = invariant_set.analyse(spec, p.K, compensation.law_of(p), p.P1, z0, alphas=(0.03,))
    assert r.ok
    v, _ = invariant_set.make_vars(spec, p.K)
    big = invariant_set.SetVars(
        X=4.0 * r.X, KV=[np.hstack([p.K[i : i + 1], sy.modes[i].V]) @ (4.0 * r.X)
                         for i in range(sy.s)],
        Y=[np.array(h)[None, :] @ (4.0 * r.X) for h in r.aux], S=[], mu=[1.0] * len(v.mu),
        aw=[[0.01] * len(a) for a in v.aw], beta=r.beta)
    blocks = invariant_set.set_blocks(spec, big, r.alpha, r.budget**2,
                                      {"matched residual": 1 / r.network_bound**2,
                                       "d2": 100.0, "d1": 1.0}, z0)
    assert any(n.startswith("set level") for n in recheck(blocks).failing)


def test_check_gains_json_keys():
    res = cli("check-gains", str(DESIGN), "--json")
    assert res.returncode == 0, res.stderr
    d = json.loads(res.stdout)
    for key in ("certified_set", "compensation_bound_Nm", "x0_in_certified_set", "certificate",
                "certified_levels", "x0_in_linear_region"):
        assert key in d
    cs = d["certified_set"]
    assert cs["certified"] and cs["condition"] == "polytopic" and cs["levels"] == [1.0]
    assert len(cs["H"]) == 3 and len(cs["H"][0]) == 4
    assert d["x0_in_certified_set"] is False and 0 < cs["beta"] < 1
    assert 0 < d["compensation_bound_Nm"] < 2.0
    assert d["certificate"].startswith("almost sure")


@pytest.mark.parametrize("args, key", [
    (["--saturation-condition", "sector"], "--saturation-condition"),
    (["--contain-observer-decay", "0.5"], "--contain-observer-decay"),
    (["--contain-x0", "--theorem", "2"], "--contain-x0"),
    (["--contain-x0", "--minimize-gamma", "--max-gain", "10"], "--minimize-gamma"),
    (["--contain", "no_such_states.toml"], "no_such_states.toml"),
])
def test_synth_containment_bad_input(tmp_path, args, key):
    res = cli("synth", "--out", str(tmp_path / "c.toml"), *args)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0] and "Traceback" not in res.stderr
    assert not (tmp_path / "c.toml").exists()


def test_synth_contain_file_bad_field(tmp_path):
    f = write(tmp_path, "states.toml", "x = [[0.8, 0.0, 1.0]]\n")
    res = cli("synth", "--out", str(tmp_path / "c.toml"), "--contain", str(f))
    assert res.returncode == 2
    line = res.stderr.strip()
    assert "\n" not in line and "states.toml" in line and "x" in line
    assert cli("synth", "--contain-x0", "--contain", str(f)).returncode == 2


CERTIFIED = ROOT / "controllers" / "example2_certified.toml"
DESIGN_FLAGS = ["--max-gain", "10", "--max-observer-gain", "100", "--maximize-decay", "observer",
                "--observer-input", "applied", "--adaptive-law", "theorem2",
                "--adaptation-gain", "1"]


def test_synth_contain_x0_with_the_full_observer_region_reports_beta_and_writes_nothing(tmp_path):
    """With the design's whole observer decay region (0.854 1/s, the bisection's limit) kept
    by Theorem 4 and leakage 2, no searched gains contain x(0): exit 1, the largest beta in
    the JSON, nothing written."""
    out = tmp_path / "c.toml"
    res = cli("synth", *DESIGN_FLAGS, "--leakage", "2", "--contain-x0", "--out", str(out),
              "--json")
    assert res.returncode == 1
    d = json.loads(res.stdout)
    assert d["certified"] is False and d["x0_in_certified_set"] is False
    assert 0.415 < d["certified_set"]["beta"] < 1.0  # better than the design's gains' 0.415
    assert "compensation_bound_Nm" in d and not out.exists()


def scenario_system():
    from arm_testbed.model import scenario

    return scenario.load("example2").system


def test_certified_file_holds_both_certificates():
    """check-gains on example2_certified.toml: Theorem 4 at gamma = 1 and the certified set
    containing z(0), re-derived by the checker (gains fixed, H_i and X free); the file's own
    provenance carries the observer decay region's re-checked blocks."""
    res = cli("check-gains", str(CERTIFIED), "--json")
    assert res.returncode == 0, res.stderr
    d = json.loads(res.stdout)
    assert d["theorem4_at_claimed_gamma"]["feasible"] and d["theorem4_at_claimed_gamma"][
        "gamma"] == 1.0
    assert d["x0_in_certified_set"] is True and d["certified_set"]["certified"]
    assert d["certified_set"]["beta"] > 1.0 and d["certificate"].startswith("almost sure")
    p = load_controller(CERTIFIED, scenario_system())
    prov = p.provenance
    assert prov["decay"]["observer_decay"] == 0.8 and prov["gamma"] == 1.0
    region = [k for k in prov["margins"] if k.startswith("observer decay region")]
    assert len(region) == 3 and all(prov["margins"][k] > 0 for k in region)
    assert all(v > 0 for v in prov["margins"].values())
    assert all(np.linalg.norm(k) <= 10 * (1 + 1e-6) for k in p.K)
    cs = prov["certified_set"]
    assert cs["contains_all"] and cs["certified"] and cs["beta"] > 1.0


def test_certificate_of_a_file_with_the_set_is_its_x_projection():
    from arm_testbed.synthesis import ellipsoid

    sy = scenario_system()
    p = load_controller(CERTIFIED, sy)
    P, lv = ellipsoid.certificate(p, sy.torque_limit)
    X = np.array(p.provenance["certified_set"]["X"])
    assert P.shape == (3, 2, 2) and np.all(lv == 1.0)
    assert np.allclose(P[0], np.linalg.inv(X[:2, :2])) and np.all(P[0] == P[2])
    z0 = invariant_set.initial_point(sy)
    assert z0 @ np.linalg.solve(X, z0) <= 1.0  # z(0) in the set, so x(0) in the projection
    assert ellipsoid.inside(sy.x0, 0, P, lv)
    assert not ellipsoid.inside(2.0 * sy.x0 + [0.0, 1.0], 0, P, lv)
    # a file without the set keeps the linear-region ellipsoids
    q = load_controller(DESIGN, sy)
    P2, lv2 = ellipsoid.certificate(q, sy.torque_limit)
    assert np.allclose(P2, q.P1) and np.all(lv2 < 1.0)


def test_sweep_from_x0_and_from_inside_the_set_never_leaves(tmp_path):
    """Short sweeps with the certified file: from the scenario's x(0), and from a scenario
    whose [initial] state is 0.6 z(0) rotated into x2 (inside the set): no episode leaves the
    set's x-projection."""
    from arm_testbed import api

    sy = scenario_system()
    p = load_controller(CERTIFIED, sy)
    X = np.array(p.provenance["certified_set"]["X"])
    a = api.sweep("example2", CERTIFIED, episodes=4, duration_s=2.0, workers=1)
    assert a["left_certified_fraction"] == 0.0
    z = np.array([0.3, -0.3, 0.3, 0.1])
    assert z @ np.linalg.solve(X, z) < 1.0
    text = (ROOT / "scenarios" / "example2.toml").read_text()
    text += f"\n[initial]\nx = [{z[0]}, {z[1]}]\nomega = [{z[2]}, {z[3]}]\n"
    sc = write(tmp_path, "inside.toml", text)
    b = api.sweep(str(sc), CERTIFIED, episodes=4, duration_s=2.0, workers=1)
    assert b["left_certified_fraction"] == 0.0


def test_adversarial_boundary_starts_stay_in_the_set():
    """Boundary starts with searched mode paths (tiny budget): V(z) = z'X^-1 z starts at 1
    and never exceeds it beyond round-off on the MuJoCo arm at 1 kHz."""
    from arm_testbed.experiments.certified_set import adversarial

    out = adversarial(CERTIFIED, starts=1, paths_per_start=2, refine=1, duration_s=1.0, seed=3)
    assert out["episodes"] == 3 and len(out["rows"]) == 1
    r = out["rows"][0]
    assert abs(r["V0"] - 1.0) < 1e-9 and np.linalg.norm(r["z0"][2:]) <= 0.5 + 1e-12
    assert out["max_V"] <= 1.0 + 1e-9 and out["left_fraction"] == 0.0


def test_phase_plane_draws_the_certified_set(tmp_path):
    """A short run with the certified file: the phase plane draws the set's x-projection and
    counts the ticks with V(z) > 1 from the logged omega and omega_hat (none here)."""
    from arm_testbed.commands.runner import load_setup
    from arm_testbed.experiments import figures
    from arm_testbed.sim.episode import run_episode
    from arm_testbed.synthesis.ellipsoid import certified_set_X

    sc, p = load_setup("example2", CERTIFIED)
    res = run_episode(sc, p, duration_s=0.5, keep_columns=True)
    X = certified_set_X(p)
    z = np.hstack([res.columns["x"], res.columns["omega"] - res.columns["omega_hat"]])
    assert np.einsum("ka,ab,kb->k", z, np.linalg.inv(X), z).max() <= 1.0
    out = figures.phase_plane(res.columns, p.K, p.P1, sc.system.torque_limit,
                              tmp_path / "p_phase.png", certified_set=X)
    assert out.exists() and out.stat().st_size > 10_000
