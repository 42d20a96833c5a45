"""One closed-loop episode: the mode path, the plant (MuJoCo or ODE), the fixed-rate controller,
and the per-tick recorder.

Every random draw comes from one ``numpy.random.Generator`` seeded with the episode's seed, in a
fixed order: (1) the completion of the unknown rates, when the scenario gives none, (2) the
mode path. The same seed therefore gives bit-identical logs.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from arm_testbed.control.law import CompositeController
from arm_testbed.control.params import ControllerParams
from arm_testbed.errors import InputError
from arm_testbed.model import markov
from arm_testbed.model.scenario import Scenario
from arm_testbed.telemetry.recorder import Recorder, column_shapes


@dataclass(frozen=True)
class Exogenous:
    """Everything random about an episode, drawn before it starts."""

    seed: int
    generator: np.ndarray  # full transition-rate matrix used (1/s)
    rates_drawn: bool  # True when the unknown rates were drawn from the seed
    path: markov.ModePath


def draw_exogenous(sc: Scenario, seed: int, duration_s: float, sample_rates: bool = False
                   ) -> Exogenous:
    rng = np.random.default_rng(seed)
    system = sc.system
    drawn = sample_rates or system.true_rates is None
    generator = markov.complete(system.rates, rng) if drawn else system.true_rates
    path = markov.sample_path(generator, system.initial_mode, duration_s, rng)
    return Exogenous(seed=seed, generator=generator, rates_drawn=drawn, path=path)


@dataclass
class EpisodeResult:
    scenario: str
    seed: int
    duration_s: float  # requested horizon
    physics_dt_s: float
    control_dt_s: float
    exogenous: Exogenous
    recorder: Recorder
    wall_s: float
    stop_reason: str | None = None  # None: ran to the end
    stop_time_s: float | None = None
    stop_detail: str = ""
    controller_state: dict = field(default_factory=dict)

    @property
    def columns(self) -> dict[str, np.ndarray]:
        return self.recorder.view()


def make_plant(sc: Scenario):
    """The scenario's plant backend: the MuJoCo arm, or the scipy ODE reference."""
    if sc.backend == "mujoco":
        from arm_testbed.plant.mujoco_arm import ArmPhysics

        return ArmPhysics(sc)
    from arm_testbed.plant.ode import OdePlant

    return OdePlant(sc)


def run_episode(
    sc: Scenario,
    params,
    *,
    seed: int | None = None,
    duration_s: float | None = None,
    plant=None,
    exogenous: Exogenous | None = None,
    on_tick=None,
    should_stop=None,
) -> EpisodeResult:
    """Run one episode and return its per-tick record.

    ``params``: the built-in law's :class:`ControllerParams` (compiled path), or a Python
    controller — a :class:`~arm_testbed.control.plugin.PluginSpec` or any object satisfying
    :class:`~arm_testbed.control.protocol.Controller` (arm_testbed.sim.plugin_episode).

    ``on_tick(result, k)`` is called after every tick (telemetry flushing); ``should_stop()``
    returning True stops the episode at the next tick (signals).
    """
    seed = sc.seed if seed is None else seed
    duration = sc.duration_s if duration_s is None else duration_s
    if not isinstance(params, ControllerParams):  # a Python controller (plug-in): interim path
        from arm_testbed.sim.plugin_episode import as_plugin, run_plugin_episode

        return run_plugin_episode(sc, as_plugin(params, sc.physics_dt_s), seed=seed,
                                  duration_s=duration, plant=plant, exogenous=exogenous,
                                  on_tick=on_tick, should_stop=should_stop)
    dt = sc.physics_dt_s
    Tc = params.period_s
    spt = int(round(Tc / dt))
    if spt < 1 or abs(spt * dt - Tc) > 1e-9 * Tc:
        raise InputError(str(params.path), "controller.period_s",
                         f"control period {Tc} s is not an integer multiple of the physics "
                         f"step {dt} s")
    n_ticks = int(math.floor(duration / Tc + 1e-9))
    exo = exogenous or draw_exogenous(sc, seed, duration)
    system = sc.system
    plant = plant or make_plant(sc)
    plant.begin(exo.path, n_ticks * spt, spt)
    ctrl = CompositeController(params, system)
    shapes = column_shapes(system.n, system.r, params.rbf.size, system.modes[0].C1.shape[0])
    rec = Recorder(shapes, n_ticks)
    result = EpisodeResult(sc.name, seed, duration, dt, Tc, exo, rec, 0.0)
    for k_switch, t_switch in enumerate(exo.path.times[1:], start=1):
        rec.events.append({"t": float(t_switch), "kind": "mode_switch",
                           "from": int(exo.path.modes[k_switch - 1]) + 1,
                           "to": int(exo.path.modes[k_switch]) + 1})
    C1, C2 = system.stacked("C1"), system.stacked("C2")
    bound = sc.divergence_bound
    state = ctrl.initial_state(plant.x[None, :])
    mode_arr = np.zeros(1, dtype=np.int64)
    col = rec.columns  # rows are written in place: one store per signal per tick
    if n_ticks:  # compile (or load) the numba kernels before the clock starts; no side effects
        x_init, _, mode_init, _, _ = plant.observe()
        mode_arr[0] = mode_init
        ctrl.update(state, x_init[None, :], mode_arr)
    t0 = time.perf_counter()
    for k in range(n_ticks):
        t = k * Tc
        x, omega, mode, d0, f = plant.observe()
        sq = float(x @ x)
        if not (math.isfinite(sq) and math.isfinite(float(omega.sum()))):
            _stop(result, "nonfinite", t, "plant state is NaN or inf")
            break
        if sq > bound * bound:
            _stop(result, "diverged", t,
                  f"||x|| = {math.sqrt(sq):.3g} > divergence_bound = {bound:g}")
            break
        if should_stop is not None and should_stop():
            _stop(result, "interrupted", t, "stopped by signal")
            break
        mode_arr[0] = mode
        prev_v, prev_theta = state.v[0], state.theta[0]
        state, out = ctrl.update(state, x[None, :], mode_arr)
        u = float(out.u[0])
        if not (math.isfinite(u) and math.isfinite(float(out.nn[0]))):
            _stop(result, "nonfinite", t, "controller state is NaN or inf")
            break
        d1, d2, F = plant.exogenous_at(t, x)
        pos, quat = plant.pose_at_tick()
        applied = plant.advance(u)
        warning = plant.warning()
        omega_hat = out.omega_hat[0]
        col["t"][k] = t
        col["mode"][k] = mode + 1
        col["x"][k] = x
        col["omega"][k] = omega
        col["omega_hat"][k] = omega_hat
        col["d0"][k] = d0
        col["d0_hat"][k] = out.d0_hat[0]
        col["f"][k] = f
        col["nn"][k] = out.nn[0]
        col["u"][k] = u
        col["sat_u"][k] = applied
        col["d3"][k] = applied - u
        col["theta_norm"][k] = out.theta_norm[0]
        col["theta"][k] = prev_theta
        col["v"][k] = prev_v
        col["z"][k] = C1[mode] @ x + C2[mode] @ (omega - omega_hat)
        col["d1"][k] = d1
        col["d2"][k] = d2
        col["F"][k] = F
        col["payload_pos"][k] = pos
        col["link_quat"][k] = quat
        rec.rows = k + 1
        if warning is not None:
            _stop(result, "mujoco_warning", t + Tc, warning)
            break
        if on_tick is not None:
            on_tick(result, k)
    result.wall_s = time.perf_counter() - t0
    result.controller_state = state.as_dict()
    return result


def _stop(result: EpisodeResult, reason: str, t: float, detail: str) -> None:
    result.stop_reason = reason
    result.stop_time_s = float(t)
    result.stop_detail = detail
    result.recorder.events.append({"t": float(t), "kind": "stop", "reason": reason,
                                   "detail": detail})
