"""The Markov-switched arm as a Gymnasium environment: ``arm_testbed/MarkovArm-v0``.

    import gymnasium as gym

    # the module:id form imports the module that registers the id, in any process (subprocess
    # vector envs under forkserver or spawn too)
    env = gym.make("arm_testbed.gym_env:arm_testbed/MarkovArm-v0", scenario="example2")
    obs, info = env.reset(seed=1)            # the same mode path as `arm-testbed run --seed 1`
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

- **Step** = one control period T_c (``control_period_s``; default the scenario's controller
  period, 1 ms on Example 2): the torque is held and the arm advanced by the episode kernel's
  own stages (:class:`arm_testbed.sim.episode.KernelEpisode`: ``sense_tick`` / ``act_tick``,
  as a Python controller's episode runs them), disturbances, uncertainty, sensing, actuation
  and mode switches included. MuJoCo scenarios only. The act stage of tick k and the sensing
  stage of tick k + 1 run in one compiled call (:mod:`arm_testbed.sim.env_step`); N arms in
  one call: ``arm_testbed/MarkovArmVec-v0`` (:mod:`arm_testbed.gym_vector`).
- **Observation** ``[x1 (rad), x2 (rad/s), mode_index]`` (``dtype``, default float64): the
  state as the sensing stage measures it and the mode as the mode-observation stage reports it
  (what a plug-in's ``step`` gets), as a 0-based index 0 … s−1 (a Box coordinate, as RL code
  indexes it; ``run``, the figures and the viewers number the modes 1 … s: mode = index + 1,
  ``info["mode_number"]``); ``[x1, x2]`` with ``observe_mode=False``. After the last period
  (truncation) the state is MuJoCo's. ``info["mode_index"]`` repeats the index (``info["mode"]``
  is the same, kept for older code).
- **Action** ``Box(−ρ, ρ, (1,))``: the commanded torque in N·m (ρ = the scenario's torque
  limit); MuJoCo's actuator saturates it at ±ρ as in every episode. With
  ``normalize_action=True``: ``Box(−1, 1, (1,))``, the torque is ρ·a.
- **Reward** ``−reward_scale·(‖x_{k+1}‖² + c·u_k²)·T_c`` with ``c = u_weight`` (default 0.01
  rad²/(N·m)²) and ``reward_scale`` 1 by default: the return is then a Riemann sum of
  −∫(‖x‖² + c u²) dt (≈ −3 over 5 s on Example 2; PPO's value loss is ~1e-6 at that scale:
  ``reward_scale=100`` makes it ≈ −300).
- **For RL libraries**: ``arm_testbed/MarkovArmNormalized-v0`` is the same env with float32
  spaces, ``normalize_action=True`` and ``reward_scale=100``: Gymnasium's ``check_env`` passes
  it and warns only that the state is unbounded (it is: ±∞ until the divergence bound ends the
  episode); ``dtype="float32"`` alone gives float32 spaces.
- **Episode**: truncated after the scenario's horizon (``duration_s`` overrides it);
  terminated when ‖x‖ exceeds the scenario's divergence bound, the state is not finite, or
  MuJoCo warns (``info["stop_reason"]``).
- **Seeds**: ``reset(seed=s)`` draws the mode path with :func:`arm_testbed.sim.episode.draw_exogenous`
  (seed s), exactly as ``run --seed s``; ``reset()`` without a seed continues the env's
  generator (``self.np_random``), which draws the next episode's seed.
- **Domain randomisation**: ``randomize=`` a TOML file's path or a dict of distributions
  (:mod:`arm_testbed.model.randomize`, as ``run --randomize``; a scenario's ``[randomize]``
  too) draws a new true plant at each ``reset(seed=s)`` from s, exactly as ``run --seed s
  --randomize FILE`` does; the action space keeps the design ρ, and
  ``info["randomized"]`` gives the design and drawn values.
- **Disturbance plug-ins**: ``disturbance=`` ``"file.py:Class"`` / ``"module:Class"`` (imported
  because it is named here; ``disturbance_params=`` its ``[params]`` TOML) or an object with
  ``reset``/``torque`` (plant/disturbance_plugin.py; default: the scenario's ``[disturbance]
  plugin``): a fresh instance at each ``reset(seed=s)``, ``reset(s, x0, mode)``, and its
  ``torque(t_k, x_k, r_k)`` on the true state added to the load before each action; one that
  raises or returns NaN ends the episode (``info["stop_reason"] = "disturbance_error"``).
- **Recording**: ``record_dir=DIR`` writes each episode as ``DIR/<record_name>_ep<NNNN>.mcap``
  (and ``.rrd`` with ``record_rrd=True``) through the same telemetry as ``run``; ``arm-testbed
  replay``/``figures``/``view`` read them (there is no plug-in to re-simulate: no --verify);
  ``record_log_rate`` ("full" or Hz, as ``run --log-rate``) decimates them.
- **Rendering**: ``render_mode="rgb_array"`` renders MuJoCo's scene offscreen (``mujoco.Renderer``);
  headless machines need an OpenGL backend: ``MUJOCO_GL=osmesa`` with ``libosmesa6`` installed
  or ``MUJOCO_GL=egl`` (with a GPU driver's EGL, or Mesa's).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import gymnasium
import numpy as np
from gymnasium import spaces

from arm_testbed.control.plugin import PluginSpec
from arm_testbed.harness.run import close_telemetry, open_telemetry
from arm_testbed.harness.run_info import NOT_APPLICABLE, RunInfo
from arm_testbed.harness.setup import (
    BuiltinLaw,
    Setup,
    resolve_controller,
    scenario_disturbance,
)
from arm_testbed.model import randomize as _randomize
from arm_testbed.model import scenario as _scenario
from arm_testbed.plant.disturbance_plugin import torque_value
from arm_testbed.sim import env_step, kernel
from arm_testbed.sim.blocks import (
    DISTURBANCE_ERROR,
    INTERRUPTED,
    BlockSink,
    EpisodeResult,
    record_stop,
    switch_events,
)
from arm_testbed.sim.episode import KernelEpisode, draw_exogenous, make_plant

ENV_ID = "arm_testbed/MarkovArm-v0"
#: The same env for RL libraries: float32 spaces, actions in [−1, 1] (torque ρ·a), reward × 100.
NORMALIZED_ID = "arm_testbed/MarkovArmNormalized-v0"
NORMALIZED_KWARGS = {"dtype": "float32", "normalize_action": True, "reward_scale": 100.0}
#: N arms in one compiled call (``gym.make_vec(VEC_ENV_ID, num_envs=N)``; arm_testbed/gym_vector.py).
VEC_ENV_ID = "arm_testbed/MarkovArmVec-v0"
#: ``gym.make`` ids that import this module first, so they resolve in any process (a subprocess
#: vector env's workers under forkserver or spawn, which never ran the parent's imports).
ENV_ID_ANY_PROCESS = f"arm_testbed.gym_env:{ENV_ID}"
NORMALIZED_ID_ANY_PROCESS = f"arm_testbed.gym_env:{NORMALIZED_ID}"


def action_torque(action) -> float:
    """The first coordinate of an action as a Python float (an array of shape (1,) the fast
    way; anything array-like as numpy reads it)."""
    if type(action) is np.ndarray and action.ndim == 1:
        return float(action[0])
    return float(np.asarray(action, dtype=np.float64).reshape(-1)[0])


class MarkovArmEnv(gymnasium.Env):
    """The arm of a scenario as a Gymnasium environment (module docstring: spaces, reward)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, scenario: str | Path = "example2", *, observe_mode: bool = True,
                 u_weight: float = 0.01, duration_s: float | None = None,
                 control_period_s: float | None = None,
                 record_dir: str | Path | None = None, record_name: str = "gym",
                 record_rrd: bool = False, record_force: bool = False,
                 record_log_rate: str | float = "full",
                 render_mode: str | None = None, width: int = 480, height: int = 360,
                 dtype: str | type = np.float64, normalize_action: bool = False,
                 reward_scale: float = 1.0, randomize=None, disturbance=None,
                 disturbance_params: str | Path | None = None) -> None:
        self.sc = _scenario.load(scenario)
        if randomize is not None:  # domain randomisation: a true plant per reset(seed=...)
            from arm_testbed.model.randomize import from_dict

            self.sc = _scenario.with_randomize(self.sc, from_dict(randomize))
        sc = self.sc
        # a disturbance plug-in (``disturbance=`` a spec or an object; else the scenario's)
        self.disturbance = _disturbance_spec(sc, disturbance, disturbance_params)
        self._dist = None
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.observe_mode = bool(observe_mode)
        self.u_weight = float(u_weight)
        self.rho = float(sc.system.torque_limit)
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.float32, np.float64):
            raise ValueError(f"dtype must be float32 or float64, got {self.dtype}")
        self.normalize_action = bool(normalize_action)
        self.reward_scale = float(reward_scale)
        if not (math.isfinite(self.reward_scale) and self.reward_scale > 0):
            raise ValueError(f"reward_scale must be a finite number > 0, got {reward_scale}")
        params = resolve_controller(sc, None)  # the episode's settings (kernel bundles)
        if control_period_s is None:  # the scenario's controller period (1 ms on Example 2)
            control_period_s = params.period_s
        self.params = dataclasses.replace(params, period_s=float(control_period_s))
        self.period_s = float(control_period_s)
        self.spt = int(round(self.period_s / sc.physics_dt_s))
        if self.spt < 1 or abs(self.spt * sc.physics_dt_s - self.period_s) > 1e-9 * self.period_s:
            raise ValueError(f"control_period_s = {self.period_s} s is not an integer multiple of "
                             f"the physics step {sc.physics_dt_s} s")
        self.duration_s = float(duration_s if duration_s is not None else sc.duration_s)
        self.n_ticks = int(math.floor(self.duration_s / self.period_s + 1e-9))
        s = sc.system.s
        # the widths of the setup: state n (2: angle rad, rate rad/s), input m (1: torque N·m)
        self.setup = Setup(sc, BuiltinLaw(self.params), sc.seed, self.duration_s)
        n, m = self.setup.n, self.setup.m
        hi = np.array([np.inf] * n + ([s - 1.0] if self.observe_mode else []))
        lo = np.array([-np.inf] * n + ([0.0] if self.observe_mode else []))
        self.observation_space = spaces.Box(lo.astype(self.dtype), hi.astype(self.dtype),
                                            dtype=self.dtype)
        bound = 1.0 if self.normalize_action else self.rho  # normalised: torque = ρ·a
        self.action_space = spaces.Box(-bound, bound, shape=(m,), dtype=self.dtype)
        if sc.backend != "mujoco":
            raise ValueError("the Gymnasium environment steps the MuJoCo arm (backend = "
                             f"\"mujoco\"); {sc.name} runs the {sc.backend} backend")
        self.plant = make_plant(sc)
        self.B = max(1, int(round(1.0 / self.period_s)))  # ticks per block: 1 s, as run's
        self.sink = None
        self.record_dir = Path(record_dir) if record_dir is not None else None
        self.record_name, self.record_rrd, self.record_force = record_name, record_rrd, record_force
        from arm_testbed.telemetry.log_rate import parse_stride

        self.record_stride = parse_stride(record_log_rate, 1.0 / self.period_s, "record_log_rate")
        self.width, self.height = int(width), int(height)
        self._renderer = None
        self._telemetry = None
        self._episodes = 0
        self._k = 0
        self._done = True
        self._mode = int(sc.system.initial_mode)
        self.episode_seed: int | None = None
        self.randomized: dict | None = None

    # -- Gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._finish_recording()
        ep_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2**32))
        self.episode_seed = ep_seed
        sc = _randomize.episode_plant(self.sc, ep_seed)  # the scenario's own without [randomize]
        if sc is not self.sc:  # a drawn plant: its own per-mode MuJoCo models
            self.plant = make_plant(sc)
        self.randomized = sc.randomized
        self.exo = draw_exogenous(sc, ep_seed, self.duration_s)
        # the episode kernel's stages, as a Python controller's episode runs them
        self.ep = KernelEpisode(sc, self.params, self.plant, self.exo, self.n_ticks, self.B,
                                builtin=False)
        self.ep.warmup()
        self.result = EpisodeResult(sc.name, ep_seed, self.duration_s, sc.physics_dt_s,
                                    self.period_s, self.exo, self.ep.rec, 0.0,
                                    randomized=sc.randomized)
        switch_events(self.ep.rec, self.exo.path)
        self._start_recording(ep_seed)
        self.sink = BlockSink(self.result, sc.system.torque_limit, False,
                               self._telemetry.on_block if self._telemetry else None)
        self._k = 0
        self._blk = 0
        self._done = self.n_ticks == 0
        failed = self._start_disturbance(ep_seed)
        self._start_stepping()
        if failed is not None:  # the plug-in's reset raised: the episode ends at t = 0
            self._end(failed)
            return self._observation(), self._info(0.0, (failed[0], failed[2]))
        return self._observation(), self._info(0.0, None)

    def step(self, action):
        if self._done:
            raise RuntimeError("step() after the episode ended: call reset()")
        u = action_torque(action)
        if self.normalize_action:
            u *= self.rho
        if not math.isfinite(u):
            raise ValueError(f"action must be a finite torque (N·m), got {u}")
        k = self._k
        if self._dist is not None:  # its torque on the true state, added to the tick's load
            failed = self._disturb(k, k - self._blk)
            if failed is not None:
                self._end(failed)
                return (self._observation(), 0.0, True, False,
                        self._info(0.0, (failed[0], failed[2])))
        nxt = self._next_stage(k)
        env_step.step(self._bundles, 0, k, k - self._blk, u, nxt, self._rp, self._out)
        out = self._out
        stop = self._after_tick(k, u, nxt, int(out[env_step.O_CODE]))
        k = self._k
        terminated = stop is not None
        truncated = not terminated and k >= self.n_ticks
        if terminated or truncated:
            self._end(stop)
        self._mode = mode = int(out[env_step.O_MODE])
        info = {"t": k * self.period_s, "seed": self.episode_seed,
                "sat_u": float(out[env_step.O_SAT_U]), "mode": mode, "mode_index": mode,
                "mode_number": mode + 1}
        if self.randomized is not None:  # the episode's drawn plant: design and drawn values
            info["randomized"] = self.randomized
        if stop is not None:
            info["stop_reason"], info["stop_detail"] = stop[0], stop[2]
        return self._observation(), float(out[env_step.O_REWARD]), terminated, truncated, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        import mujoco

        arm = getattr(self.plant, "arm", None)
        if arm is None:
            raise RuntimeError("rendering needs the MuJoCo backend")
        mode = self._true_mode()  # one renderer per mode's model: the payload's size shows it
        if self._renderer is None:
            self._renderer = {}
            self._camera = mujoco.MjvCamera()
            self._camera.lookat[:] = (0.0, 0.0, -0.1)
            self._camera.distance, self._camera.azimuth, self._camera.elevation = 0.9, 90.0, -10.0
        if mode not in self._renderer:
            try:
                self._renderer[mode] = mujoco.Renderer(arm.models[mode], self.height, self.width)
            except Exception as exc:  # noqa: BLE001 - no OpenGL context on this machine
                raise RuntimeError("offscreen rendering needs an OpenGL backend: set "
                                   "MUJOCO_GL=osmesa (apt-get install libosmesa6) or egl before "
                                   f"importing mujoco ({exc})") from None
        data = self.plant.data
        mujoco.mj_forward(arm.models[mode], data)
        renderer = self._renderer[mode]
        renderer.update_scene(data, camera=self._camera)
        return renderer.render().copy()

    def close(self) -> None:
        self._finish_recording()
        for r in (self._renderer or {}).values():
            r.close()
        self._renderer = None

    # -- helpers -----------------------------------------------------------------------------
    def _start_stepping(self) -> None:
        """The compiled step's bundles, reward parameters and observation row, and tick 0's
        sensing stage (the first observation)."""
        ep = self.ep
        self._out = np.zeros(env_step.W_OUT)
        self._obs_row = self._out[: self.setup.n + (1 if self.observe_mode else 0)]
        self._rp = env_step.reward_params(self.u_weight, self.period_s, self.reward_scale)
        self._out[env_step.O_X1], self._out[env_step.O_X2] = ep.x0[0], ep.x0[1]
        self._out[env_step.O_MODE] = self._mode = int(ep.sig[1][0])
        self._block_end = min(self.B, self.n_ticks)
        if self.n_ticks:
            ep.prepare_block(0, self._block_end)
            self._bundles = env_step.bundles([ep])
            env_step.sense(self._bundles, 0, 0, 0, 0.0, self._rp, self._out)
            self._mode = int(self._out[env_step.O_MODE])

    def _next_stage(self, k: int) -> int:
        """What follows tick k's act stage (env_step.NEXT_*)."""
        if k + 1 >= self.n_ticks:
            return env_step.NEXT_HORIZON
        return env_step.NEXT_BLOCK if k + 1 == self._block_end else env_step.NEXT_SENSE

    def _after_tick(self, k: int, u: float, nxt: int, code: int):
        """After the compiled step of tick k: the tick counted; at a block's end the block
        handed on, the next one drawn and tick k + 1 sensed; the stop (reason, t, detail) or
        None."""
        self._k = k + 1
        if code == 0:
            if nxt != env_step.NEXT_BLOCK:
                return None
            ep, k1 = self.ep, k + 1
            self._flush(k1 - self._blk)
            self._blk = k1
            self._block_end = min(k1 + self.B, self.n_ticks)
            ep.prepare_block(k1, self._block_end)
            self._bundles[0] = env_step.bundle(ep)
            code = env_step.sense(self._bundles, 0, k1, 0, u, self._rp, self._out)
            if code == kernel.OK:
                return None
            code += env_step.CODE_SENSE
        if code >= env_step.CODE_SENSE:
            return self.ep.stop_detail(code - env_step.CODE_SENSE, (k + 1) * self.period_s)
        return self.ep.stop_detail(code - env_step.CODE_ACT, k * self.period_s)

    def _end(self, stop) -> None:
        """The episode's end (horizon or stop): its last rows handed on, the recording closed."""
        self._done = True
        self._flush(self._k - self._blk)
        if stop is not None:
            record_stop(self.result, *stop)
        self._finish_recording()

    def _true_mode(self) -> int:
        start, mode = self.ep.seg
        return int(mode[np.searchsorted(start, self._k, side="right") - 1])

    def _flush(self, rows: int) -> None:
        """Hand the block's acted rows to the metrics, the envelope and the recording."""
        rec = self.ep.rec
        rec.block_rows = rows
        rec.rows = self._blk + rows
        self.sink.block(self._blk)

    def _observation(self) -> np.ndarray:
        """A copy of the observation row (x as sensed, σ; ``dtype``)."""
        return np.array(self._obs_row, dtype=self.dtype)

    def _info(self, applied: float, stop) -> dict:
        info = {"t": self._k * self.period_s, "seed": self.episode_seed, "sat_u": applied,
                "mode": self._mode, "mode_index": self._mode, "mode_number": self._mode + 1}
        if self.randomized is not None:  # the episode's drawn plant: design and drawn values
            info["randomized"] = self.randomized
        if stop is not None:
            info["stop_reason"], info["stop_detail"] = stop
        return info

    # -- a disturbance plug-in (plant/disturbance_plugin.py), as sim/tick_loop.py ticks it --
    def _start_disturbance(self, ep_seed: int) -> tuple[str, float, str] | None:
        """A fresh instance for the episode, ``reset(seed, x0, mode)``; the stop when it raises."""
        self._dist = None
        if self.disturbance is None:
            return None
        from arm_testbed.sim.tick_loop import reset_disturbance

        self.result.disturbance = self.disturbance.record()
        self._dist = self.disturbance.make()
        failed = reset_disturbance(self._dist, ep_seed, self.ep.x0, int(self.ep.seg[1][0]))
        return None if failed is None else (failed[0], 0.0, failed[1])

    def _disturb(self, k: int, j: int) -> tuple[str, float, str] | None:
        """Add the plug-in's ``torque(t_k, x_k, r_k)`` (N·m) to tick k's load; the stop when it
        raises or returns no finite number."""
        ep, t = self.ep, k * self.period_s
        try:
            tau = torque_value(self._dist.torque(t, ep.st[kernel.S_X][0].copy(),
                                                 int(ep.st[kernel.S_MODE][0])))
        except Exception as exc:  # noqa: BLE001 - the plug-in's failure ends its episode
            return DISTURBANCE_ERROR, t, f"{type(exc).__name__}: {exc}"
        load = ep.blk[3]
        load[j] = load[j] + tau
        return None

    # -- recording (the run's telemetry; arm_testbed/telemetry/outputs.py) -------------------
    def _agent_spec(self) -> PluginSpec:
        return PluginSpec(f"gymnasium agent ({ENV_ID})", "gymnasium", "agent", None, "",
                          self.period_s)

    def _start_recording(self, ep_seed: int) -> None:
        self._telemetry = None
        if self.record_dir is None:
            return
        from arm_testbed.telemetry.outputs import RunOutputs

        name = f"{self.record_name}_ep{self._episodes:04d}"
        self._episodes += 1
        outputs = RunOutputs(self.record_dir, name, mcap=True, rrd=self.record_rrd,
                             force=self.record_force)
        outputs.check()
        outputs.claim()  # released when the recording is finished (_finish_recording)
        spec = self._agent_spec()
        setup = Setup(self.sc, BuiltinLaw(self.params), ep_seed, self.duration_s,
                      disturbance=self.disturbance)
        self._run_info = RunInfo.of(setup, {"verdict": NOT_APPLICABLE}, controller=spec.spec,
                                    kind="gymnasium")
        self._telemetry = open_telemetry(setup, outputs, self._run_info, params=spec,
                                         log_stride=self.record_stride)

    def _finish_recording(self) -> None:
        tel = self._telemetry
        self._telemetry = None
        if getattr(self, "sink", None) is None:
            return
        if not self._done:  # reset/close before the end: what was stepped, as interrupted
            self._done = True
            self._flush(self._k - self._blk)
            record_stop(self.result, INTERRUPTED, self._k * self.period_s,
                  "episode not finished (reset or close)")
        self.sink.finish()
        self.sink = None
        if tel is None:
            return
        try:
            summary = close_telemetry(tel, self._run_info, self.result, self.sc)
        finally:
            tel.outputs.release()
        self.last_recording = summary


def _disturbance_spec(sc, disturbance, params_file):
    """The env's disturbance plug-in: ``disturbance`` a spec string (imported because it is
    named here, ``params_file`` its ``[params]`` TOML) or an object with reset/torque; without
    it the scenario's ``[disturbance] plugin``; None when neither."""
    if disturbance is None:
        return scenario_disturbance(sc)
    from arm_testbed.plant import disturbance_plugin as dp

    if isinstance(disturbance, str | Path):
        return dp.load_disturbance(str(disturbance), None if params_file is None
                                   else Path(params_file))
    return dp.from_instance(disturbance)


def register() -> None:
    """Register ``arm_testbed/MarkovArm-v0``, ``arm_testbed/MarkovArmNormalized-v0`` and the
    vector form ``arm_testbed/MarkovArmVec-v0`` with Gymnasium (idempotent)."""
    if VEC_ENV_ID not in gymnasium.registry:
        gymnasium.register(id=VEC_ENV_ID, entry_point="arm_testbed.gym_env:MarkovArmEnv",
                           vector_entry_point="arm_testbed.gym_vector:MarkovArmVecEnv",
                           disable_env_checker=False)
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="arm_testbed.gym_env:MarkovArmEnv",
                           disable_env_checker=False)
    if NORMALIZED_ID not in gymnasium.registry:
        gymnasium.register(id=NORMALIZED_ID, entry_point="arm_testbed.gym_env:MarkovArmEnv",
                           kwargs=dict(NORMALIZED_KWARGS), disable_env_checker=False)


register()
