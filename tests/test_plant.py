"""The MuJoCo arm against the paper's model (eq. 51), mode switching, and the ODE reference."""

from __future__ import annotations

import mujoco
import numpy as np

from arm_testbed.control.params import load_controller
from arm_testbed.model import markov
from arm_testbed.plant.analytic import arm_acceleration, mjs_xdot, uncertainty_torque_gain
from arm_testbed.plant.mujoco_arm import ArmPhysics, MujocoArm
from arm_testbed.plant.ode import OdePlant
from arm_testbed.sim.episode import Exogenous, run_episode
from tests.conftest import ROOT, inertia_matrix


def test_mujoco_acceleration_matches_eq51(example2):
    """≥ 1000 random states × all modes, random disturbances, u inside and outside ±ρ."""
    system = example2.system
    arm = MujocoArm(example2.model_path, system, example2.physics_dt_s)
    h = uncertainty_torque_gain(system)
    rng = np.random.default_rng(0)
    rho = system.torque_limit
    worst, checked = 0.0, 0
    for i, model in enumerate(arm.models):
        d = mujoco.MjData(model)
        for _ in range(400):
            x = rng.uniform([-np.pi, -5.0], [np.pi, 5.0])
            omega = rng.normal(size=system.r)
            F = rng.uniform(-1, 1)
            u = rng.uniform(-3 * rho, 3 * rho)
            f = rng.normal()
            d0 = float(system.modes[i].V[0] @ omega)
            d.qpos[0], d.qvel[0] = x
            d.ctrl[0] = u
            d.qfrc_applied[0] = d0 + f + F * (h[i] @ x)
            mujoco.mj_forward(model, d)
            applied = float(np.clip(u, -rho, rho))
            assert d.actuator_force[0] == applied  # saturation is the actuator's
            want = arm_acceleration(system, i, x, applied, d0, f, F)
            want_mjs = mjs_xdot(system, i, x, omega, applied, F, np.sin(x[0]), f)
            assert np.isclose(want_mjs[0], x[1]) and np.isclose(want_mjs[1], want, rtol=1e-12)
            rel = abs(d.qacc[0] - want) / max(abs(want), 1e-12)
            worst = max(worst, rel)
            np.testing.assert_allclose(inertia_matrix(model, d)[0, 0], system.arm.inertia_kgm2[i], rtol=1e-12)
            checked += 1
    assert checked >= 1000
    assert worst <= 1e-9, worst


def test_mode_models_have_exact_inertia_and_gravity(example2):
    system = example2.system
    arm = MujocoArm(example2.model_path, system, example2.physics_dt_s)
    for i, model in enumerate(arm.models):
        d = mujoco.MjData(model)
        d.qpos[0] = 0.7
        mujoco.mj_forward(model, d)
        J, m = system.arm.inertia_kgm2[i], system.arm.payload_mass_kg[i]
        M = inertia_matrix(model, d)
        assert M.shape == (1, 1) and abs(M[0, 0] - J) < 1e-12 * J
        grav = m * 9.8 * 0.2 * np.sin(0.7)
        assert abs(d.qfrc_bias[0] - grav) < 1e-12
        assert model.body_subtreemass[arm.link_id] > m  # mj_setConst refreshed derived fields
        lo, hi = model.actuator_ctrlrange[arm.motor_id]
        assert (lo, hi) == (-system.torque_limit, system.torque_limit)


def test_switches_change_inertia_without_state_jump(example2):
    params = load_controller(ROOT / "controllers/paper_eq53.toml", example2.system,
                             example2.physics_dt_s)
    plant = ArmPhysics(example2)
    exo = markov.sample_path(example2.system.true_rates, 0, 30.0, np.random.default_rng(3))
    assert exo.n_switches >= 3
    ex = Exogenous(seed=3, generator=example2.system.true_rates, rates_drawn=False, path=exo)
    res = run_episode(example2, params, duration_s=30.0, plant=plant, exogenous=ex, keep_columns=True)
    cols = res.columns
    modes = cols["mode"] - 1
    switch_ticks = np.flatnonzero(np.diff(modes)) + 1
    assert len(switch_ticks) >= 3
    x = cols["x"]
    dx = np.abs(np.diff(x, axis=0)).max(axis=0)
    for k in switch_ticks:
        # the state is continuous: the step across a switch is no bigger than ordinary steps
        assert np.all(np.abs(x[k] - x[k - 1]) <= dx + 1e-12)
    # the model in use after each switch has the new inertia
    for k in switch_ticks[:3]:
        i = modes[k]
        d = mujoco.MjData(plant.arm.models[i])
        mujoco.mj_forward(plant.arm.models[i], d)
        M = inertia_matrix(plant.arm.models[i], d)
        assert abs(M[0, 0] - example2.system.arm.inertia_kgm2[i]) < 1e-12 * 15
    # the recorded modes follow the sampled path on the tick grid
    np.testing.assert_array_equal(modes, exo.mode_at(cols["t"]))


def test_holding_times_match_generator():
    Q = np.array([[-0.8, 0.5, 0.3], [0.1, -0.2, 0.1], [0.05, 0.05, -0.1]])
    rng = np.random.default_rng(11)
    path = markov.sample_path(Q, 0, 2.0e5, rng)
    assert path.n_switches >= 20000
    hold = np.diff(path.times)
    state = path.modes[:-1]
    for i in range(3):
        mean = hold[state == i].mean()
        assert abs(mean - (-1.0 / Q[i, i])) <= 0.05 * (-1.0 / Q[i, i]), (i, mean)
    # jump chain: from mode 0, P(0→1) = 0.5/0.8
    nxt = path.modes[1:][state == 0]
    assert abs(np.mean(nxt == 1) - 0.625) < 0.03


def test_completion_is_valid_and_seeded(example2):
    rates = example2.system.rates
    a = markov.complete(rates, np.random.default_rng(5))
    b = markov.complete(rates, np.random.default_rng(5))
    assert np.array_equal(a, b)
    assert rates.admits(a)
    np.testing.assert_allclose(a.sum(axis=1), 0.0, atol=1e-12)
    off = a[~np.eye(3, dtype=bool)]
    assert np.all(off >= 0)


def test_ode_reference_agrees_with_mujoco(example2):
    params = load_controller(ROOT / "controllers/paper_eq53.toml", example2.system,
                             example2.physics_dt_s)
    a = run_episode(example2, params, duration_s=2.0, keep_columns=True)
    b = run_episode(example2, params, duration_s=2.0, plant=OdePlant(example2), keep_columns=True)
    np.testing.assert_allclose(a.columns["x"], b.columns["x"], atol=2e-4)
    np.testing.assert_allclose(a.columns["omega"], b.columns["omega"], atol=1e-5)
    np.testing.assert_allclose(a.columns["link_quat"], b.columns["link_quat"], atol=1e-4)


def test_saturation_is_in_the_actuator(example2):
    from dataclasses import replace

    sc = replace(example2, system=replace(example2.system, torque_limit=0.3))
    params = load_controller(ROOT / "controllers/paper_eq53.toml", sc.system, sc.physics_dt_s)
    res = run_episode(sc, params, duration_s=1.0, keep_columns=True)
    c = res.columns
    assert np.max(np.abs(c["sat_u"])) <= 0.3
    assert np.max(np.abs(c["u"])) > 0.3
    np.testing.assert_array_equal(c["sat_u"], np.clip(c["u"], -0.3, 0.3))
    np.testing.assert_allclose(c["d3"], c["sat_u"] - c["u"])
    assert np.any(c["d3"] != 0)
