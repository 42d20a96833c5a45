"""The standard baselines as plug-in TOMLs (controllers/lqr.toml, pid.toml, mpc.toml, hinf.toml):
their gains checked independently, each run on the real MuJoCo arm through `run` and `sweep`, the
MPC's constraints and determinism, bad parameters one line and exit 2."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import scipy.linalg
from conftest import ROOT, write

from arm_testbed import paths
from arm_testbed.cli import main
from arm_testbed.control.lqr import PerModeLQR, design_model, load_model
from arm_testbed.control.mpc import LinearMPC
from arm_testbed.control.pid import AntiWindupPID
from arm_testbed.control.plugin import load_plugin, load_plugin_toml, read_params
from arm_testbed.model import scenario
from arm_testbed.model.discretize import zoh
from arm_testbed.sim.episode import run_episode
from arm_testbed.synthesis import hinf_design

BASELINES = ("lqr.toml", "pid.toml", "mpc.toml", "hinf.toml")
CLASSES = ("PerModeLQR", "AntiWindupPID", "LinearMPC", "HinfStateFeedback")


def cli_json(capsys, *args: str) -> tuple[int, dict | None, str]:
    rc = main(list(args))
    cap = capsys.readouterr()
    return rc, (json.loads(cap.out) if cap.out.strip() else None), cap.err


def _lqr() -> PerModeLQR:
    return PerModeLQR(**read_params(ROOT / "controllers" / "lqr.toml")[0])


# -- LQR: the gains against scipy's Riccati solver -----------------------------------------------
@pytest.mark.parametrize("gravity", [False, True])
def test_lqr_gains_solve_the_riccati_equation_and_stabilise_each_mode(gravity):
    kw = read_params(ROOT / "controllers" / "lqr.toml")[0]
    c = PerModeLQR(**{**kw, "linearize_gravity": gravity})
    system = load_model(kw["model"])
    assert len(c.K) == system.s == 3
    for i in range(system.s):
        A, B = design_model(system, i, gravity)
        phi, gam = zoh(A, B, c.period_s)  # the design model at T_c, from the mode table
        assert np.array_equal(phi, c.Phi[i]) and np.array_equal(gam, c.Gam[i])
        P_ref = scipy.linalg.solve_discrete_are(phi, gam, c.Q, c.R)  # LAPACK, independent
        P = c.P[i]
        assert np.allclose(P, P_ref, rtol=1e-8, atol=0.0)
        # the Riccati residual, in numpy
        resid = (phi.T @ P @ phi - phi.T @ P @ gam @ np.linalg.solve(c.R + gam.T @ P @ gam,
                 gam.T @ P @ phi) + c.Q - P)
        assert np.max(np.abs(resid)) <= 1e-9 * np.max(np.abs(P))
        K_ref = np.linalg.solve(c.R + gam.T @ P_ref @ gam, gam.T @ P_ref @ phi)
        assert np.allclose(c.K[i], K_ref, rtol=1e-7, atol=0.0)
        assert max(abs(np.linalg.eigvals(phi - gam @ c.K[i]))) < 1.0  # Φ − ΓK: stable


def test_lqr_gains_follow_the_mode_table(tmp_path):
    """The numbers come from models/: a heavier payload inertia in the table changes K."""
    text = (ROOT / "models" / "single_link_arm.toml").read_text()
    assert "inertia_kgm2 = 15.0" in text
    model = write(tmp_path, "arm.toml", text.replace("inertia_kgm2 = 15.0", "inertia_kgm2 = 30.0"))
    kw = read_params(ROOT / "controllers" / "lqr.toml")[0]
    a, b = _lqr(), PerModeLQR(**{**kw, "model": str(model)})
    assert not np.array_equal(a.K[0], b.K[0]) and np.array_equal(a.K[1], b.K[1])
    assert b.K[0][0, 1] > a.K[0][0, 1]  # more inertia, more rate feedback


# -- PID: back-calculation keeps the integrator bounded while saturated ----------------------------
def test_pid_back_calculation_bounds_the_integrator():
    kw = read_params(ROOT / "controllers" / "pid.toml")[0]
    held, free = AntiWindupPID(**kw), AntiWindupPID(**{**kw, "tracking_time_s": 1e9})
    x = np.array([0.8, 0.0])  # held away from the set point: the command saturates throughout
    for c in (held, free):
        c.reset(x, 0)
    for k in range(20_000):  # 20 s at 1 kHz
        assert held.step(k * 1e-3, x, 0) < -held.limit and free.step(k * 1e-3, x, 0) < -held.limit
    e, g = -0.8, held.mgl[0] * np.sin(0.8)
    # İ = k_i e + (−ρ − v)/T_t = 0 with v = k_p e + I + g: the integrator rests at I*
    rest = -held.limit - held.kp * e - g + held.tt * held.ki * e
    assert abs(held.integral - rest) < 1e-2 * max(1.0, abs(rest))
    assert free.integral == pytest.approx(held.ki * e * 20.0, rel=1e-3)  # without: winds up


# -- each baseline through the commands ------------------------------------------------------------
@pytest.mark.parametrize("toml", BASELINES)
def test_baseline_run_regulates(toml, capsys, tmp_path):
    rc, s, err = cli_json(capsys, "run", "--controller", f"controllers/{toml}", "--scenario",
                          "example2", "--duration", "3", "--seed", "2", "--out", str(tmp_path),
                          "--json")
    assert rc == 0, err
    assert s["status"] == "ok" and s["plugin"]["params_file"] == f"controllers/{toml}"
    assert s["plugin"]["spec"].split(":")[1] in CLASSES
    assert s["x_final"] < 0.8  # |x1(0)| = 0.8 rad: heading back to the origin
    assert 0.0 <= s["saturation_fraction"] <= 1.0


@pytest.mark.parametrize("toml", BASELINES)
def test_baseline_sweep(toml, capsys, tmp_path):
    args = ("sweep", "--controller", f"controllers/{toml}", "--episodes", "2", "--duration",
            "0.4", "--workers", "1", "--out", str(tmp_path), "--json")
    rc, s, err = cli_json(capsys, *args)
    assert rc == 0, err
    assert s["engine"] == "episodes" and s["episodes"] == 2 and s["failures"] == 0
    rc, again, _ = cli_json(capsys, *args[:-1], "--name", "again", "--json")
    assert again["x_final_quantiles"] == s["x_final_quantiles"]  # deterministic


# -- every baseline: an Example-2 episode with finite state, the torque within ρ -----------------
def _spec(sc, toml: str, **over):
    base = load_plugin_toml(paths.CONTROLLERS / toml, physics_dt_s=sc.physics_dt_s)
    return load_plugin(base.spec, physics_dt_s=sc.physics_dt_s, kwargs={**base.kwargs, **over})


def _from(sc, x0):
    return dataclasses.replace(sc, system=dataclasses.replace(sc.system, x0=np.asarray(x0, float)))


@pytest.mark.parametrize("toml", BASELINES)
def test_baseline_episode_is_finite_and_within_rho(toml):
    sc = scenario.load("example2")
    res = run_episode(sc, _spec(sc, toml), seed=3, duration_s=2.0, keep_columns=True)
    c, rho = res.columns, sc.system.torque_limit
    assert res.stop_reason is None and np.all(np.isfinite(c["x"])) and np.all(np.isfinite(c["u"]))
    assert np.max(np.abs(c["sat_u"])) <= rho  # the actuator's torque
    if toml == "mpc.toml":  # the MPC's own command keeps |u| ≤ ρ (to OSQP's tolerance)
        assert np.max(np.abs(c["u"])) <= rho * (1 + 1e-4)


# -- MPC -------------------------------------------------------------------------------------------
def _mpc(**over) -> LinearMPC:
    return LinearMPC(**{**read_params(ROOT / "controllers" / "mpc.toml")[0], **over})


def test_mpc_without_active_constraints_moves_as_lqr():
    """Near the origin no bound is active: the first move is the terminal Riccati gain's."""
    c = _mpc()
    c.reset(np.zeros(2), 0)
    for mode in range(3):
        x = np.array([2e-3, -1e-3])
        u = c.step(0.0, x, mode)
        k1, k2 = c.K[mode]
        assert u == pytest.approx(-(k1 * x[0] + k2 * x[1]), rel=1e-3)
    assert c.fallbacks == 0


def test_mpc_falls_back_to_saturated_lqr_when_the_bounds_cannot_be_kept():
    c = _mpc()
    c.reset(np.zeros(2), 0)
    x = np.array([1.3, 1.0])  # beyond x1_max and leaving: no |u| ≤ ρ brings x1 back in one step
    u = c.step(0.0, x, 0)
    k1, k2 = c.K[0]
    assert c.fallbacks == 1 and u == max(-(k1 * 1.3 + k2 * 1.0), -c.limit)
    assert c.signals()["mpc_fallbacks"] == 1.0


def test_mpc_keeps_its_angle_bound_where_the_free_loop_overshoots():
    """From x1 = −1 rad a loop with little rate weight overshoots the origin by ≈ 0.25 rad; with
    x1_max = 0.2 rad and a horizon that sees the stop (60 × 0.05 s) the MPC brakes in time."""
    sc = _from(scenario.load("example2"), [-1.0, 0.0])
    over = {"q_x1": 3e4, "q_x2": 1.0, "period_s": 0.05, "horizon": 60}
    free = run_episode(sc, _spec(sc, "mpc.toml", **over, x1_min=-10.0, x1_max=10.0), seed=2,
                       duration_s=5.0, keep_columns=True).columns
    held = run_episode(sc, _spec(sc, "mpc.toml", **over, x1_max=0.2), seed=2, duration_s=5.0,
                       keep_columns=True).columns
    assert free["x"][:, 0].max() > 0.25
    assert held["x"][:, 0].max() <= 0.2


def test_mpc_is_deterministic_bit_for_bit():
    """Two episodes, and the same object reset and run again, log the same bits."""
    sc = scenario.load("example2")
    spec = _spec(sc, "mpc.toml")
    a = run_episode(sc, spec, seed=4, duration_s=1.5, keep_columns=True).columns
    b = run_episode(sc, spec, seed=4, duration_s=1.5, keep_columns=True).columns
    obj = spec.make()
    run_episode(sc, obj, seed=5, duration_s=0.5)
    c = run_episode(sc, obj, seed=4, duration_s=1.5, keep_columns=True).columns
    assert "signals/mpc_iterations" in a
    for key in a:
        assert a[key].tobytes() == b[key].tobytes() == c[key].tobytes(), key


# -- H∞: the stored gain is the design's, and it certifies every mode ------------------------------
def _hinf_record() -> dict:
    return read_params(ROOT / "controllers" / "hinf.toml")[0]


def _design_args(kw: dict) -> dict:
    return {k: kw[k] for k in ("q_x1", "q_x2", "r", "max_gain", "model", "linearize_gravity")}


def test_hinf_gains_regenerate_from_their_design():
    kw = _hinf_record()
    d = hinf_design.design(**_design_args(kw))
    assert np.allclose(d.K, kw["K"], rtol=1e-4, atol=0.0)
    assert d.gamma == pytest.approx(kw["gamma"], rel=1e-5)
    assert np.linalg.norm(kw["K"]) <= kw["max_gain"] * (1 + 1e-6)


def test_hinf_gains_pass_the_closed_loop_check_for_every_mode():
    kw = _hinf_record()
    K, gamma = np.array(kw["K"]), kw["gamma"]
    d = hinf_design.design(**_design_args(kw))
    # the LMI in numpy with the design's X and the stored K, γ: negative definite in every mode
    margin = hinf_design.recheck(K, gamma * (1 + 1e-4), d.X, kw["q_x1"], kw["q_x2"], kw["r"],
                                 kw["model"], kw["linearize_gravity"])
    assert margin < 0
    cq = np.diag([np.sqrt(kw["q_x1"]), np.sqrt(kw["q_x2"])])
    for A, B, Bw in hinf_design.mode_data(kw["model"], kw["linearize_gravity"]):
        Acl = A - B @ K.reshape(1, 2)
        assert max(np.linalg.eigvals(Acl).real) < 0  # Hurwitz
        phi, gam = zoh(A, B, kw["period_s"])  # and the sampled loop at T_c
        assert max(abs(np.linalg.eigvals(phi - gam @ K.reshape(1, 2)))) < 1
        # independent of the LMI: the peak of σ_max(T_zw(jω)) over a frequency grid ≤ γ
        Cz = np.vstack([cq, -np.sqrt(kw["r"]) * K.reshape(1, 2)])
        peak = max(np.linalg.svd(Cz @ np.linalg.solve(1j * w * np.eye(2) - Acl, Bw),
                                 compute_uv=False)[0] for w in np.logspace(-4, 4, 2000))
        assert peak <= gamma * (1 + 1e-6)


# -- bad parameters: one line, exit 2 --------------------------------------------------------------
BAD = {
    "lqr.toml": [("\nr = ", "\nr = -1.0 #", "r must be positive"),
                 ("\nq_x1 = ", "\nq_x1 = -1.0 #", "q_x1, q_x2 must be non-negative"),
                 ('model = "models/single_link_arm.toml"', 'model = "models/nope.toml"',
                  "model file not found"),
                 ("period_s = 0.001", "period_s = 0.001\ngain = 3.0", "gain")],
    "pid.toml": [("\nki = ", "\nki = -1.0 #", "ki must be a non-negative number"),
                 ("period_s = 0.001", "period_s = 0.001\ntracking_time_s = 0.0",
                  "tracking_time_s must be positive")],
    "mpc.toml": [("\nhorizon = ", "\nhorizon = 0 #", "horizon must be a positive integer"),
                 ("\nx1_min = ", "\nx1_min = 2.0 #", "x1_min must be below x1_max"),
                 ("\nr = ", "\nr = 0.0 #", "r must be positive")],
    "hinf.toml": [("\nK = ", "\nK = [1.0] #", "K must be two finite numbers"),
                  ("\ngamma = ", "\ngamma = -1.0 #", "gamma must be positive")],
}


@pytest.mark.parametrize(("toml", "case"), [(t, c) for t, cs in BAD.items() for c in cs])
def test_bad_params_are_one_line_exit_2(toml, case, capsys, tmp_path):
    old, new, message = case
    text = (ROOT / "controllers" / toml).read_text()
    assert old in text
    bad = write(tmp_path, toml, text.replace(old, new, 1))
    rc = main(["run", "--controller", str(bad), "--duration", "0.1", "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and str(bad) in err and message in err, err
    assert "Traceback" not in err
