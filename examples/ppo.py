"""Train stable-baselines3's PPO on the arm and compare it with zero torque on the same seeds.

    # not in uv.lock (its torch would bring CUDA wheels): a separate venv with a CPU torch
    pip install torch --index-url https://download.pytorch.org/whl/cpu && pip install stable-baselines3
    pip install -e . && python examples/ppo.py [--timesteps 20000] [--seed 0] [--eval-episodes 10] [--out F]

PPO (MlpPolicy, SB3's default hyper-parameters) on ``arm_testbed/MarkovArmNormalized-v0``
(Example 2, actions in [−1, 1], reward × 100) with 5 s episodes and a 10 ms control period
(500 steps an episode). Training episodes draw their seeds from ``--seed``; evaluation uses the
seeds 1_000_000 + i (the deterministic policy and zero torque on each), checked disjoint.

Measured (torch 2.13.0+cpu, SB3 2.9.2, a shared 2-core machine, ``nice -n 10``, 10 evaluation
seeds, return mean ± std): zero torque −294.2 ± 50.0; 20 000 steps: PPO −211.5 ± 15.2 (seed 0,
training 328 s), −202.9 ± 13.4 (seed 1, 373 s), better by more than the spread; 4 096 steps
(seed 0): −287.3 ± 55.4, not. Budgets between were not tried.
"""

import argparse
import time

import gymnasium as gym
import numpy as np

ID = "arm_testbed.gym_env:arm_testbed/MarkovArmNormalized-v0"
ENV_KW = {"duration_s": 5.0, "control_period_s": 0.01}
EVAL_SEED0 = 1_000_000


class SeedLog(gym.Wrapper):
    """Records each training episode's seed (``reset`` draws it from the env's generator)."""

    seeds: set = set()

    def reset(self, **kw):
        out = self.env.reset(**kw)
        SeedLog.seeds.add(self.env.unwrapped.episode_seed)
        return out


def episode_return(env, seed: int, act) -> float:
    obs, _ = env.reset(seed=seed)
    total, done = 0.0, False
    while not done:
        obs, r, term, trunc, _ = env.step(act(obs))
        total, done = total + float(r), term or trunc
    return total


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--timesteps", type=int, default=20_000, help="PPO training steps (default 20000)")
    p.add_argument("--seed", type=int, default=0, help="training seed (default 0)")
    p.add_argument("--eval-episodes", type=int, default=10, help="evaluation seeds (default 10)")
    p.add_argument("--out", default=None, help="save the trained model here (.zip; default: not saved)")
    args = p.parse_args()
    from stable_baselines3 import PPO  # imports torch: after --help

    t0 = time.perf_counter()
    model = PPO("MlpPolicy", SeedLog(gym.make(ID, **ENV_KW)), seed=args.seed, verbose=0)
    model.learn(total_timesteps=args.timesteps)
    train_s = time.perf_counter() - t0
    if args.out:
        model.save(args.out)
    env = gym.make(ID, **ENV_KW)
    seeds = [EVAL_SEED0 + i for i in range(args.eval_episodes)]
    assert not SeedLog.seeds & set(seeds), "an evaluation seed was a training seed"
    ppo = [episode_return(env, s, lambda o: model.predict(o, deterministic=True)[0]) for s in seeds]
    zero = [episode_return(env, s, lambda o: np.zeros(1, np.float32)) for s in seeds]
    for name, r in (("PPO", ppo), ("zero torque", zero)):
        print(f"{name:12s} return {np.mean(r):9.2f} ± {np.std(r):6.2f} over {len(r)} seeds")
    gap, spread = np.mean(ppo) - np.mean(zero), max(np.std(ppo), np.std(zero))
    print(f"PPO − zero = {gap:.2f} ({'beats' if gap > spread else 'does not beat'} zero torque "
          f"by more than the spread {spread:.2f}); {args.timesteps} steps, seed {args.seed}, "
          f"training {train_s:.1f} s, total {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
