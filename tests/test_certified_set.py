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


def test_synth_contain_x0_reports_infeasible_and_writes_nothing(tmp_path):
    """At rho = 2 with Theorem 4 (gamma = 1) kept, no common-X1 design contains x(0): exit 1,
    the JSON says so, nothing is written."""
    out = tmp_path / "c.toml"
    res = cli("synth", "--max-gain", "10", "--max-observer-gain", "100", "--observer-input",
              "applied", "--adaptive-law", "theorem2", "--leakage", "2", "--contain-x0",
              "--out", str(out), "--json")
    assert res.returncode == 1
    d = json.loads(res.stdout)
    assert d["certified"] is False and d["x0_in_certified_set"] is False
    assert "compensation_bound_Nm" in d and "certified_set" in d
    assert not out.exists()
