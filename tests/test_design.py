"""Design beyond feasibility: decay-region LMIs (Theorem 4 + 2α blocks), bisection, the
designed controller file, the settled-window metrics and the certified ellipsoids.

Real solver (Clarabel), real MuJoCo runs (short horizons), real MCAP logs."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from arm_testbed import paths
from arm_testbed.cli import main
from arm_testbed.control.params import load_controller
from arm_testbed.sim.metrics import GROUP, SETTLE_LEVEL, MetricsStream, episode_metrics
from arm_testbed.synthesis import ellipsoid, lmi, theorem4

#: The arm's design bounds: ‖K_i‖ ≤ 10 (command near ρ), ‖L‖ ≤ 100.
KAPPA, KAPPA_L = 10.0, 100.0


def _observer_max_real(system, L) -> float:
    return max(float(np.linalg.eigvals(m.W + L @ m.B @ m.V).real.max()) for m in system.modes)


# -- decay-region LMIs -------------------------------------------------------------------------
def test_observer_decay_feasible_alpha_places_every_pole(example2):
    """α_o = 0.5 is feasible within the bounds (the bisection reaches ≈ 0.85): the re-check
    names the added blocks, and numpy puts every observer pole left of −0.5."""
    r = theorem4.synthesize(example2.system, gamma=1.0, max_gain=KAPPA,
                            max_observer_gain=KAPPA_L, alpha_o=0.5)
    assert r.ok, (r.status, r.failing)
    added = [n for n in r.margins if n.startswith("observer decay region")]
    assert len(added) == example2.system.s and all(r.margins[n] > 0 for n in added)
    assert all("decay regions" in n for n in r.margins if n.startswith("Psi_"))
    assert _observer_max_real(example2.system, r.L) < -0.5
    # the same blocks built from numpy values of the written gains pass on their own
    v = lmi.numeric_vars(lmi.Vars(X=list(r.X1), S=list(r.S), R1=[None] * 3, P2=r.P2, R2=None),
                         r.K, r.L)
    assert lmi.recheck(theorem4.decay_blocks(example2.system, v, r.mu_i, 0.0, 0.5)).ok


def test_observer_decay_infeasible_alpha_is_refused(example2):
    """α_o = 2 is beyond what ‖L‖ ≤ 100 allows (bisection: infeasible above ≈ 0.86): no gains,
    and the phase-one diagnosis names a failing block."""
    r = theorem4.synthesize(example2.system, gamma=1.0, max_gain=KAPPA,
                            max_observer_gain=KAPPA_L, alpha_o=2.0)
    assert not r.ok and r.K is None
    assert r.status in ("infeasible", "infeasible_inaccurate")
    assert r.failing


def test_closed_loop_decay_block(example2):
    """α_x = 0.2 feasible: Υ11 + 2α_x X1i ≺ 0 re-checked per mode; α_x = 5 is not (‖K‖ ≤ 10)."""
    r = theorem4.synthesize(example2.system, gamma=1.0, max_gain=KAPPA,
                            max_observer_gain=KAPPA_L, alpha_x=0.2)
    assert r.ok
    cl = [n for n in r.margins if n.startswith("closed-loop decay region")]
    assert len(cl) == 3 and min(r.margins[n] for n in cl) > 0
    assert not theorem4.synthesize(example2.system, gamma=1.0, max_gain=KAPPA,
                                   max_observer_gain=KAPPA_L, alpha_x=5.0).ok


def test_synth_maximize_observer_decay_reaches_0_8(tmp_path, capsys):
    """Done-when of issue 11: `synth --theorem 4 --maximize-decay observer --max-gain 100`."""
    out = tmp_path / "fast.toml"
    rc = main(["synth", "--scenario", "example2", "--theorem", "4", "--maximize-decay",
               "observer", "--max-gain", "100", "--out", str(out), "--json"])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and d["certified"]
    assert d["observer_decay"] >= 0.8 and d["closed_loop_decay"] == 0.0
    lo, hi = d["decay_bracket"]
    assert lo == d["observer_decay"] < hi
    assert d["observer_poles_max_real"] < -d["observer_decay"]
    text = out.read_text()
    assert "[provenance.decay]" in text and "--maximize-decay observer" in text


@pytest.mark.parametrize("argv, key", [
    (["--observer-decay", "-1"], "--observer-decay"),
    (["--theorem", "2", "--maximize-decay", "observer"], "--maximize-decay"),
    (["--adaptive-law", "theorem2"], "--leakage"),
])
def test_synth_bad_decay_input(argv, key, tmp_path, capsys):
    rc = main(["synth", "--out", str(tmp_path / "x.toml"), *argv])
    err = capsys.readouterr().err
    assert rc == 2 and key in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.toml").exists()


# -- the designed controller ------------------------------------------------------------------
def test_designed_file_is_the_default_and_what_it_claims(example2):
    assert example2.controller_path.name == "example2_design.toml"
    p = load_controller(example2.controller_path, example2.system)
    assert p.observer_input == "applied" and p.adaptive_law == "theorem2" and p.mu > 0
    prov = p.provenance
    assert prov["scenario_sha256"] == example2.sha256  # regenerated for this scenario text
    assert prov["decay"]["observer_decay"] >= 0.5
    assert _observer_max_real(example2.system, p.L) < -prov["decay"]["observer_decay"]
    feas = load_controller(paths.CONTROLLERS / "example2_thm4.toml", example2.system)
    assert feas.provenance["scenario_sha256"] == example2.sha256
    assert _observer_max_real(example2.system, feas.L) > -0.1  # the slow feasibility point


def test_check_gains_reports_decay_and_certified_set(capsys):
    rc = main(["check-gains", str(paths.CONTROLLERS / "example2_design.toml"), "--json"])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and d["verdict"] == "certified"
    assert d["observer_decay"] >= 0.5 and d["closed_loop_decay"] > 0
    assert len(d["certified_levels"]) == 3 and all(c > 0 for c in d["certified_levels"])
    assert d["x0_in_certified_set"] is False  # x(0) = [0.8, 0]: |K_1 x(0)| = 4.3 > ρ = 2


# -- settled-window metrics -------------------------------------------------------------------
def _columns(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    x = np.c_[0.5 * np.exp(-t / 2.0), 0.01 * rng.standard_normal(n)]
    return dict(t=t, x=x, mode=rng.integers(1, 4, n), d0=rng.standard_normal(n),
                d0_hat=rng.standard_normal(n), f=np.sin(t), nn=0.5 * np.sin(t),
                u=3 * rng.standard_normal(n), sat_u=rng.uniform(-2, 2, n),
                theta_norm=rng.uniform(0, 1, n))


def test_settled_metrics_values_and_split_invariance():
    n = 12_345
    cols = _columns(n)
    whole = episode_metrics(cols, 2.0, settled_from_s=5.0)
    late = cols["t"] >= 5.0
    dob = cols["d0"] - cols["d0_hat"]
    nn = cols["f"] - cols["nn"]
    xn = np.linalg.norm(cols["x"], axis=1)
    assert whole["settled_from_s"] == 5.0
    assert whole["dob_err_rms_settled"] == pytest.approx(np.sqrt(np.mean(dob[late] ** 2)), 1e-12)
    assert whole["nn_err_rms_settled"] == pytest.approx(np.sqrt(np.mean(nn[late] ** 2)), 1e-12)
    assert whole["x_peak_settled"] == xn[late].max()
    assert whole["dob_err_peak_settled"] == np.abs(dob[late]).max()
    last = np.flatnonzero(xn >= SETTLE_LEVEL)[-1]
    assert whole["settle_time_s"] == cols["t"][last + 1]
    # any split of the rows into blocks gives bit-identical metrics (what replay relies on)
    rng = np.random.default_rng(1)
    for _ in range(3):
        m = MetricsStream(2.0, settled_from_s=5.0)
        i = 0
        while i < n:
            k = int(rng.integers(1, 3 * GROUP))
            m.update({key: v[i : i + k] for key, v in cols.items()})
            i += k
        assert m.result() == whole


def test_settle_time_edge_cases():
    cols = _columns(3000)
    cols["x"] = np.zeros_like(cols["x"])  # never reaches the level: settled from the start
    assert episode_metrics(cols, 2.0)["settle_time_s"] == 0.0
    cols["x"][-1] = [1.0, 0.0]  # above the level at the last row: not settled
    m = episode_metrics(cols, 2.0)
    assert m["settle_time_s"] is None
    assert m["dob_err_rms_settled"] is None  # a 3 s run ends before the 10 s window
    cols["x"][:] = 0.0
    cols["x"][GROUP - 1] = [1.0, 0.0]  # the last row above is a group's last row
    assert episode_metrics(cols, 2.0)["settle_time_s"] == cols["t"][GROUP]


def test_run_and_replay_give_the_same_settled_metrics(tmp_path, capsys):
    rc = main(["run", "--duration", "3", "--settled-from", "1", "--out", str(tmp_path),
               "--name", "s", "--json", "--no-rrd", "--no-figure"])
    ran = json.loads(capsys.readouterr().out)
    assert rc == 0 and ran["settled_from_s"] == 1.0
    for key in ("dob_err_rms_settled", "nn_err_rms_settled", "x_peak_settled"):
        assert math.isfinite(ran[key]), key
    rc = main(["replay", ran["mcap"], "--json"])
    rep = json.loads(capsys.readouterr().out)
    assert rc == 0 and rep["metrics_match_run"] is True
    for key in ("settled_from_s", "dob_err_rms_settled", "nn_err_rms_settled", "x_peak_settled",
                "settle_time_s", "dob_err_peak_settled", "nn_err_peak_settled"):
        assert rep[key] == ran[key], key


# -- certified ellipsoids ---------------------------------------------------------------------
def test_ellipsoid_level_is_the_linear_region(example2):
    """On ε(P1i, c_i) the feedback |K_i x| reaches ρ exactly on the boundary, never beyond."""
    p = load_controller(paths.CONTROLLERS / "example2_design.toml", example2.system)
    rho = example2.system.torque_limit
    lv = ellipsoid.levels(p.K, p.P1, rho)
    for i in range(3):
        b = ellipsoid.boundary(p.P1[i], float(lv[i]), points=2000)
        quad = np.einsum("mi,ij,mj->m", b, p.P1[i], b)
        assert np.allclose(quad, lv[i], rtol=1e-9)
        assert np.abs(b @ p.K[i]).max() == pytest.approx(rho, rel=1e-4)
        assert bool(ellipsoid.inside(0.999 * b[0], i, p.P1, lv))
        assert not bool(ellipsoid.inside(1.001 * b[0], i, p.P1, lv))
    assert not ellipsoid.inside(example2.system.x0, example2.system.initial_mode, p.P1, lv)


def test_ellipsoid_row_test_and_compiled_tick_test_agree(example2):
    p = load_controller(paths.CONTROLLERS / "example2_design.toml", example2.system)
    lv = ellipsoid.levels(p.K, p.P1, example2.system.torque_limit)
    rng = np.random.default_rng(3)
    x = rng.uniform(-0.4, 0.4, (500, 2))
    mode = rng.integers(0, 3, 500)
    ins = ellipsoid.inside(x, mode, p.P1, lv)
    assert 0 < ins.sum() < 500
    left = np.zeros(500, dtype=bool)
    alive = np.ones(500, dtype=bool)
    ellipsoid.mark_left(x, mode, alive, p.P1, lv, left)
    assert np.array_equal(left, ~ins)
    assert ellipsoid.ever_left(x, mode, p.P1, lv)
    assert not ellipsoid.ever_left(x[ins], mode[ins], p.P1, lv)


def test_sweep_reports_the_fraction_that_left_the_certified_set(example2, tmp_path, capsys):
    """`sweep --json`: the certified levels of the controller and the fraction of episodes that
    ever left ε(P1i, c_i). The shipped x(0) = [0.8, 0] is outside: every episode left (at t = 0).
    From x(0) = [0.3, 0] (inside mode 1's set) some leave after a jump into mode 2, whose set is
    smaller; the block-wise check in the sweep agrees with the tick-by-tick check of the traces."""
    from arm_testbed.commands.runner import load_setup
    from arm_testbed.sim.batch_episodes import run_batch
    from arm_testbed.sim.episode import draw_exogenous
    from arm_testbed.sim.montecarlo import episode_seed, sweep

    p = load_controller(paths.CONTROLLERS / "example2_design.toml", example2.system)
    lv = ellipsoid.levels(p.K, p.P1, example2.system.torque_limit)
    assert not ellipsoid.inside(example2.system.x0, example2.system.initial_mode, p.P1, lv)
    rc = main(["sweep", "--episodes", "3", "--duration", "0.5", "--out", str(tmp_path), "--json"])
    s = json.loads(capsys.readouterr().out)
    assert rc == 0 and s["episodes"] == 3
    assert s["certified_levels"] == pytest.approx(lv.tolist(), rel=1e-12)
    assert 0.0 <= s["left_certified_fraction"] <= 1.0
    assert s["left_certified_fraction"] == 1.0  # all start outside
    assert s["design_gamma"] == p.gamma and s["l2_gain_p95"] is not None  # reported beside it

    scn = tmp_path / "inside.toml"
    scn.write_text((paths.SCENARIOS / "example2.toml").read_text() + "\n[initial]\nx = [0.3, 0.0]\n")
    sc, params = load_setup(str(scn), None, {})
    assert ellipsoid.inside(sc.system.x0, sc.system.initial_mode, params.P1, lv)
    E, T = 4, 3.0
    res = sweep(str(scn), None, {}, workers=1, episodes=E, seed=5, duration_s=T, l2_episodes=1,
                unit_episodes=3)
    left = res.left_certified
    assert left.shape == (E,) and res.summary()["left_certified_fraction"] == left.mean()
    assert 0 < left.sum() < E, "expected some episodes to stay inside and some to leave"
    exos = [draw_exogenous(sc, episode_seed(5, e), T) for e in range(E)]
    st = run_batch(sc, params, exos, T, 1, 10, nthread=1, trace=True)
    by_tick = [ellipsoid.ever_left(st.trace["x"][e], st.trace["mode"][e], params.P1, lv)
               for e in range(E)]
    assert st.left_certified.tolist() == by_tick == left.tolist()
