"""The composite controller on the real MuJoCo arm: observer convergence rate, adaptation sign,
fixed control rate, saturation, parameter drift, and bad controller files."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import place_poles

from arm_testbed.control.law import CompositeController
from arm_testbed.control.params import load_controller
from arm_testbed.model import scenario
from arm_testbed.sim.episode import run_episode
from tests.conftest import ROOT, controller_file

K_PAPER = [[-41.4571, -39.0761], [-17.9910, -15.3560], [-32.8456, -28.4849]]


def linear_arm(tmp_path: Path) -> scenario.Scenario:
    """The arm with gravity off, F = 0, d2 = 0, f = 0, ρ huge, mode 1 forever: a linear plant."""
    table = (ROOT / "models/single_link_arm.toml").read_text()
    table = table.replace("gravity_m_s2 = 9.8", "gravity_m_s2 = 0.0")
    table = table.replace("torque_limit_Nm = ", "torque_limit_Nm = 1.0e6 #")
    (tmp_path / "table.toml").write_text(table)
    scn = (ROOT / "scenarios/example2.toml").read_text()
    scn = scn.replace("models/single_link_arm.toml", str(tmp_path / "table.toml"))
    scn = scn.replace('d2 = { kind = "decaying_sine", amplitude = 0.1, decay_per_s = 1.0, '
                      'freq_rad_s = 1.0 }', 'd2 = "zero"')
    scn = scn.replace('F = { kind = "sine", amplitude = 1.0, freq_rad_s = 1.0 }', 'F = "zero"')
    scn = scn.replace('f = "x1_sin_x2"', 'f = "zero"')
    scn += "\n[rates]\ngenerator = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]\n"
    (tmp_path / "linear.toml").write_text(scn)
    return scenario.load(tmp_path / "linear.toml")


def observer_gain(mode, poles) -> np.ndarray:
    """L with eig(W + L B V) = poles: L B = l, F = W + l V (pole placement on (Wᵀ, Vᵀ))."""
    k = place_poles(mode.W.T, mode.V.T, poles).gain_matrix
    L = np.zeros((2, 2))
    L[:, 1] = -k[0] / mode.B[1, 0]
    return L


def test_observer_error_decays_at_predicted_rate(tmp_path):
    sc = linear_arm(tmp_path)
    mode = sc.system.modes[0]
    L = observer_gain(mode, [-0.5, -1.5])
    rate = np.linalg.eigvals(mode.W + L @ mode.B @ mode.V).real.max()
    np.testing.assert_allclose(rate, -0.5)
    path = controller_file(tmp_path / "c.toml", K=K_PAPER, L=L, kind="dobc")
    params = load_controller(path, sc.system, sc.physics_dt_s)
    res = run_episode(sc, params, duration_s=14.0, keep_columns=True)
    c = res.columns
    err = c["d0"] - c["d0_hat"]
    assert abs(err[0]) > 0.3  # ω̂(0) = 0 while d0(0) = V ω(0)
    window = (c["t"] >= 4.0) & (c["t"] <= 14.0)
    assert np.all(np.sign(err[window]) == np.sign(err[window][0]))  # no zero crossing
    slope = np.polyfit(c["t"][window], np.log(np.abs(err[window])), 1)[0]
    assert abs(slope - rate) <= 0.1 * abs(rate), (slope, rate)
    assert abs(err[-1]) < 1e-2 * abs(err[0])


def test_control_rate_is_independent_of_physics_step(example2):
    """T_c = 1 ms fixed; physics 0.5 ms vs 0.25 ms changes the trajectory by < 1e-3 rad."""
    fine = dataclasses.replace(example2, physics_dt_s=0.00025)
    params = load_controller(ROOT / "controllers/paper_eq53.toml", example2.system,
                             example2.physics_dt_s)
    a = run_episode(example2, params, duration_s=3.0, keep_columns=True)
    b = run_episode(fine, params, duration_s=3.0, keep_columns=True)
    assert a.recorder.rows == b.recorder.rows == 3000  # one row per control tick, both
    np.testing.assert_array_equal(a.columns["t"], b.columns["t"])
    dx = np.abs(a.columns["x"] - b.columns["x"]).max()
    assert dx < 1e-3, dx
    assert np.abs(a.columns["u"] - b.columns["u"]).max() < 0.05 * np.abs(a.columns["u"]).max()


def test_command_is_held_between_ticks(example2):
    """Physics at 0.25 ms, control at 1 ms: stepping MuJoCo one physics step at a time with the
    kernel's recorded command and matched torque held over each period reproduces its
    trajectory bit for bit, and the applied torque changes only at t_k."""
    import mujoco

    from arm_testbed.plant.matched import MatchedInputs
    from arm_testbed.plant.matched_kernel import inputs_tick
    from arm_testbed.plant.mujoco_arm import ArmPhysics

    sc = dataclasses.replace(example2, physics_dt_s=0.00025,
                             system=dataclasses.replace(example2.system, torque_limit=100.0))
    params = load_controller(ROOT / "controllers/paper_eq53.toml", sc.system, sc.physics_dt_s)
    c = run_episode(sc, params, seed=1, duration_s=1.0, keep_columns=True).columns
    spt = 4  # 1 ms control, 0.25 ms physics
    plant = ArmPhysics(sc)
    inp = MatchedInputs(sc, params.period_s)
    d = plant.data
    plant.reset(sc.system.x0, int(c["mode"][0]) - 1)
    applied = []
    tau, d0, f, wn = np.empty(1), np.empty(1), np.empty(1), np.empty((1, sc.system.r))
    for k in range(len(c["t"])):
        x = np.array([[d.qpos[0], d.qvel[0]]])
        np.testing.assert_array_equal(x[0], c["x"][k])  # the same bits, tick after tick
        mode = np.array([c["mode"][k] - 1])
        inputs_tick(c["omega"][k][None].copy(), x, mode, c["F"][k], c["d2"][k], inp.V, inp.h,
                    inp.phi, inp.gam, inp.fcode, inp.fpar, tau, d0, f, wn)
        d.ctrl[0] = c["u_applied_cmd"][k]
        d.qfrc_applied[0] = tau[0]
        for _ in range(spt):
            mujoco.mj_step(plant.arm.models[mode[0]], d)
            applied.append(float(d.actuator_force[0]))
    applied = np.array(applied).reshape(-1, spt)
    assert np.all(applied == applied[:, :1])  # constant within each period
    np.testing.assert_array_equal(applied[:, 0], c["sat_u"])
    np.testing.assert_array_equal(c["sat_u"], np.clip(c["u"], -100.0, 100.0))
    assert len(np.unique(applied[:, 0])) > 100  # and it does change from tick to tick


def test_controller_state_save_and_restore(example2):
    """The state (v, θ̂, last u) is explicit: restoring it reproduces the next ticks exactly."""
    params = load_controller(ROOT / "controllers/paper_eq53.toml", example2.system,
                             example2.physics_dt_s)
    ctrl = CompositeController(params, example2.system)
    rng = np.random.default_rng(0)
    xs = rng.normal(size=(50, 1, 2)) * 0.3
    modes = rng.integers(0, 3, size=50)
    state = ctrl.initial_state(xs[0])
    for k in range(20):
        state, _ = ctrl.update(state, xs[k], modes[k : k + 1])
    saved = state.copy()
    outs1 = []
    for k in range(20, 50):
        state, out = ctrl.update(state, xs[k], modes[k : k + 1])
        outs1.append(out.u.copy())
    state = saved
    for k in range(20, 50):
        state, out = ctrl.update(state, xs[k], modes[k : k + 1])
        np.testing.assert_array_equal(out.u, outs1[k - 20])


def test_batched_update_equals_single(example2):
    """One implementation for one and many episodes: row e of a batch equals a single run."""
    params = load_controller(ROOT / "controllers/paper_eq53.toml", example2.system,
                             example2.physics_dt_s)
    ctrl = CompositeController(params, example2.system)
    rng = np.random.default_rng(1)
    E = 6
    xs = rng.normal(size=(30, E, 2)) * 0.3
    modes = rng.integers(0, 3, size=(30, E))
    batch = ctrl.initial_state(xs[0])
    singles = [ctrl.initial_state(xs[0, e : e + 1]) for e in range(E)]
    for k in range(30):
        batch, bo = ctrl.update(batch, xs[k], modes[k])
        for e in range(E):
            singles[e], so = ctrl.update(singles[e], xs[k, e : e + 1], modes[k, e : e + 1])
            np.testing.assert_allclose(bo.u[e], so.u[0], rtol=1e-14, atol=1e-15)
            np.testing.assert_allclose(batch.theta[e], singles[e].theta[0], rtol=1e-14, atol=1e-15)


def _synth(sc):
    return load_controller(ROOT / "controllers/example2_thm4.toml", sc.system, sc.physics_dt_s)


def _quarter_rms(a: np.ndarray, which: int) -> float:
    n = len(a) // 4
    part = a[:n] if which == 0 else a[-n:]
    return float(np.sqrt(np.mean(part**2)))


def test_correct_adaptive_sign_beats_printed_sign(example2):
    """f = x1 sin x2: the approximation error shrinks along the trajectory with the correct
    sign, and the closed loop ends closer to 0 than with the paper's printed sign."""
    params = _synth(example2)
    good = run_episode(example2, params, duration_s=20.0, keep_columns=True)
    bad = run_episode(example2, dataclasses.replace(params, paper_sign=True), duration_s=20.0,
                      keep_columns=True)
    g, b = good.columns, bad.columns
    err = g["f"] - g["nn"]
    assert _quarter_rms(err, 1) < 0.5 * _quarter_rms(err, 0)
    final = slice(-2000, None)
    xg = np.linalg.norm(g["x"][final], axis=1).mean()
    xb = np.linalg.norm(b["x"][final], axis=1).mean()
    assert xg < 0.1 and xb > 5 * xg, (xg, xb)
    # the printed sign drives θ̂ the wrong way: its network error grows instead
    errb = b["f"] - b["nn"]
    assert _quarter_rms(errb, 1) > _quarter_rms(errb, 0)


def _persistent(example2):
    """Example 2 with a persistent exosystem input d2 = 0.3 sin(2t) and a fast adaptation gain."""
    from arm_testbed.model.disturbance import Signal

    return dataclasses.replace(example2, disturbances=dataclasses.replace(
        example2.disturbances, d2=Signal(kind="sine", amplitude=0.3, freq_rad_s=2.0)))


@pytest.fixture(scope="module")
def drift_runs(example2):
    sc = _persistent(example2)
    base = dataclasses.replace(_synth(sc), Q=np.eye(25) * 0.1)
    laws = {
        "theorem4": base,
        "theorem2": dataclasses.replace(base, adaptive_law="theorem2", mu=0.5),
        "projection": dataclasses.replace(base, projection_bound=1.0),
    }
    return {k: (p, run_episode(sc, p, duration_s=70.0, keep_columns=True)) for k, p in laws.items()}


def test_theorem4_law_drifts_without_leakage(drift_runs):
    """No leakage: θ̂ keeps growing under persistent excitation and the network output ends far
    beyond |f| (measured here: max |θ̂ᵀξ| ≈ 4.3 vs max |f| ≈ 0.16, ‖θ̂‖ 1.8 → 1.9 over 10–70 s)."""
    _, res = drift_runs["theorem4"]
    c = res.columns
    assert res.stop_reason is None
    assert c["theta_norm"][-1] > c["theta_norm"][10_000]
    assert np.abs(c["nn"]).max() > 10 * np.abs(c["f"]).max()


def test_sigma_modification_bounds_theta(drift_runs, example2):
    """σ-modification θ̂' = Q⁻¹(ξ s − μ θ̂): ‖θ̂‖ never exceeds sup ‖ξ s‖ / μ (from the law,
    Q = qI), and stays below the stated 0.6 over 70 s (measured ≈ 0.44)."""
    from arm_testbed.control.rbf import basis

    params, res = drift_runs["theorem2"]
    c = res.columns
    xi = basis(params.rbf, c["x"])
    B = example2.system.stacked("B")[:, :, 0]
    pb = np.einsum("sij,sj->si", params.P1, B)[c["mode"] - 1]  # P1i B_i at each tick
    s = np.einsum("kn,kn->k", c["x"], pb)  # x_kᵀ P1i B_i
    bound = np.max(np.linalg.norm(xi, axis=1) * np.abs(s)) / params.mu
    assert c["theta_norm"].max() <= bound + 1e-12
    assert c["theta_norm"].max() < 0.6
    assert c["theta_norm"][-1] < 0.1  # leakage pulls θ̂ back once x is small


def test_projection_keeps_theta_in_ball(drift_runs):
    params, res = drift_runs["projection"]
    th = res.columns["theta_norm"]
    assert th.max() <= params.projection_bound * (1 + 1e-12)
    assert th.max() > 0.99 * params.projection_bound  # the projection is active here


def test_compiled_tick_matches_the_numpy_reference(example2):
    """The compiled tick's network output equals θ̂ᵀξ(x) from the numpy basis (control/rbf.py)."""
    from arm_testbed.control.rbf import basis

    params = _synth(example2)
    ctrl = CompositeController(params, example2.system)
    rng = np.random.default_rng(2)
    x = rng.normal(size=(7, 2)) * 0.5
    state = ctrl.initial_state(x)
    state.theta[:] = rng.normal(size=state.theta.shape)
    _, out = ctrl.update(state, x, rng.integers(0, 3, size=7))
    np.testing.assert_allclose(out.nn, (state.theta * basis(params.rbf, x)).sum(axis=1),
                               rtol=1e-13, atol=1e-14)
