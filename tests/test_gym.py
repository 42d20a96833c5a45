"""The Gymnasium environment arm_testbed/MarkovArm-v0 (issue 14): Gymnasium's own checker, the
same mode path as `run --seed`, the same plant as an episode (bit for bit), vectorised use,
recording to MCAP/RRD, offscreen rendering (skipped only when libOSMesa is absent)."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from conftest import ROOT
from gymnasium.utils.env_checker import check_env

import arm_testbed as at
from arm_testbed.gym_env import ENV_ID, MarkovArmEnv
from arm_testbed.telemetry.mcap_read import read_log

PD = "examples/pd_controller.py:PD"


def test_check_env_passes():
    env = gym.make(ENV_ID, duration_s=0.2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Box(±ρ) is not normalised, the state is unbounded
        check_env(env.unwrapped, skip_render_check=True)  # rendering: test_rgb_array below
    env.close()


def test_spaces_and_hidden_mode(example2):
    env = gym.make(ENV_ID, duration_s=0.01)
    rho = example2.system.torque_limit
    assert env.action_space.shape == (1,)
    assert env.action_space.low[0] == -rho and env.action_space.high[0] == rho
    obs, _ = env.reset(seed=1)
    assert obs.shape == (3,) and obs[2] == example2.system.initial_mode
    hidden = gym.make(ENV_ID, duration_s=0.01, observe_mode=False)
    obs, _ = hidden.reset(seed=1)
    assert obs.shape == (2,) and hidden.observation_space.shape == (2,)
    steps = 0
    done = False
    while not done:
        _, reward, term, trunc, _ = hidden.step(np.zeros(1))
        steps += 1
        done = term or trunc
    assert steps == 10 and trunc and not term  # episode length from the horizon: 10 ms / 1 ms


def test_same_mode_path_and_same_plant_as_run(example2):
    """reset(seed=s) follows run --seed s's mode path; replaying the run's commands through the
    env gives its states bit for bit (same plant code)."""
    run = at.simulate(example2, PD, controller_params=ROOT / "examples/pd.toml", seed=7,
                      duration_s=1.5)
    env = MarkovArmEnv(duration_s=1.5, u_weight=0.1)
    obs, info = env.reset(seed=7)
    xs, modes, rewards = [obs[:2].copy()], [int(obs[2])], []
    for u in run.columns["u"]:
        obs, reward, term, trunc, info = env.step(np.array([u]))
        xs.append(obs[:2].copy())
        modes.append(int(obs[2]))
        rewards.append(reward)
    assert trunc and not term
    xs = np.array(xs)
    assert np.array_equal(xs[:-1], run.columns["x"])  # bit for bit
    assert np.array_equal(np.array(modes[:-1]) + 1, run.columns["mode"])
    assert run.metrics["mode_switches"] >= 1  # the path switches within the horizon
    expected = -(np.einsum("ki,ki->k", xs[1:], xs[1:]) + 0.1 * run.columns["u"] ** 2) * 0.001
    assert np.allclose(rewards, expected, rtol=1e-12, atol=0)


def test_reset_without_seed_continues_the_generator():
    a, b = MarkovArmEnv(duration_s=0.01), MarkovArmEnv(duration_s=0.01)
    a.reset(seed=3)
    b.reset(seed=3)
    a.reset()
    b.reset()
    assert a.episode_seed == b.episode_seed and a.episode_seed != 3


def test_sync_vector_env():
    envs = gym.vector.SyncVectorEnv([lambda: gym.make(ENV_ID, duration_s=0.05) for _ in range(3)])
    obs, _ = envs.reset(seed=[1, 2, 3])
    assert obs.shape == (3, 3)
    for _ in range(5):
        obs, rew, term, trunc, _ = envs.step(np.full((3, 1), 0.5))
    assert obs.shape == (3, 3) and rew.shape == (3,) and not term.any()
    envs.close()


def test_records_mcap_and_rrd(tmp_path, capsys):
    env = MarkovArmEnv(duration_s=0.3, record_dir=tmp_path, record_name="agent", record_rrd=True)
    for seed in (1, 2):
        env.reset(seed=seed)
        done = False
        while not done:
            _, _, term, trunc, _ = env.step(np.array([-1.0]))
            done = term or trunc
    env.close()
    for ep, seed in ((0, 1), (1, 2)):
        log = read_log(tmp_path / f"agent_ep{ep:04d}.mcap")
        assert log.complete, log.problems
        assert log.ticks == 300 and log.summary["status"] == "ok" and log.record["seed"] == seed
        assert np.all(log.columns["u"] == -1.0)
        assert (tmp_path / f"agent_ep{ep:04d}.rrd").stat().st_size > 0
    from arm_testbed.cli import main

    assert main(["replay", str(tmp_path / "agent_ep0000.mcap")]) == 0  # metrics match the run's
    capsys.readouterr()


@pytest.mark.system_packages("libosmesa6")
def test_rgb_array(tmp_path):
    """Offscreen rendering through MuJoCo with OSMesa (MUJOCO_GL is read when mujoco is
    imported, so in a fresh process); skipped where libOSMesa is not installed (failed with
    ARM_TESTBED_REQUIRE_VIEWER=1, tests/conftest.py)."""
    code = (
        "import warnings, numpy as np, gymnasium as gym, arm_testbed.gym_env\n"
        "from gymnasium.utils.env_checker import check_env\n"
        "env = gym.make('arm_testbed/MarkovArm-v0', duration_s=0.05, render_mode='rgb_array')\n"
        "warnings.simplefilter('ignore')\n"
        "check_env(env.unwrapped)\n"
        "env.reset(seed=1)\n"
        "img = env.render()\n"
        "assert img.shape == (360, 480, 3) and img.dtype == np.uint8, img.shape\n"
        "assert img.std() > 5, 'blank frame'\n"
        "print('ok')\n")
    env = {**os.environ, "MUJOCO_GL": "osmesa", "PYOPENGL_PLATFORM": "osmesa"}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       env=env, timeout=300)
    assert p.returncode == 0 and "ok" in p.stdout, p.stderr[-2000:]


def test_normalized_variant_for_rl_libraries():
    """float32 spaces, actions in [-1, 1] scaled to ±ρ, reward × reward_scale; check_env's only
    remarks are the unbounded state."""
    from arm_testbed.gym_env import NORMALIZED_ID

    env = gym.make(NORMALIZED_ID, duration_s=0.2)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    remarks = [str(w.message) for w in caught]
    assert all("infinity" in m for m in remarks), remarks
    assert env.observation_space.dtype == np.float32 and env.action_space.dtype == np.float32
    assert env.action_space.low[0] == -1.0 and env.action_space.high[0] == 1.0
    plain = MarkovArmEnv(duration_s=0.05)
    norm = MarkovArmEnv(duration_s=0.05, dtype="float32", normalize_action=True,
                        reward_scale=100.0)
    rho = plain.rho
    plain.reset(seed=4)
    obs, _ = norm.reset(seed=4)
    assert obs.dtype == np.float32
    for a in (0.5, -1.0, 0.25):
        o1, r1, *_, i1 = plain.step(np.array([a * rho]))
        o2, r2, *_, i2 = norm.step(np.array([a], dtype=np.float32))
        assert i1["sat_u"] == i2["sat_u"]  # the same torque reached the arm
        assert np.array_equal(o1.astype(np.float32), o2)
        assert r2 == pytest.approx(100.0 * r1, rel=1e-12)
    assert i2["mode_index"] == o2[2] and i2["mode_number"] == i2["mode_index"] + 1


@pytest.mark.parametrize("context", ["forkserver", "spawn"])
def test_subprocess_vector_env_resolves_the_id_in_its_workers(context):
    """Gymnasium's AsyncVectorEnv (what stable-baselines3's SubprocVecEnv does): the workers
    start fresh (forkserver, spawn), never ran this process's imports, and still make the env
    from the module:id form."""
    import functools

    from arm_testbed.gym_env import ENV_ID_ANY_PROCESS, NORMALIZED_ID_ANY_PROCESS

    for env_id in (ENV_ID_ANY_PROCESS, NORMALIZED_ID_ANY_PROCESS):
        fns = [functools.partial(gym.make, env_id, duration_s=0.05) for _ in range(2)]
        envs = gym.vector.AsyncVectorEnv(fns, context=context)
        try:
            obs, _ = envs.reset(seed=[1, 2])
            assert obs.shape == (2, 3)
            for _ in range(3):
                obs, rew, term, trunc, _ = envs.step(np.full((2, 1), 0.5, dtype=obs.dtype))
            assert rew.shape == (2,) and not term.any()
        finally:
            envs.close()


def test_ppo_example_help_needs_no_torch():
    """examples/ppo.py --help works where stable-baselines3/torch are absent (not in the lock)."""
    code = ("import runpy, sys\nsys.argv = ['ppo.py', '--help']\n"
            "try:\n    runpy.run_path('examples/ppo.py', run_name='__main__')\n"
            "except SystemExit as e:\n    assert e.code == 0, e.code\n"
            "assert 'torch' not in sys.modules and 'stable_baselines3' not in sys.modules\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    assert "--timesteps" in p.stdout and "--eval-episodes" in p.stdout
