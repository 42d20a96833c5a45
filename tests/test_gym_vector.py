"""The vector form arm_testbed/MarkovArmVec-v0: N arms in one compiled call give, arm by arm,
the bits of N single MarkovArm-v0 envs with the same seeds (Gymnasium's SyncVectorEnv of them:
observations, rewards, terminations, truncations and infos), across block changes, stops and
each autoreset mode."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

from arm_testbed.gym_env import VEC_ENV_ID, MarkovArmEnv
from arm_testbed.gym_vector import VEC_ENV_ID_ANY_PROCESS, MarkovArmVecEnv

#: 10 ms control period: a block is 100 ticks, so a 1.5 s episode crosses one.
KW = {"control_period_s": 0.01, "duration_s": 1.5}


def _pair(n: int, mode: str, bound: float | None = None, **kw):
    vec = MarkovArmVecEnv(n, autoreset_mode=mode, **kw)
    sync = gym.vector.SyncVectorEnv([lambda: MarkovArmEnv(**kw) for _ in range(n)],
                                    autoreset_mode=mode)
    if bound is not None:  # a small divergence bound: arms stop (terminated) part-way
        for e in (*vec.envs, *sync.envs):
            e.sc = dataclasses.replace(e.sc, divergence_bound=bound)
    return vec, sync


def _same_infos(a: dict, b: dict) -> None:
    assert set(a) == set(b), (set(a) ^ set(b))
    for key in a:
        if key in ("final_obs", "final_info"):
            continue
        va, vb = a[key], b[key]
        assert va.dtype == vb.dtype, (key, va.dtype, vb.dtype)
        assert all(x == y for x, y in zip(va, vb, strict=True)), (key, va, vb)
    if "final_obs" in a:
        for i in np.flatnonzero(a["_final_obs"]):
            assert np.array_equal(a["final_obs"][i], b["final_obs"][i])
        _same_infos(a["final_info"], b["final_info"])


def _run_both(vec, sync, steps: int, seed, rng, push: float | None = None) -> dict:
    ov, iv = vec.reset(seed=seed)
    os_, is_ = sync.reset(seed=seed)
    assert np.array_equal(ov, os_) and ov.dtype == os_.dtype
    _same_infos(iv, is_)
    seen = {"term": 0, "trunc": 0}
    for _ in range(steps):
        a = rng.uniform(-1.0, 1.0, (vec.num_envs, 1)) * vec.envs[0].rho
        if push is not None:  # full torque on the first half: they diverge
            a[: vec.num_envs // 2] = push
        a = a.astype(vec.single_action_space.dtype)
        rv = vec.step(a)
        rs = sync.step(a)
        assert np.array_equal(rv[0], rs[0]) and rv[0].dtype == rs[0].dtype
        assert np.array_equal(rv[1], rs[1]) and rv[1].dtype == rs[1].dtype  # bit for bit
        assert np.array_equal(rv[2], rs[2]) and np.array_equal(rv[3], rs[3])
        _same_infos(rv[4], rs[4])
        seen["term"] += int(rv[2].sum())
        seen["trunc"] += int(rv[3].sum())
    return seen


def test_next_step_autoreset_equals_sync_vector_env_bit_for_bit():
    vec, sync = _pair(3, "NextStep", **KW)
    seen = _run_both(vec, sync, 330, [4, 5, 6], np.random.default_rng(0))
    assert seen["trunc"] == 6  # each arm: two horizons of 150 ticks, each across a block
    assert vec.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    vec.close()
    sync.close()


@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
def test_stops_and_autoreset_modes_equal_sync_vector_env(mode):
    vec, sync = _pair(4, mode, bound=1.0, **KW)
    seen = _run_both(vec, sync, 200, 11, np.random.default_rng(1), push=vec.envs[0].rho)
    assert seen["term"] >= 1  # some arm diverged (stop_reason in its info)
    vec.close()
    sync.close()


def test_disabled_autoreset_needs_a_masked_reset():
    vec, sync = _pair(2, "Disabled", duration_s=0.03)
    vec.reset(seed=1)
    sync.reset(seed=1)
    for _ in range(30):
        out = vec.step(np.zeros((2, 1)))
        ref = sync.step(np.zeros((2, 1)))
    assert out[3].all() and np.array_equal(out[0], ref[0])
    with pytest.raises(RuntimeError, match="reset_mask"):
        vec.step(np.zeros((2, 1)))
    mask = np.array([True, False])
    ov, _ = vec.reset(options={"reset_mask": mask})
    os_, _ = sync.reset(options={"reset_mask": mask})
    assert np.array_equal(ov[0], os_[0])
    vec.close()
    sync.close()


def test_make_vec_ids_and_normalized_spaces():
    envs = gym.make_vec(VEC_ENV_ID, num_envs=5, duration_s=0.05, dtype="float32",
                        normalize_action=True, reward_scale=100.0)
    assert isinstance(envs, MarkovArmVecEnv)
    obs, info = envs.reset(seed=0)
    assert obs.shape == (5, 3) and obs.dtype == np.float32
    assert envs.action_space.shape == (5, 1) and envs.action_space.high.max() == 1.0
    assert list(info["seed"]) == [0, 1, 2, 3, 4]
    obs, rew, term, trunc, info = envs.step(envs.action_space.sample())
    assert rew.shape == (5,) and not term.any() and info["_sat_u"].all()
    envs.close()
    other = gym.make_vec(VEC_ENV_ID_ANY_PROCESS, num_envs=2, duration_s=0.01)
    assert other.reset(seed=1)[0].shape == (2, 3)
    other.close()
