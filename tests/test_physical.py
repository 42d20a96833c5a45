"""The physical testbed's stages, each in isolation: the measurement chain (encoder, noise,
finite-difference velocity, delay), the command delay line, the mode as the controller sees it,
and MuJoCo's own actuator filter and joint friction on the real arm model."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
import pytest

from arm_testbed.errors import InputError
from arm_testbed.model import scenario
from arm_testbed.model.mode_observation import EXACT, ModeObservationConfig, believed_schedule
from arm_testbed.plant import actuation, sensing
from arm_testbed.plant.mujoco_arm import MujocoArm
from tests.conftest import ROOT

T = 0.001  # control period (s)


def run_chain(cfg: sensing.SensingConfig, q: np.ndarray, qd: np.ndarray,
              noise: np.ndarray | None = None) -> np.ndarray:
    """The chain over a sequence of sensor readings: measured (K, 2)."""
    p = cfg.params(T)
    state = np.zeros(cfg.state_size())
    out = np.empty(2)
    noise = np.zeros((len(q), sensing.NOISE_PER_TICK)) if noise is None else noise
    y = np.empty((len(q), 2))
    for k in range(len(q)):
        sensing.measure(q[k], qd[k], noise[k], p, state, out)
        y[k] = out
    return y


# -- sensing -------------------------------------------------------------------------------
def test_ideal_chain_is_exact():
    rng = np.random.default_rng(3)
    q, qd = rng.normal(size=200), rng.normal(size=200)
    y = run_chain(sensing.IDEAL, q, qd, noise=rng.normal(size=(200, 2)))
    assert np.array_equal(y[:, 0], q) and np.array_equal(y[:, 1], qd)
    assert not sensing.IDEAL.needs_noise


def test_encoder_quantises_the_angle_in_counts():
    cfg = sensing.SensingConfig(counts_per_rev=1024)
    step = 2 * math.pi / 1024
    q = np.linspace(0.0, 0.05, 5001)  # a slow ramp across ~8 counts
    y = run_chain(cfg, q, np.zeros_like(q))[:, 0]
    counts = y / step
    assert np.allclose(counts, np.round(counts), atol=1e-9)  # only whole counts
    assert np.max(np.abs(y - q)) <= step / 2 + 1e-12
    jumps = np.diff(y)[np.diff(y) != 0]
    assert len(jumps) == 8 and np.allclose(jumps, step)  # the step is visible, one count each


def test_noise_has_the_configured_std():
    cfg = sensing.SensingConfig(pos_noise_std_rad=0.01, vel_noise_std_rad_s=0.2)
    assert cfg.needs_noise
    n = 20000
    noise = np.random.default_rng(7).standard_normal((n, 2))
    q = np.full(n, 0.3)
    y = run_chain(cfg, q, np.zeros(n), noise)
    assert np.std(y[:, 0] - q) == pytest.approx(0.01, rel=0.03)
    assert np.std(y[:, 1]) == pytest.approx(0.2, rel=0.03)
    assert np.array_equal(y[:, 0], q + 0.01 * noise[:, 0])  # this tick's draws, in order


def test_finite_difference_velocity_is_low_pass_filtered():
    tau = 0.02
    cfg = sensing.SensingConfig(velocity_from_encoder=True, vel_filter_tau_s=tau)
    K = 400
    t = np.arange(K) * T
    q = 0.5 * t  # constant 0.5 rad/s from tick 0
    y = run_chain(cfg, q, np.full(K, 123.0))[:, 1]  # the tachometer reading is ignored
    assert y[0] == 0.0  # no previous sample on the first tick
    # the filter's exact discrete step response: 0.5 (1 − exp(−k T / τ)), 63 % at k T = τ
    k = np.arange(K)
    assert np.allclose(y, 0.5 * (1 - np.exp(-k * T / tau)), rtol=0, atol=1e-9)
    assert y[int(round(tau / T))] == pytest.approx(0.5 * (1 - math.exp(-1)), abs=1e-9)
    assert y[-1] == pytest.approx(0.5, rel=1e-6)
    unfiltered = run_chain(sensing.SensingConfig(velocity_from_encoder=True), q, np.zeros(K))
    assert np.allclose(unfiltered[1:, 1], 0.5, atol=1e-9)


def test_measurement_delay_shifts_by_k_ticks():
    k = 7
    cfg = sensing.SensingConfig(delay_ticks=k)
    rng = np.random.default_rng(1)
    q, qd = rng.normal(size=100), rng.normal(size=100)
    y = run_chain(cfg, q, qd)
    assert np.array_equal(y[k:, 0], q[:-k]) and np.array_equal(y[k:, 1], qd[:-k])
    assert np.all(y[:k, 0] == q[0]) and np.all(y[:k, 1] == qd[0])  # the first sample until then


# -- actuation -----------------------------------------------------------------------------
@pytest.mark.parametrize("delay", [0, 1, 5])
def test_computation_delay_shifts_u_by_k_ticks(delay):
    cfg = actuation.ActuationConfig(computation_delay_ticks=delay)
    line = np.zeros(cfg.state_size())
    u = np.random.default_rng(2).normal(size=50)
    applied = np.array([actuation.delayed_command(k, u[k], delay, line) for k in range(50)])
    assert np.array_equal(applied[delay:], u[: 50 - delay])
    assert np.all(applied[:delay] == 0.0)


# -- mode observation ----------------------------------------------------------------------
STARTS = np.array([0, 1000, 1500, 1520, 4000], dtype=np.int64)
MODES = np.array([0, 1, 2, 0, 1], dtype=np.int64)


def test_exact_observation_is_the_plant_mode_and_draws_nothing():
    rng = np.random.default_rng(5)
    before = rng.bit_generator.state
    s, m = believed_schedule(EXACT, STARTS, MODES, T, rng)
    assert np.array_equal(s, STARTS) and np.array_equal(m, MODES)
    assert rng.bit_generator.state == before


def test_delayed_observation_switches_after_the_delay():
    cfg = ModeObservationConfig(kind="delayed", delay_s=0.1)  # 100 ticks
    rng = np.random.default_rng(5)
    before = rng.bit_generator.state
    s, m = believed_schedule(cfg, STARTS, MODES, T, rng)
    assert rng.bit_generator.state == before  # a fixed delay draws nothing
    # 1500 → mode 2 is overtaken by 1520 → mode 0 (both still undetected): detected 1600, 1620
    assert s.tolist() == [0, 1100, 1600, 1620, 4100]
    assert m.tolist() == [0, 1, 2, 0, 1]


def test_exponential_detection_delay_has_the_configured_mean():
    cfg = ModeObservationConfig(kind="delayed", delay_s=0.05, delay_distribution="exponential")
    starts = np.arange(0, 2_000_000, 1000, dtype=np.int64)  # switches every second
    modes = np.arange(len(starts)) % 3
    s, m = believed_schedule(cfg, starts, modes, T, np.random.default_rng(11))
    assert len(s) == len(starts)  # 50 ms ≪ 1 s: nothing is overtaken
    lag_s = (s[1:] - starts[1:]) * T
    assert np.all(lag_s >= 0)
    assert np.mean(lag_s) == pytest.approx(0.05 + T / 2, rel=0.05)  # rounded up to the tick
    again = believed_schedule(cfg, starts, modes, T, np.random.default_rng(11))
    assert np.array_equal(again[0], s)


def test_hidden_observation_confusion_frequencies():
    P = ((0.8, 0.15, 0.05), (0.1, 0.7, 0.2), (0.0, 0.3, 0.7))
    cfg = ModeObservationConfig(kind="hidden", confusion=P, observation_period_s=0.01)
    n_ticks = 3_000_000
    starts = np.arange(0, n_ticks, 10_000, dtype=np.int64)  # r switches every 10 s
    modes = np.arange(len(starts)) % 3
    s, m = believed_schedule(cfg, starts, modes, T, np.random.default_rng(4), n_ticks=n_ticks)
    report = np.arange(0, n_ticks, 10)
    sigma = m[np.searchsorted(s, report, side="right") - 1]
    r = modes[np.searchsorted(starts, report, side="right") - 1]
    freq = np.array([[np.mean(sigma[r == i] == j) for j in range(3)] for i in range(3)])
    assert np.allclose(freq, np.array(P), atol=0.01)
    assert np.all(np.diff(s) > 0) and np.all(m[1:] != m[:-1])  # a merged schedule


# -- MuJoCo's actuator filter and joint friction -------------------------------------------
@pytest.fixture(scope="module")
def example2():
    return scenario.load("example2")


def _arm(sc, **act) -> MujocoArm:
    return MujocoArm(sc.model_path, sc.system, sc.physics_dt_s, actuation.ActuationConfig(**act))


def test_ideal_actuation_compiles_the_mjcf_unchanged(example2):
    arm = _arm(example2)
    m = arm.models[0]
    assert m.na == 0 and m.actuator_dyntype[arm.motor_id] == mujoco.mjtDyn.mjDYN_NONE
    assert m.dof_frictionloss[0] == 0.0


def test_motor_lag_is_mujocos_filter_with_the_time_constant(example2):
    tau = 0.02
    arm = _arm(example2, time_constant_s=tau)
    m, d = arm.models[0], arm.data
    assert m.na == 1 and m.actuator_dynprm[arm.motor_id, 0] == tau
    assert m.actuator_dyntype[arm.motor_id] == mujoco.mjtDyn.mjDYN_FILTEREXACT
    arm.reset(np.zeros(2), 0)
    d.ctrl[0] = 1.0  # a 1 N·m step command
    n = int(round(tau / example2.physics_dt_s))
    mujoco.mj_step(m, d, n)
    assert d.act[0] == pytest.approx(1 - math.exp(-1), abs=1e-9)  # 63 % at t = τ, exactly
    # the force of the last step is the activation at its start (one physics step behind)
    assert d.actuator_force[0] == pytest.approx(1 - math.exp(-(n - 1) / n), abs=1e-9)
    mujoco.mj_step(m, d, 9 * n)
    assert d.actuator_force[0] == pytest.approx(1.0, abs=1e-3)
    d.ctrl[0] = 50.0  # beyond ρ: the filter follows the clamped command
    mujoco.mj_step(m, d, 20 * n)
    assert abs(d.actuator_force[0]) <= arm.rho + 1e-12


def test_coulomb_friction_holds_the_joint_below_its_level(example2):
    fric = 0.3
    for i in range(example2.system.s):
        arm = _arm(example2, coulomb_friction_Nm=fric)
        m, d = arm.models[i], arm.data
        assert m.dof_frictionloss[0] == fric
        arm.reset(np.zeros(2), i)
        d.ctrl[0] = 0.5 * fric  # below the friction: stiction holds (up to MuJoCo's softness)
        mujoco.mj_step(m, d, 4000)  # 2 s
        assert abs(d.qpos[0]) < 1e-3 and abs(d.qvel[0]) < 1e-3
    free = _arm(example2)
    free.reset(np.zeros(2), 0)
    free.data.ctrl[0] = 0.5 * fric
    mujoco.mj_step(free.models[0], free.data, 4000)
    assert free.data.qpos[0] > 1e-2  # without friction the same torque turns it
    moving = _arm(example2, coulomb_friction_Nm=fric)
    moving.reset(np.zeros(2), 0)
    moving.data.ctrl[0] = 1.5  # above friction (and gravity's start): it turns
    mujoco.mj_step(moving.models[0], moving.data, 4000)
    assert moving.data.qpos[0] > 1e-2


# -- scenario readers ----------------------------------------------------------------------
SCN = (ROOT / "scenarios/example2.toml").read_text()


def _load_path(tmp_path: Path, extra: str) -> Path:
    text = SCN.replace('model = "models/', f'model = "{ROOT}/models/').replace(
        'mode_table = "models/', f'mode_table = "{ROOT}/models/').replace(
        'controller = "controllers/', f'controller = "{ROOT}/controllers/')
    p = tmp_path / "scn.toml"
    p.write_text(text + "\n" + extra)
    return p


def _load_with(tmp_path: Path, extra: str):
    return scenario.load(_load_path(tmp_path, extra))


def test_ode_backend_refuses_physical_stages(tmp_path):
    text = (ROOT / "scenarios/example1.toml").read_text()
    p = tmp_path / "ode.toml"
    p.write_text(text + "\n[actuation]\ncomputation_delay_ticks = 1\n")
    with pytest.raises(InputError) as exc:
        scenario.load(p)
    assert exc.value.key == "actuation" and "MuJoCo" in exc.value.problem


def test_readers_fill_the_stages(tmp_path):
    sc = _load_with(tmp_path, """
[sensing]
counts_per_rev = 4096
velocity_from_encoder = true
vel_filter_tau_s = 0.01
delay_ticks = 2
[actuation]
computation_delay_ticks = 1
time_constant_s = 0.002
coulomb_friction_Nm = 0.05
[mode_observation]
kind = "hidden"
confusion = [[0.9, 0.05, 0.05], [0.05, 0.9, 0.05], [0.05, 0.05, 0.9]]
observation_period_s = 0.05
""")
    assert sc.sensing == sensing.SensingConfig(4096, 0.0, 0.0, True, 0.01, 2)
    assert sc.actuation == actuation.ActuationConfig(1, 0.002, 0.05)
    assert sc.mode_observation.kind == "hidden" and sc.mode_observation.confusion[0][0] == 0.9
    assert replace(sc, sensing=sensing.IDEAL).sensing == sensing.IDEAL


@pytest.mark.parametrize("extra, key", [
    ("[sensing]\ncounts_per_rev = -1", "sensing.counts_per_rev"),
    ("[sensing]\npos_noise_std_rad = -0.1", "sensing.pos_noise_std_rad"),
    ("[sensing]\npos_noise_std_rad = nan", "sensing.pos_noise_std_rad"),
    ("[sensing]\ndelay_ticks = 1.5", "sensing.delay_ticks"),
    ("[sensing]\nvel_filter_tau_s = 0.01", "sensing.vel_filter_tau_s"),
    ("[sensing]\nvelocity_from_encoder = true\nvel_noise_std_rad_s = 0.1",
     "sensing.vel_noise_std_rad_s"),
    ("[sensing]\ncount_per_rev = 10", "sensing.count_per_rev"),
    ("[actuation]\ncomputation_delay_ticks = -2", "actuation.computation_delay_ticks"),
    ("[actuation]\ntime_constant_s = 0.0001", "actuation.time_constant_s"),
    ("[actuation]\ncoulomb_friction_Nm = -0.5", "actuation.coulomb_friction_Nm"),
    ("[actuation]\ncoulomb_friction_Nm = inf", "actuation.coulomb_friction_Nm"),
    ("[mode_observation]\nkind = \"psychic\"", "mode_observation.kind"),
    ("[mode_observation]\nkind = \"delayed\"\ndelay_s = -1", "mode_observation.delay_s"),
    ("[mode_observation]\nkind = \"exact\"\ndelay_s = 1", "mode_observation.delay_s"),
    ("[mode_observation]\nkind = \"hidden\"", "mode_observation.confusion"),
    ("[mode_observation]\nkind = \"hidden\"\nconfusion = [[1, 0], [0, 1]]",
     "mode_observation.confusion"),
    ("[mode_observation]\nkind = \"hidden\"\nconfusion = [[0.5, 0.4, 0], [0, 1, 0], [0, 0, 1]]",
     "mode_observation.confusion"),
    ("[mode_observation]\nkind = \"hidden\"\nconfusion = [[1.5, -0.5, 0], [0, 1, 0], [0, 0, 1]]",
     "mode_observation.confusion"),
])
def test_bad_stage_values_name_file_and_key(tmp_path, extra, key):
    with pytest.raises(InputError) as exc:
        _load_with(tmp_path, extra)
    assert exc.value.key == key and "scn.toml" in exc.value.one_line()


# -- the stages in the closed loop (run_episode on the real MuJoCo arm) ----------------------
@pytest.fixture(scope="module")
def setup():
    from arm_testbed.commands.runner import load_setup

    return load_setup("example2", None, {"kind": "state_feedback"})


def _episode(sc, params, duration=0.2, seed=3):
    from arm_testbed.sim.episode import run_episode

    return run_episode(sc, params, seed=seed, duration_s=duration, keep_columns=True).columns


def test_episode_applies_the_command_k_ticks_late(setup):
    sc, params = setup
    d = 4
    cols = _episode(replace(sc, actuation=actuation.ActuationConfig(computation_delay_ticks=d)),
                    params)
    rho = sc.system.torque_limit
    assert np.all(cols["sat_u"][:d] == 0.0)
    assert np.allclose(cols["sat_u"][d:], np.clip(cols["u"][:-d], -rho, rho), atol=1e-12)


def test_episode_controller_reads_the_delayed_measurement(setup):
    sc, params = setup
    d = 50
    cols = _episode(replace(sc, sensing=sensing.SensingConfig(delay_ticks=d)), params)
    K = params.K[0]
    x0 = cols["x"][0]
    assert np.ptp(cols["x"][:d, 1]) > 0  # the arm moves ...
    assert np.allclose(cols["u"][:d], K @ x0, atol=1e-12)  # ... the law sees x(0) until tick d
    assert np.allclose(cols["u"][d + 5], K @ cols["x"][5], atol=1e-12)


def test_episode_uses_the_believed_modes_gains(setup):
    sc, params = setup
    always_2 = ((0.0, 1.0, 0.0),) * 3
    hidden = ModeObservationConfig(kind="hidden", confusion=always_2, observation_period_s=0.01)
    cols = _episode(replace(sc, mode_observation=hidden), params)
    assert cols["mode"][0] == 1 and np.any(cols["mode"] != 2)  # the plant is (also) elsewhere ...
    assert np.allclose(cols["u"], cols["x"] @ params.K[1], atol=1e-12)  # ... σ = 2's gains


def test_episode_ideal_stages_draw_nothing_and_realistic_is_bit_identical():
    from arm_testbed.commands.runner import load_setup

    sc, params = load_setup("example2_realistic", None)
    ideal = replace(sc, sensing=sensing.IDEAL, actuation=actuation.IDEAL,
                    mode_observation=EXACT)
    base, _ = load_setup("example2", None)
    a = _episode(ideal, params, duration=0.3)
    b = _episode(base, params, duration=0.3)
    assert all(np.array_equal(a[k], b[k]) for k in a)  # ideal stages: the paper's run, bit for bit
    r1 = _episode(sc, params, duration=0.3)
    r2 = _episode(sc, params, duration=0.3)
    assert all(np.array_equal(r1[k], r2[k]) for k in r1)
    assert not np.array_equal(r1["u"], a["u"])
    step = 2 * math.pi / sc.sensing.counts_per_rev
    assert sc.sensing.counts_per_rev == 4096 and step < 2e-3


# -- the commands ----------------------------------------------------------------------------
def test_run_realistic_json_is_bit_identical_for_a_seed(tmp_path):
    import json

    from tests.conftest import cli

    outs = []
    for i in range(2):
        p = cli("run", "--scenario", "example2_realistic", "--duration", "0.5", "--json",
                "--out", str(tmp_path), "--name", f"r{i}", "--no-rrd", "--no-figure")
        assert p.returncode == 0, p.stderr
        outs.append(json.loads(p.stdout))
    from arm_testbed.telemetry.mcap_read import read_log

    a, b = (read_log(o["mcap"]).columns for o in outs)
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    assert outs[0]["x_final"] == outs[1]["x_final"]
    # the law's inputs are logged on their own topic: σ and the measured (quantised) state
    step = 2 * math.pi / 4096
    assert a["sigma"].shape == a["mode"].shape
    assert np.allclose(a["y"][1:, 0] / step, np.round(a["y"][1:, 0] / step))
    assert not np.array_equal(a["y"], a["x"])
    assert outs[0]["stages"]["actuation"]["computation_delay_ticks"] == 1
    v = cli("replay", outs[0]["mcap"], "--verify", "--json")  # re-simulated from the log alone
    assert v.returncode == 0, v.stderr
    assert json.loads(v.stdout)["verify"]["identical"] is True


def test_robustness_json_covers_every_imperfection_at_three_levels(tmp_path):
    import json

    from arm_testbed.experiments.robustness import IMPERFECTIONS
    from tests.conftest import cli

    p = cli("robustness", "--episodes", "2", "--duration", "0.3", "--workers", "2", "--json",
            "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    assert res["complete"] and Path(res["png"]).stat().st_size > 10_000
    assert len(res["seeds"]) == 2
    names = {imp["name"] for imp in res["imperfections"]}
    assert names == {imp.name for imp in IMPERFECTIONS} and len(names) == 8
    assert res["controllers"] == ["composite", "DOBC", "ADRC", "SMC", "LQR", "PID", "MPC",
                               "Hinf"]
    for ctrl in res["controllers"]:
        for imp in res["imperfections"]:
            assert len(imp["levels"]) >= 4 and imp["levels"][0] == 0.0  # ideal + ≥ 3 harsher
            cells = [c for c in res["cells"] if c["controller"] == ctrl
                     and c["imperfection"] == imp["name"]]
            assert [c["level"] for c in cells] == imp["levels"][1:]
            for c in cells:
                assert c["episodes"] == 2 and 0.0 <= c["failure_rate"] <= 1.0
                xf = c["x_final"]
                assert xf["min"] <= xf["mean"] <= xf["max"] and xf["std"] >= 0
    ideal = {c["controller"]: c for c in res["cells"] if c["imperfection"] == "ideal"}
    assert list(ideal) == res["controllers"]
    assert set(res["breaks_first"]) == set(res["controllers"])
    assert {k for per in res["breaks_first"].values() for k in per} == names


def test_robustness_composite_and_dobc_are_the_scenarios_design_with_the_same_gains():
    import numpy as np

    from arm_testbed import paths
    from arm_testbed.commands.runner import load_setup
    from arm_testbed.control.params import ControllerParams
    from arm_testbed.experiments.robustness import controllers_for
    from arm_testbed.model import scenario

    sc = scenario.load("example2")
    assert sc.controller_path.name == "example2_design.toml"
    spec = {label: (c, o) for label, c, o in controllers_for("example2")}
    assert list(spec) == ["composite", "DOBC", "ADRC", "SMC", "LQR", "PID", "MPC",
                               "Hinf"]
    _, comp = load_setup("example2", *spec["composite"])
    _, dobc = load_setup("example2", *spec["DOBC"])
    _, design = load_setup("example2", None)
    assert comp.path == design.path == sc.controller_path and comp.kind == "composite"
    assert dobc.path == design.path and dobc.kind == "dobc"
    assert dobc.observer_input == comp.observer_input == "applied"
    for p in (comp, dobc):
        assert np.array_equal(np.asarray(p.K), np.asarray(design.K))
        assert np.array_equal(np.asarray(p.L), np.asarray(design.L))
    assert spec["ADRC"][0] == paths.CONTROLLERS / "adrc.toml"  # b0 = 1/J_i: the mode used
    assert spec["SMC"][0] == paths.CONTROLLERS / "smc.toml"
    assert spec["LQR"][0] == paths.CONTROLLERS / "lqr.toml"
    assert spec["PID"][0] == paths.CONTROLLERS / "pid.toml"
    assert spec["MPC"][0] == paths.CONTROLLERS / "mpc.toml"
    assert spec["Hinf"][0] == paths.CONTROLLERS / "hinf.toml"
    for label in ("ADRC", "SMC", "LQR", "PID", "MPC", "Hinf"):
        assert not isinstance(load_setup("example2", *spec[label])[1], ControllerParams)
    # a plug-in has no d̂0 / θ̂ᵀξ: its estimation errors are None, not |d0|, |f| themselves
    from arm_testbed.experiments.robustness import _job

    for label in spec:
        m = _job(("example2", *spec[label], "sensor_noise_std_rad", 0.01, 2, 0.2),
                 should_stop=lambda: False)
        assert m["stop_reason"] is None and np.isfinite(m["x_final"])
        builtin = label in ("composite", "DOBC")
        assert (m["dob_err_rms"] is not None) == builtin
        assert (m["nn_err_rms"] is not None) == builtin
    # Example 1 is no arm: the arm's baselines do not join its study
    assert [label for label, _, _ in controllers_for("example1")] == ["composite", "DOBC"]


@pytest.mark.parametrize("workers", ["1", "2"])
def test_signal_stops_the_robustness_study_with_the_complete_cells(tmp_path, workers):
    import json
    import signal

    from tests.phases import signal_at_phase

    # the signal lands 4 s into the episodes phase: its start-up (plants, kernels; stopped by
    # raising, with no JSON) is over and the first cell's episodes are polling
    rc, stopped_s, out, err = signal_at_phase(
        ["robustness", "--episodes", "1", "--duration", "6000", "--workers", workers,
         "--out", str(tmp_path), "--json"], "episodes", signal.SIGINT, after_s=4.0)
    assert rc == 130, err
    res = json.loads(out)
    assert res["interrupted"] is True and res["complete"] is False
    # the 6000-s episodes of the first cell never finished (600 s take ≈ 3.5 s)
    assert res["cells"] == []
    assert "interrupted by signal" in err and "Traceback" not in err
    assert stopped_s < 3.0, stopped_s


def test_bad_stage_value_on_the_command_line_is_one_line_exit_2(tmp_path):
    from tests.conftest import cli

    p = cli("run", "--scenario", str(_load_path(tmp_path, "[sensing]\ndelay_ticks = -3")),
            "--out", str(tmp_path / "logs"), "--json")
    assert p.returncode == 2 and p.stdout == ""
    assert p.stderr.count("\n") == 1 and "sensing.delay_ticks" in p.stderr
    assert "Traceback" not in p.stderr and not (tmp_path / "logs").exists()
