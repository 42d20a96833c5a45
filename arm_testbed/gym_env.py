"""The Markov-switched arm as a Gymnasium environment: ``arm_testbed/MarkovArm-v0``.

    import gymnasium as gym
    import arm_testbed.gym_env  # registers the id (so does `import arm_testbed` after gymnasium)

    env = gym.make("arm_testbed/MarkovArm-v0", scenario="example2")
    obs, info = env.reset(seed=1)            # the same mode path as `arm-testbed run --seed 1`
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

- **Step** = one control period T_c (``control_period_s``; default the scenario's controller
  period, 1 ms on Example 2): the
  torque is held and the plant advanced by the same code as an episode's
  (:class:`arm_testbed.plant.mujoco_arm.ArmPhysics`, or the ODE reference on ODE scenarios),
  disturbances, uncertainty and mode switches included.
- **Observation** ``[x1 (rad), x2 (rad/s), mode]`` (float64; mode = the 0-based mode index),
  or ``[x1, x2]`` with ``observe_mode=False``.
- **Action** ``Box(−ρ, ρ, (1,))``: the commanded torque in N·m (ρ = the scenario's torque
  limit); MuJoCo's actuator saturates it at ±ρ as in every episode.
- **Reward** ``−(‖x_{k+1}‖² + c·u_k²)·T_c`` with ``c = u_weight`` (default 0.01 rad²/(N·m)²):
  the return is a Riemann sum of −∫(‖x‖² + c u²) dt.
- **Episode**: truncated after the scenario's horizon (``duration_s`` overrides it);
  terminated when ‖x‖ exceeds the scenario's divergence bound, the state is not finite, or
  MuJoCo warns (``info["stop_reason"]``).
- **Seeds**: ``reset(seed=s)`` draws the mode path with :func:`arm_testbed.sim.episode.draw_exogenous`
  (seed s), exactly as ``run --seed s``; ``reset()`` without a seed continues the env's
  generator (``self.np_random``), which draws the next episode's seed.
- **Recording**: ``record_dir=DIR`` writes each episode as ``DIR/<record_name>_ep<NNNN>.mcap``
  (and ``.rrd`` with ``record_rrd=True``) through the same telemetry as ``run``; ``arm-testbed
  replay``/``figures``/``view`` read them (there is no plug-in to re-simulate: no --verify).
- **Rendering**: ``render_mode="rgb_array"`` renders MuJoCo's scene offscreen (``mujoco.Renderer``);
  headless machines need an OpenGL backend: ``MUJOCO_GL=osmesa`` with ``libosmesa6`` installed
  (EGL is not available everywhere).
"""

from __future__ import annotations

import math
from pathlib import Path

import gymnasium
import numpy as np
from gymnasium import spaces

from arm_testbed.commands import runner
from arm_testbed.control.plugin import PluginSpec
from arm_testbed.model import scenario as _scenario
from arm_testbed.sim.episode import EpisodeResult, _stop, draw_exogenous, make_plant
from arm_testbed.telemetry.recorder import Recorder, column_shapes

ENV_ID = "arm_testbed/MarkovArm-v0"


class MarkovArmEnv(gymnasium.Env):
    """The arm of a scenario as a Gymnasium environment (module docstring: spaces, reward)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, scenario: str | Path = "example2", *, observe_mode: bool = True,
                 u_weight: float = 0.01, duration_s: float | None = None,
                 control_period_s: float | None = None,
                 record_dir: str | Path | None = None, record_name: str = "gym",
                 record_rrd: bool = False, record_force: bool = False,
                 render_mode: str | None = None, width: int = 480, height: int = 360) -> None:
        self.sc = _scenario.load(scenario)
        sc = self.sc
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.observe_mode = bool(observe_mode)
        self.u_weight = float(u_weight)
        self.rho = float(sc.system.torque_limit)
        if control_period_s is None:  # the scenario's controller period (1 ms on Example 2)
            control_period_s = runner.resolve_controller(sc, None).period_s
        self.period_s = float(control_period_s)
        self.spt = int(round(self.period_s / sc.physics_dt_s))
        if self.spt < 1 or abs(self.spt * sc.physics_dt_s - self.period_s) > 1e-9 * self.period_s:
            raise ValueError(f"control_period_s = {self.period_s} s is not an integer multiple of "
                             f"the physics step {sc.physics_dt_s} s")
        self.duration_s = float(duration_s if duration_s is not None else sc.duration_s)
        self.n_ticks = int(math.floor(self.duration_s / self.period_s + 1e-9))
        s = sc.system.s
        hi = np.array([np.inf, np.inf] + ([s - 1.0] if self.observe_mode else []))
        lo = np.array([-np.inf, -np.inf] + ([0.0] if self.observe_mode else []))
        self.observation_space = spaces.Box(lo, hi, dtype=np.float64)
        self.action_space = spaces.Box(-self.rho, self.rho, shape=(1,), dtype=np.float64)
        self.plant = make_plant(sc)
        self.record_dir = Path(record_dir) if record_dir is not None else None
        self.record_name, self.record_rrd, self.record_force = record_name, record_rrd, record_force
        self.width, self.height = int(width), int(height)
        self._renderer = None
        self._telemetry = None
        self._episodes = 0
        self._k = 0
        self._done = True
        self.episode_seed: int | None = None

    # -- Gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._finish_recording()
        ep_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2**32))
        self.episode_seed = ep_seed
        self.exo = draw_exogenous(self.sc, ep_seed, self.duration_s)
        self.plant.begin(self.exo.path, self.n_ticks * self.spt, self.spt)
        self._k = 0
        self._done = False
        self._obs = self.plant.observe() if self.n_ticks else None
        self._start_recording(ep_seed)
        return self._observation(), self._info(0.0, None)

    def step(self, action):
        if self._done:
            raise RuntimeError("step() after the episode ended: call reset()")
        u = float(np.asarray(action, dtype=np.float64).reshape(-1)[0])
        if not math.isfinite(u):
            raise ValueError(f"action must be a finite torque (N·m), got {u}")
        k, Tc = self._k, self.period_s
        t = k * Tc
        x, omega, mode, d0, f = self._obs
        d1, d2, F = self.plant.exogenous_at(t, x)
        pos, quat = self.plant.pose_at_tick()
        applied = self.plant.advance(u)
        self._record_row(k, t, x, omega, mode, d0, f, u, applied, d1, d2, F, pos, quat)
        self._k = k + 1
        stop = None
        warning = self.plant.warning()
        if warning is not None:
            stop = ("mujoco_warning", warning)
        if self._k < self.n_ticks:
            self._obs = self.plant.observe()
        else:
            self._obs = (self.plant.x, omega, int(self.plant.modes[self._k])
                         if hasattr(self.plant, "modes") else mode, d0, f)
        x_next = self._obs[0]
        sq = float(x_next @ x_next)
        if stop is None and not math.isfinite(sq):
            stop = ("nonfinite", "plant state is NaN or inf")
        elif stop is None and sq > self.sc.divergence_bound ** 2:
            stop = ("diverged", f"||x|| = {math.sqrt(sq):.3g} > divergence_bound = "
                    f"{self.sc.divergence_bound:g}")
        terminated = stop is not None
        truncated = not terminated and self._k >= self.n_ticks
        reward = -(sq + self.u_weight * u * u) * Tc if math.isfinite(sq) else -math.inf
        if terminated or truncated:
            self._done = True
            if stop is not None and self._result is not None:
                _stop(self._result, stop[0], self._k * Tc, stop[1])
            self._finish_recording()
        info = self._info(applied, stop)
        return self._observation(), float(reward), terminated, truncated, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        import mujoco

        arm = getattr(self.plant, "arm", None)
        if arm is None:
            raise RuntimeError("rendering needs the MuJoCo backend (this scenario runs the ODE "
                               "reference)")
        if self._renderer is None:
            try:
                self._renderer = mujoco.Renderer(arm.models[0], self.height, self.width)
            except Exception as exc:  # noqa: BLE001 - no OpenGL context on this machine
                raise RuntimeError("offscreen rendering needs an OpenGL backend: set "
                                   "MUJOCO_GL=osmesa (apt-get install libosmesa6) or egl before "
                                   f"importing mujoco ({exc})") from None
            self._camera = mujoco.MjvCamera()
            self._camera.lookat[:] = (0.0, 0.0, -0.1)
            self._camera.distance, self._camera.azimuth, self._camera.elevation = 0.9, 90.0, -10.0
        mujoco.mj_forward(arm.models[arm.mode], arm.data)
        self._renderer.update_scene(arm.data, camera=self._camera)
        return self._renderer.render().copy()

    def close(self) -> None:
        self._finish_recording()
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -- helpers -----------------------------------------------------------------------------
    def _observation(self) -> np.ndarray:
        if self._obs is None:
            x, mode = np.asarray(self.sc.system.x0, dtype=np.float64), self.sc.system.initial_mode
        else:
            x, mode = self._obs[0], self._obs[2]
        head = [float(x[0]), float(x[1])]
        return np.array(head + ([float(mode)] if self.observe_mode else []), dtype=np.float64)

    def _info(self, applied: float, stop) -> dict:
        info = {"t": self._k * self.period_s, "seed": self.episode_seed, "sat_u": applied,
                "mode": int(self._obs[2]) if self._obs is not None else 0}
        if stop is not None:
            info["stop_reason"], info["stop_detail"] = stop
        return info

    # -- recording (the run's telemetry; arm_testbed/telemetry/outputs.py) -------------------
    _result: EpisodeResult | None = None

    def _agent_spec(self) -> PluginSpec:
        return PluginSpec(f"gymnasium agent ({ENV_ID})", "gymnasium", "agent", None, "",
                          self.period_s)

    def _start_recording(self, ep_seed: int) -> None:
        self._result = None
        if self.record_dir is None:
            return
        from arm_testbed.telemetry.outputs import RunOutputs, Telemetry

        sc, sysm = self.sc, self.sc.system
        name = f"{self.record_name}_ep{self._episodes:04d}"
        self._episodes += 1
        outputs = RunOutputs(self.record_dir, name, mcap=True, rrd=self.record_rrd,
                             force=self.record_force)
        outputs.check()
        spec = self._agent_spec()
        info = {"scenario": sc.name, "controller": spec.spec, "kind": "gymnasium",
                "seed": ep_seed, "duration_s": self.duration_s, "physics_dt": sc.physics_dt_s,
                "control_dt": self.period_s, "backend": sc.backend,
                "torque_limit": sysm.torque_limit, "gain_verdict": "not_applicable",
                "gains_unverified": False}
        self._run_info = info
        shapes = column_shapes(sysm.n, sysm.r, 0, sysm.modes[0].C1.shape[0])
        self._result = EpisodeResult(sc.name, ep_seed, self.duration_s, sc.physics_dt_s,
                                     self.period_s, self.exo, Recorder(shapes, self.n_ticks), 0.0)
        rec = self._result.recorder
        path = self.exo.path
        for j, t_switch in enumerate(path.times[1:], start=1):
            rec.events.append({"t": float(t_switch), "kind": "mode_switch",
                               "from": int(path.modes[j - 1]) + 1, "to": int(path.modes[j]) + 1})
        self._telemetry = Telemetry(outputs, sc=sc, params=spec, seed=ep_seed,
                                    duration_s=self.duration_s, run_info=info)

    def _record_row(self, k, t, x, omega, mode, d0, f, u, applied, d1, d2, F, pos, quat) -> None:
        if self._result is None:
            return
        sysm = self.sc.system
        col = self._result.recorder.columns
        col["t"][k], col["mode"][k], col["x"][k], col["omega"][k] = t, mode + 1, x, omega
        col["d0"][k], col["f"][k], col["u"][k], col["sat_u"][k] = d0, f, u, applied
        col["d3"][k] = applied - u
        col["z"][k] = sysm.modes[mode].C1 @ x + sysm.modes[mode].C2 @ omega
        col["d1"][k], col["d2"][k], col["F"][k] = d1, d2, F
        col["payload_pos"][k], col["link_quat"][k] = pos, quat
        self._result.recorder.rows = k + 1
        self._telemetry.on_tick(self._result, k)

    def _finish_recording(self) -> None:
        tel, res = self._telemetry, self._result
        self._telemetry = None
        if tel is None or res is None:
            return
        from arm_testbed.commands.run import episode_summary

        if not self._done and res.stop_reason is None:  # reset/close before the end
            _stop(res, "interrupted", self._k * self.period_s, "episode not finished (reset or "
                  "close)")
        try:
            summary = episode_summary(self._run_info, res, self.sc.system.torque_limit)
            summary.update(tel.close(res, summary))
        finally:
            tel.abort()
        self.last_recording = summary


def register() -> None:
    """Register ``arm_testbed/MarkovArm-v0`` with Gymnasium (idempotent)."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="arm_testbed.gym_env:MarkovArmEnv",
                           disable_env_checker=False)


register()
