"""Rows of the Gymnasium env: ``gym_vs_inverted_pendulum`` (MarkovArm-v0 against Gymnasium's own
InvertedPendulum-v5, steps/s side by side) and ``gym_vector_steps_per_s`` (MarkovArmVec-v0 at
N = 64, arm-steps/s, beside Gymnasium's SyncVectorEnv of 64 MarkovArm-v0).

Both envs of the first row take 2 MuJoCo steps per env step (InvertedPendulum-v5: frame_skip 2
at 0.02 s; the arm: T_c = 1 ms at 0.5 ms physics) and are made with ``gymnasium.make`` (the
wrappers a user gets), stepped by the same loop with a zero action, reset when an episode
ends (the pendulum falls within ~0.1 s of simulated time without a torque; the arm runs 5 s
episodes). The two are timed in alternation, best of the repeats each.
"""

from __future__ import annotations

import time

import numpy as np

from arm_testbed.experiments.bench.common import SCENARIO, Context, log, ratio
from arm_testbed.experiments.bench.row import BenchRow

#: The arm's episode horizon in both rows (s of simulated time; 5000 steps).
EPISODE_S = 5.0
#: Arms of the vector row.
N_VECTOR = 64


def _steps_per_s(env, steps: int, action) -> tuple[float, int]:
    """(steps/s, resets) of ``steps`` steps of ``env`` (reset first, and whenever an episode
    ends) with the constant ``action``."""
    env.reset(seed=1)
    resets = 0
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(action)
        if term or trunc:
            env.reset()
            resets += 1
    return ratio(steps, time.perf_counter() - t0), resets


def gym_vs_inverted_pendulum(ctx: Context) -> BenchRow:
    """MarkovArm-v0 steps/s over InvertedPendulum-v5's, same loop, zero action (target ≥ 1)."""
    import gymnasium as gym

    import arm_testbed.gym_env as ge

    steps = 2000 if ctx.quick else 20000
    repeats = 1 if ctx.quick else 3
    pend = gym.make("InvertedPendulum-v5")
    arm = gym.make(ge.ENV_ID, scenario=SCENARIO, duration_s=EPISODE_S)
    skip = int(pend.unwrapped.frame_skip)
    arm_spt = arm.unwrapped.spt
    zero_p = np.zeros(pend.action_space.shape, dtype=pend.action_space.dtype)
    zero_a = np.zeros(arm.action_space.shape, dtype=arm.action_space.dtype)
    _steps_per_s(pend, 200, zero_p)  # warm: compile cache, first-step checks
    _steps_per_s(arm, 1100, zero_a)  # across a block's end: the metrics' compiled code loaded
    p_samples, a_samples, p_resets, a_resets = [], [], 0, 0
    for r in range(repeats):
        sp, rp = _steps_per_s(pend, steps, zero_p)
        sa, ra = _steps_per_s(arm, steps, zero_a)
        p_samples.append(sp)
        a_samples.append(sa)
        p_resets, a_resets = rp, ra
        log(f"gym_vs_inverted_pendulum: repeat {r + 1}/{repeats}: InvertedPendulum-v5 "
            f"{sp:.0f} steps/s, MarkovArm-v0 {sa:.0f} steps/s")
    pend.close()
    arm.close()
    best_p, best_a = max(p_samples), max(a_samples)
    value = ratio(best_a, best_p)
    return BenchRow(
        "gym_vs_inverted_pendulum", value=value, target=1.0, met=value >= 1.0,
        measured=f"MarkovArm-v0 {best_a:,.0f} steps/s ({arm_spt} mj_step a step)",
        baseline=f"InvertedPendulum-v5 {best_p:,.0f} steps/s ({skip} mj_step a step)",
        target_text=">= 1.0 (arm steps/s over the pendulum's, same loop, zero action)",
        note="both made with gymnasium.make, stepped alternately; best of the repeats",
        details={"arm_steps_per_s": best_a, "pendulum_steps_per_s": best_p,
                 "arm_samples": a_samples, "pendulum_samples": p_samples, "steps": steps,
                 "arm_resets": a_resets, "pendulum_resets": p_resets,
                 "arm_mj_steps_per_step": arm_spt, "pendulum_mj_steps_per_step": skip,
                 "arm_episode_s": EPISODE_S})


def _vector_rate(envs, steps: int) -> float:
    """Arm-steps/s of ``steps`` vector steps with zero actions (autoreset as the env does)."""
    envs.reset(seed=1)
    zero = np.zeros(envs.action_space.shape, dtype=envs.action_space.dtype)
    t0 = time.perf_counter()
    for _ in range(steps):
        envs.step(zero)
    return ratio(steps * envs.num_envs, time.perf_counter() - t0)


def gym_vector_steps_per_s(ctx: Context) -> BenchRow:
    """MarkovArmVec-v0 at N = 64: arm-steps/s, beside SyncVectorEnv of 64 MarkovArm-v0 (the
    same bits, one Python step per arm); target: faster than the SyncVectorEnv."""
    import gymnasium as gym

    from arm_testbed.gym_env import ENV_ID, VEC_ENV_ID

    N = 8 if ctx.quick else N_VECTOR  # quick: a smoke test of the row (not judged)
    steps = 200 if ctx.quick else 6000  # > one 5 s episode: every arm autoresets once
    sync_steps = 100 if ctx.quick else 1000
    vec = gym.make_vec(VEC_ENV_ID, num_envs=N, scenario=SCENARIO, duration_s=EPISODE_S)
    sync = gym.make_vec(ENV_ID, num_envs=N, vectorization_mode="sync", scenario=SCENARIO,
                        duration_s=EPISODE_S)
    _vector_rate(vec, 20)
    _vector_rate(sync, 20)
    v_samples, s_samples = [], []
    for _ in range(1 if ctx.quick else 2):
        v_samples.append(_vector_rate(vec, steps))
        s_samples.append(_vector_rate(sync, sync_steps))
        log(f"gym_vector_steps_per_s: MarkovArmVec-v0 {v_samples[-1]:.0f} arm-steps/s, "
            f"SyncVectorEnv {s_samples[-1]:.0f} arm-steps/s")
    vec.close()
    sync.close()
    best_v, best_s = max(v_samples), max(s_samples)
    return BenchRow(
        "gym_vector_steps_per_s", value=best_v, target=best_s, met=best_v > best_s,
        measured=f"MarkovArmVec-v0, N = {N}: {best_v:,.0f} arm-steps/s "
                 f"({ratio(best_v, best_s):.1f}x the SyncVectorEnv)",
        baseline=f"SyncVectorEnv of {N} MarkovArm-v0: {best_s:,.0f} arm-steps/s",
        target_text="> the SyncVectorEnv of the same arms (same bits)", unit="steps/s",
        note=f"zero actions, {EPISODE_S:g} s episodes, autoreset NextStep",
        details={"num_envs": N, "vector_steps": steps, "vector_samples": v_samples,
                 "sync_samples": s_samples, "speedup_over_sync": ratio(best_v, best_s)})
