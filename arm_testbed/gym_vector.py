"""N arms in one compiled call: ``arm_testbed/MarkovArmVec-v0``, a ``gymnasium.vector.VectorEnv``.

    import gymnasium as gym

    envs = gym.make_vec("arm_testbed.gym_vector:arm_testbed/MarkovArmVec-v0", num_envs=64,
                        scenario="example2", duration_s=5.0)
    obs, info = envs.reset(seed=1)           # arm i: seed 1 + i, as SyncVectorEnv seeds them
    obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())

Arm i is a :class:`arm_testbed.gym_env.MarkovArmEnv` (same keyword arguments, same spaces,
same recording) whose step is one row of :func:`arm_testbed.sim.env_step.step_many`: every arm's
act and sensing stages run in one compiled call, one after another, so arm i gives the bits of a
single env with the same seeds (and so of ``SyncVectorEnv`` of N single envs, infos included).
Python runs per arm only where an arm's block of ticks ends (once per second of simulated time:
metrics, recording, the next block's draws), where it stops, and at its reset.

- **Autoreset**: ``autoreset_mode`` ``"NextStep"`` (Gymnasium's default: the step after an arm's
  last returns its ``reset()`` observation, reward 0, not terminated, not truncated, and ignores
  its action; the reset continues the arm's own generator), ``"SameStep"`` (the arm is reset in
  the step it ended: ``info["final_obs"]``/``info["final_info"]`` hold its last observation and
  info) or ``"Disabled"`` (reset it with ``reset(options={"reset_mask": mask})``).
- **Infos**: arrays over the arms with their ``_key`` masks, as ``SyncVectorEnv`` builds them:
  ``t`` (s), ``seed``, ``sat_u`` (N·m), ``mode``, ``mode_index``, ``mode_number``; ``stop_reason``
  and ``stop_detail`` where an arm stopped.
- ``record_dir`` records each arm's episodes as ``<record_name>_arm<III>_ep<NNNN>.mcap``.
- A disturbance plug-in (``disturbance=``, or the scenario's) is refused with a ValueError: it is
  a Python call per arm and tick; ``SyncVectorEnv`` of ``MarkovArm-v0`` runs it.
"""

from __future__ import annotations

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from arm_testbed.gym_env import VEC_ENV_ID, MarkovArmEnv, action_torque
from arm_testbed.sim import env_step

VEC_ENV_ID_ANY_PROCESS = f"arm_testbed.gym_vector:{VEC_ENV_ID}"
#: The keys every step's info has for every arm (their masks are all True).
_ALWAYS = ("t", "seed", "sat_u", "mode", "mode_index", "mode_number")


class MarkovArmVecEnv(VectorEnv):
    """``num_envs`` arms of a scenario stepped in one compiled call (module docstring)."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 64, *, autoreset_mode: str | AutoresetMode =
                 AutoresetMode.NEXT_STEP, record_name: str = "gym", **kwargs) -> None:
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be ≥ 1, got {num_envs}")
        if kwargs.get("render_mode") is not None:
            raise ValueError("the vector env does not render: make single envs to render")
        self.num_envs = N = int(num_envs)
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode}
        self.envs = [MarkovArmEnv(record_name=f"{record_name}_arm{i:03d}" if N > 1 else
                                  record_name, **kwargs) for i in range(N)]
        e0 = self.envs[0]
        if e0.disturbance is not None:  # its torque is a Python call per arm and tick
            raise ValueError("MarkovArmVec-v0 steps its arms in one compiled call and cannot tick "
                             "a disturbance plug-in: use gymnasium.vector.SyncVectorEnv of "
                             "MarkovArm-v0(disturbance=...)")
        if e0.n_ticks == 0:
            raise ValueError(f"duration_s = {e0.duration_s} s is shorter than one control period")
        self.render_mode = None
        self.single_observation_space = e0.observation_space
        self.single_action_space = e0.action_space
        self.observation_space = batch_space(e0.observation_space, N)
        self.action_space = batch_space(e0.action_space, N)
        self.n_ticks, self.period_s = e0.n_ticks, e0.period_s
        self._n_obs = e0.observation_space.shape[0]
        self._rp = env_step.reward_params(e0.u_weight, e0.period_s, e0.reward_scale)
        self._out = np.zeros((N, env_step.W_OUT))
        self._k = np.zeros(N, dtype=np.int64)
        self._end = np.zeros(N, dtype=np.int64)  # each arm's block end (tick)
        self._seed = np.zeros(N, dtype=np.int64)
        self._done = np.ones(N, dtype=bool)  # ended at the last step (autoreset pending)
        self._term = np.zeros(N, dtype=bool)
        self._trunc = np.zeros(N, dtype=bool)
        self._bundles = None
        self._started = False

    # -- Gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        """Reset every arm (or those of ``options["reset_mask"]``): seeds ``None``, an int s
        (arm i: s + i) or one per arm, as ``SyncVectorEnv``."""
        if seed is None or isinstance(seed, int):
            super().reset(seed=seed)  # the vector env's own generator (the arms have theirs)
        N = self.num_envs
        seeds = ([None] * N if seed is None else [seed + i for i in range(N)]
                 if isinstance(seed, int) else list(seed))
        if len(seeds) != N:
            raise ValueError(f"{len(seeds)} seeds for num_envs = {N}")
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(N, dtype=bool)
        elif not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == (N,)
                  and mask.any()):
            raise ValueError(f"options['reset_mask'] must be a bool array of shape ({N},) "
                             "with a True value")
        first = self._bundles is None
        if first:
            mask = np.ones(N, dtype=bool)
        arms = np.flatnonzero(mask)
        for i in arms:
            self._reset_arm(i, seeds[i], options or None, sync=not first)
        if first:  # one typed list of every arm's bundles (sim/env_step.py)
            self._bundles = env_step.bundles([e.ep for e in self.envs])
            self._blk = np.zeros(N, dtype=np.int64)
            for i in arms:
                self._sync_from(i)
        infos: dict = {}
        for i in arms:
            infos = self._add_info(infos, self._arm_info(i), i)
        self._started = True
        return self._observations(), infos

    def step(self, actions):
        """Every arm one control period (module docstring: autoreset)."""
        if not self._started:
            raise RuntimeError("step() before reset()")
        u = self._torques(actions)
        mode = self.autoreset_mode
        pending = self._done.copy()
        if mode == AutoresetMode.DISABLED and pending.any():
            raise RuntimeError(f"arms {np.flatnonzero(pending).tolist()} ended: reset them with "
                               "reset(options={'reset_mask': mask}) (autoreset_mode Disabled)")
        live = ~pending
        k = self._k
        nxt = np.where(k + 1 >= self.n_ticks, env_step.NEXT_HORIZON,
                       np.where(k + 1 == self._end, env_step.NEXT_BLOCK, env_step.NEXT_SENSE))
        j = k - self._blk
        env_step.step_many(self._bundles, k, j, u, nxt, live, self._rp, self._out)
        out = self._out
        term, trunc = self._term, self._trunc
        term[:] = False
        trunc[:] = False
        special = live & ((nxt != env_step.NEXT_SENSE) | (out[:, env_step.O_CODE] != 0))
        k[live] += 1
        stops: dict[int, tuple] = {}
        for i in np.flatnonzero(special):
            stop = self._after_arm(i, float(u[i]), int(nxt[i]))
            if stop is not None:
                stops[i] = stop
                term[i] = True
            elif k[i] >= self.n_ticks:
                trunc[i] = True
        rewards = out[:, env_step.O_REWARD].copy()
        done = term | trunc
        infos = self._infos(stops)
        if mode == AutoresetMode.SAME_STEP and done.any():
            obs = self._observations()
            for i in np.flatnonzero(done):
                infos = self._add_info(infos, {"final_obs": obs[i],
                                               "final_info": self._arm_info(i, stops.get(i))}, i)
                self._reset_arm(i, None, None)
            infos = self._merge_reset_infos(infos, done)
            done[:] = False
        for i in np.flatnonzero(pending):  # NextStep: the arms that ended at the last step
            self._reset_arm(i, None, None)
            rewards[i] = 0.0
        if pending.any():
            infos = self._merge_reset_infos(infos, pending)
        self._done = done
        return self._observations(), rewards, term.copy(), trunc.copy(), infos

    def close_extras(self, **kwargs) -> None:
        for i, env in enumerate(self.envs):
            env._k = int(self._k[i])
            env.close()

    # -- helpers -----------------------------------------------------------------------------
    def _torques(self, actions) -> np.ndarray:
        """The commanded torques (N,) N·m, as each single env reads its action."""
        a = np.asarray(actions)
        if a.ndim == 2 and a.shape[0] == self.num_envs:
            u = a[:, 0].astype(np.float64)
        else:
            u = np.array([action_torque(x) for x in a], dtype=np.float64)
        e0 = self.envs[0]
        if e0.normalize_action:
            u = u * e0.rho
        bad = ~np.isfinite(u) & ~self._done
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"action of arm {i} must be a finite torque (N·m), got {u[i]}")
        return u

    def _reset_arm(self, i: int, seed, options, sync: bool = True) -> None:
        env = self.envs[i]
        env._k = int(self._k[i])
        env.reset(seed=seed, options=options)
        if sync:
            self._sync_from(i)
        self._seed[i] = env.episode_seed
        self._done[i] = False

    def _sync_from(self, i: int) -> None:
        """Arm i's tick, block and observation row from its env (after Python touched it)."""
        env = self.envs[i]
        self._k[i], self._end[i] = env._k, env._block_end
        self._out[i] = env._out
        self._blk[i] = env._blk
        self._bundles[i] = env_step.bundle(env.ep)

    def _after_arm(self, i: int, u: float, nxt: int):
        """The single env's own end-of-tick (block change, stop, horizon) for arm i."""
        env = self.envs[i]
        env._out[:] = self._out[i]
        k = int(self._k[i]) - 1
        env._k = k
        stop = env._after_tick(k, u, nxt, int(self._out[i, env_step.O_CODE]))
        if stop is not None or env._k >= env.n_ticks:
            env._end(stop)
        env._mode = int(env._out[env_step.O_MODE])
        self._sync_from(i)
        return stop

    def _observations(self) -> np.ndarray:
        return self._out[:, : self._n_obs].astype(self.single_observation_space.dtype)

    def _arm_info(self, i: int, stop=None) -> dict:
        env = self.envs[i]
        env._k = int(self._k[i])
        env._mode = int(self._out[i, env_step.O_MODE])
        return env._info(float(self._out[i, env_step.O_SAT_U]),
                         None if stop is None else (stop[0], stop[2]))

    def _infos(self, stops: dict) -> dict:
        """The step's infos as SyncVectorEnv batches N single infos."""
        N = self.num_envs
        out = self._out
        mode = out[:, env_step.O_MODE].astype(np.int64)
        ones = np.ones(N, dtype=bool)
        infos = {"t": self._k * self.period_s, "seed": self._seed.copy(),
                 "sat_u": out[:, env_step.O_SAT_U].copy(), "mode": mode,
                 "mode_index": mode.copy(), "mode_number": mode + 1}
        for key in _ALWAYS:
            infos[f"_{key}"] = ones.copy()
        if self.envs[0].randomized is not None:
            for i, env in enumerate(self.envs):
                infos = self._add_info(infos, {"randomized": env.randomized}, i)
        for i, stop in stops.items():
            infos = self._add_info(infos, {"stop_reason": stop[0], "stop_detail": stop[2]}, i)
        return infos

    def _merge_reset_infos(self, infos: dict, pending: np.ndarray) -> dict:
        """The reset arms' infos in place of their step's (NextStep autoreset)."""
        for i in np.flatnonzero(pending):
            for key in ("stop_reason", "stop_detail"):
                if key in infos:
                    infos[key][i] = None
                    infos[f"_{key}"][i] = False
            infos = self._add_info(infos, self._arm_info(i), i)
        for key in ("stop_reason", "stop_detail"):  # as SyncVectorEnv: no key no arm has
            if key in infos and not infos[f"_{key}"].any():
                del infos[key], infos[f"_{key}"]
        return infos
