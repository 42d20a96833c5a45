"""One closed-loop episode: the mode path, the plant (MuJoCo or ODE), the fixed-rate controller,
recorded one block of ticks at a time.

On the MuJoCo arm the ticks run in the compiled kernel (arm_testbed/sim/kernel.py), one call per
block (``block_s`` of simulated time, 1 s by default); between blocks Python hands the block to
``on_block`` (telemetry), the metrics stream and the figure's envelope, and looks at
``should_stop`` (signals). A run therefore holds O(one block) of columns whatever its horizon;
``keep_columns=True`` also keeps every row (short runs: tests, ablation, replay --verify).

A Python controller (``controller=``, any object satisfying
:class:`arm_testbed.control.protocol.Controller`) runs between the same compiled stages
(``tick_sense``, then its ``step``, then ``tick_act``) from a Python loop.

Every random draw comes from one ``numpy.random.Generator`` seeded with the episode's seed, in a
fixed order: (1) the completion of the unknown rates, when the scenario gives none, (2) the
mode path, (3) the believed-mode schedule (``mode_observation``), (4) per block, the
measurement noise and the stochastic signals, one standard-normal row per tick (the column
order is arm_testbed/model/stochastic.py's; nothing is drawn for deterministic ones). The same
seed therefore gives bit-identical logs. A randomised plant (``[randomize]``) is drawn before
all of these from a Generator of its own (arm_testbed/model/randomize.py).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from arm_testbed.control.feedforward import feedforward_model
from arm_testbed.control.law import CompositeController
from arm_testbed.control.params import ControllerParams
from arm_testbed.errors import InputError
from arm_testbed.model import markov, randomize
from arm_testbed.model.mode_observation import believed_schedule
from arm_testbed.model.scenario import Scenario
from arm_testbed.plant import sensing
from arm_testbed.sim import kernel
from arm_testbed.sim.blocks import (
    CONTROLLER_NONFINITE_DETAIL,
    DIVERGED,
    INTERRUPTED,
    LIMIT_VIOLATION,
    MUJOCO_WARNING,
    NONFINITE,
    PLANT_NONFINITE_DETAIL,
    SIGNAL_DETAIL,
    BlockOutcome,
    BlockSink,
    EpisodeResult,
    diverged_detail,
    record_stop,
    switch_events,
)
from arm_testbed.sim.metrics import SETTLED_FROM_S
from arm_testbed.sim.tick_loop import python_block, reset_disturbance
from arm_testbed.telemetry.recorder import Recorder, column_shapes

#: Ticks per block when the caller does not say (1 s of simulated time at T_c = 1 ms).
BLOCK_S = 1.0
NEVER = np.iinfo(np.int64).max


@dataclass(frozen=True)
class Exogenous:
    """Everything random about an episode that is drawn before it starts."""

    seed: int
    generator: np.ndarray  # full transition-rate matrix used (1/s)
    rates_drawn: bool  # True when the unknown rates were drawn from the seed
    path: markov.ModePath
    rng_state: dict | None = None  # the episode Generator's state after the draws above

    def rng(self) -> np.random.Generator:
        """The episode's Generator, positioned after the mode path (a fresh object per call, so
        an Exogenous can be reused: the nominal and zero-state runs of a sweep)."""
        g = np.random.default_rng(self.seed)
        if self.rng_state is not None:
            g.bit_generator.state = self.rng_state
        return g


def draw_exogenous(sc: Scenario, seed: int, duration_s: float, sample_rates: bool = False,
                   between_chunks: Callable[[int], None] | None = None) -> Exogenous:
    """The episode's exogenous draws: the generator (the scenario's true rates, or a completion
    of the unknown rates when ``sample_rates`` or none are given) and the mode path over
    ``duration_s`` (s), from one Generator seeded with ``seed``; a randomised scenario's from
    its true plant of ``seed`` (its drawn transition rates, :mod:`arm_testbed.model.randomize`).

    ``between_chunks(chunks_done)`` is the caller's stop check between the compiled chunks a
    long path is sampled in (it raises to stop; None: never stops)."""
    sc = randomize.episode_plant(sc, seed)
    rng = np.random.default_rng(seed)
    system = sc.system
    drawn = sample_rates or system.true_rates is None
    generator = markov.complete(system.rates, rng) if drawn else system.true_rates
    path = markov.sample_path(generator, system.initial_mode, duration_s, rng,
                              between_chunks=between_chunks)
    return Exogenous(seed=seed, generator=generator, rates_drawn=drawn, path=path,
                     rng_state=rng.bit_generator.state)


def tick_schedule(path: markov.ModePath, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Per path segment, the control tick at which it takes effect (the first t_k = k T_c at or
    after the switch) and its 0-based mode."""
    times = np.asarray(path.times, dtype=float)
    k = np.ceil(times / period_s).astype(np.int64)
    for i in range(len(k)):  # exact on the float grid t_k = float(k) * T_c
        while k[i] > 0 and (k[i] - 1) * period_s >= times[i]:
            k[i] -= 1
        while k[i] * period_s < times[i]:
            k[i] += 1
    k[0] = 0
    return k, np.asarray(path.modes, dtype=np.int64).copy()


def _with_sentinel(start: np.ndarray, mode: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return (np.concatenate([np.asarray(start, dtype=np.int64), [NEVER]]),
            np.concatenate([np.asarray(mode, dtype=np.int64), [mode[-1]]]))


def make_plant(sc: Scenario):
    """The scenario's plant backend: the MuJoCo arm, or the scipy ODE reference."""
    if sc.backend == "mujoco":
        from arm_testbed.plant.mujoco_arm import ArmPhysics

        return ArmPhysics(sc)
    from arm_testbed.plant.ode import OdePlant

    return OdePlant(sc)


def control_ticks(sc: Scenario, params: ControllerParams, duration_s: float) -> tuple[int, int]:
    """(steps per tick, ticks) of a horizon; InputError when T_c is not a multiple of the step."""
    dt, Tc = sc.physics_dt_s, params.period_s
    spt = int(round(Tc / dt))
    if spt < 1 or abs(spt * dt - Tc) > 1e-9 * Tc:
        raise InputError(str(params.path), "controller.period_s",
                         f"control period {Tc} s is not an integer multiple of the physics "
                         f"step {dt} s")
    return spt, int(math.floor(duration_s / Tc + 1e-9))


def _int_params(sc: Scenario, law: CompositeController, physics, dptr: int, spt: int,
                fcode: int, builtin: bool) -> np.ndarray:
    """The kernel's int64 parameters (layout ``kernel.I_*``)."""
    ip = np.zeros(kernel.N_IP, dtype=np.int64)
    arm = physics.arm
    ip[kernel.I_DATA] = dptr
    ip[kernel.I_ADR_Q], ip[kernel.I_ADR_QD] = physics.sensor_adr
    ip[kernel.I_PAYLOAD], ip[kernel.I_LINK] = arm.payload_id, arm.link_id
    ip[kernel.I_SPT] = spt
    ip[kernel.I_FCODE] = fcode
    ip[kernel.I_DELAY] = sc.actuation.computation_delay_ticks
    ip[kernel.I_USE_OBS] = law.use_obs
    ip[kernel.I_USE_NN] = law.use_nn
    ip[kernel.I_NORMALIZE] = law.rbf.normalize
    ip[kernel.I_DIAG_Q] = law.diag_q
    ip[kernel.I_APPLIED] = law.applied_input
    ip[kernel.I_BUILTIN] = builtin
    ip[kernel.I_TRACK] = sc.reference.posed
    ip[kernel.I_LIMIT_STOP] = sc.limits.stop_on_violation
    return ip


def _float_params(sc: Scenario, law: CompositeController, Tc: float) -> np.ndarray:
    """The kernel's float64 parameters (layout ``kernel.F_*``): T_c (s), the divergence bound,
    ρ (N·m), the RBF width term, the projection bound, the joint range (rad) and the velocity
    limit (rad/s; inf where not posed)."""
    fp = np.zeros(kernel.N_FP)
    fp[kernel.F_TC] = Tc
    fp[kernel.F_BOUND] = sc.divergence_bound
    fp[kernel.F_RHO] = law.rho
    fp[kernel.F_NEG_INV_2S2] = law._neg_inv_2s2
    fp[kernel.F_PROJ] = law.proj if law.proj is not None else 0.0
    lo, hi = sc.limits.joint_range_rad or (-math.inf, math.inf)
    fp[kernel.F_QLO], fp[kernel.F_QHI] = lo, hi
    fp[kernel.F_VMAX] = sc.limits.max_velocity_rad_s or math.inf
    return fp


class KernelEpisode:
    """The compiled kernel's argument bundles for one episode on one MjData (see
    arm_testbed/sim/kernel.py), and the block loop around them."""

    def __init__(self, sc: Scenario, params: ControllerParams, physics, exo: Exogenous,
                 n_ticks: int, block_ticks: int, *, data=None, x0=None, omega0=None,
                 builtin: bool = True, law: CompositeController | None = None,
                 inputs=None) -> None:
        from arm_testbed.plant.matched import EpisodeSignals, MatchedInputs
        from arm_testbed.plant.mj_ctypes import silence_warnings

        system = sc.system
        Tc = params.period_s
        self.sc, self.params, self.physics, self.n_ticks = sc, params, physics, n_ticks
        self.B = block_ticks
        self.Tc = Tc
        self.spt = int(round(Tc / sc.physics_dt_s))
        self.data = physics.data if data is None else data
        self.inputs = inputs or MatchedInputs(sc, Tc)
        self.signals = EpisodeSignals(sc, self.inputs)
        # the law keeps its design model; the plant may be a drawn one (model/randomize.py)
        law = law or CompositeController(params, system if sc.design is None else sc.design)
        self.law_obj = law
        self.rng = exo.rng()
        seg_start, seg_mode = tick_schedule(exo.path, Tc)
        sig_start, sig_mode = believed_schedule(sc.mode_observation, seg_start, seg_mode, Tc,
                                                self.rng, n_ticks=n_ticks)
        self.seg = _with_sentinel(seg_start, seg_mode)
        self.sig = _with_sentinel(sig_start, sig_mode)
        self.ptr = np.zeros(2, dtype=np.int64)
        self.sched = (*self.seg, *self.sig, self.ptr)
        self.x0 = np.asarray(system.x0 if x0 is None else x0, dtype=float)
        w0 = np.asarray(system.omega0 if omega0 is None else omega0, dtype=float)
        silence_warnings()
        physics.reset(self.x0, int(seg_mode[0]), self.data)
        dptr, mptr = physics.addresses(self.data)
        self.mptr = mptr
        self.reference = sc.reference
        self.ip = _int_params(sc, law, physics, dptr, self.spt, self.inputs.fcode, builtin)
        self.fp = _float_params(sc, law, Tc)
        self.views = physics.views(self.data)
        self.sense = (sc.sensing.params(Tc), np.zeros(sc.sensing.state_size()),
                      np.zeros(sc.actuation.state_size()))
        self.needs_noise = sc.sensing.needs_noise
        self.law = (law.K, law.L, law.V, law.phi_v, law.hx, law.hu, law.pb,
                    np.ascontiguousarray(law.rbf.centres, dtype=np.float64), law.phi_th,
                    law.gam_th, np.zeros(law.rbf.size),  # ξ scratch of the tick
                    *feedforward_model(system if sc.design is None else sc.design),
                    np.zeros((1 if sc.reference.posed else 0, system.n)), np.zeros(1))
        inp = self.inputs
        C1 = np.ascontiguousarray(system.stacked("C1"), dtype=np.float64)
        C2 = np.ascontiguousarray(system.stacked("C2"), dtype=np.float64)
        self.plant = (inp.V, inp.h, inp.phi, inp.gam, C1, C2, inp.fpar)
        n, r, N = system.n, system.r, law.rbf.size
        init = law.initial_state(self.x0[None, :])  # v_0 = L x_0, θ̂_0 = 0
        v0 = init.v if builtin else np.zeros((1, r))
        y = np.zeros((1, n))
        one = [np.zeros(1) for _ in range(kernel.S_UCMD - kernel.S_U + 1)]
        self.st = (np.zeros((1, n)), y, w0[None, :].copy(), np.zeros((1, r)),
                   np.ascontiguousarray(v0, dtype=np.float64), np.zeros((1, N)),
                   np.ascontiguousarray(v0, dtype=np.float64).copy(), np.zeros((1, N)),
                   np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64), np.zeros((1, r)),
                   y.reshape(n), *one)  # S_Y1 is a view of S_Y: measure writes, the law reads
        assert len(self.st) == kernel.N_ST
        self.noise = np.zeros((block_ticks, sensing.NOISE_PER_TICK))
        self.ref_rows = np.zeros((block_ticks, 3))  # (r, ṙ, r̈) per tick; zeros: regulation
        self.shapes = column_shapes(n, r, N, C1.shape[1], sc.system.m)
        self.rec = Recorder(self.shapes, block_ticks)
        self.cols = (self.rec.buffer, self.rec.offset_array())
        self.blk = None
        self.takes_ref = False  # a Python controller's step(t, x, mode, ref) (run_episode)

    # -- per block -------------------------------------------------------------------------------
    def prepare_block(self, k0: int, k1: int) -> None:
        """This block's exogenous samples: F, d2, the noise, the load torque."""
        F, d2, load = self.signals.block(self.rng, k0, k1, self.noise)
        if self.reference.posed:
            self.ref_rows[: k1 - k0] = self.reference.samples(k0, k1, self.Tc)
        self.blk = (F, d2, self.noise, load, self.ref_rows)
        self.rec.block_start = k0

    def run_block(self, k0: int, k1: int) -> tuple[int, int]:
        """The built-in law over ticks k0 .. k1 − 1: (rows, stop code)."""
        rows, code = kernel.run_block(k0, k1, self.ip, self.fp, self.mptr, self.views,
                                      self.sched, self.sense, self.law, self.plant, self.st,
                                      self.blk, self.cols)
        return int(rows), int(code)

    def sense_tick(self, k: int, j: int) -> int:
        return int(kernel.tick_sense(k, j, self.ip, self.fp, self.mptr, self.views, self.sched,
                                     self.sense, self.st, self.blk, self.cols))

    def act_tick(self, k: int, j: int, u: float) -> int:
        self.st[kernel.S_U][0] = u
        return int(kernel.tick_act(k, j, self.ip, self.fp, self.mptr, self.views, self.sched,
                                   self.sense, self.plant, self.st, self.blk, self.cols))

    @property
    def y(self) -> np.ndarray:
        return self.st[kernel.S_Y1]

    @property
    def sigma(self) -> int:
        return int(self.st[kernel.S_SIGMA][0])

    def warmup(self) -> None:
        """Compile (or load) the kernel before a clock starts: a call over zero ticks."""
        self.prepare_block(0, 0)
        self.run_block(0, 0)

    def stop_detail(self, code: int, t: float) -> tuple[str, float, str]:
        """(reason, time, detail) of a stop code at tick time t."""
        if code == kernel.NONFINITE:
            return NONFINITE, t, PLANT_NONFINITE_DETAIL
        if code == kernel.DIVERGED:
            d = self.data
            nrm = math.sqrt(float(d.qpos[0]) ** 2 + float(d.qvel[0]) ** 2)
            return DIVERGED, t, diverged_detail(nrm, self.sc.divergence_bound)
        if code == kernel.CONTROLLER_NONFINITE:
            return NONFINITE, t, CONTROLLER_NONFINITE_DETAIL
        if code == kernel.LIMIT:
            d = self.data
            return LIMIT_VIOLATION, t, (f"joint outside its limits: x1 = {float(d.qpos[0]):.4g} "
                                        f"rad, x2 = {float(d.qvel[0]):.4g} rad/s")
        from arm_testbed.plant.mj_ctypes import warning_text

        return MUJOCO_WARNING, t + self.Tc, warning_text(self.data) or "MuJoCo warning"

    def outcome(self, k0: int, rows: int, code: int) -> BlockOutcome:
        """The block from tick k0 that recorded ``rows`` rows and ended with kernel ``code``
        (a MuJoCo warning stops after the tick it was raised in: its time is that tick's end)."""
        if code == kernel.OK:
            return BlockOutcome(rows)
        return BlockOutcome(rows, self.stop_detail(
            code, (k0 + (rows if code != kernel.MUJOCO else rows - 1)) * self.Tc))

    def controller_state(self) -> dict:
        st = self.st
        return {"k": 0, "v": st[4].copy(), "theta": st[5].copy(),
                "u": st[kernel.S_U].copy()}


def run_episode(
    sc: Scenario,
    params: ControllerParams,
    *,
    seed: int | None = None,
    duration_s: float | None = None,
    plant=None,
    exogenous: Exogenous | None = None,
    on_block=None,
    on_start=None,
    should_stop=None,
    controller=None,
    keep_columns: bool = False,
    block_s: float = BLOCK_S,
    settled_from_s: float = SETTLED_FROM_S,
    disturbance=None,
) -> EpisodeResult:
    """Run one episode; returns its result with streamed ``metrics`` and the figure's envelope.

    ``on_block(result, cols)`` gets each block's rows (a dict of column views into the reused
    block buffer: copy to keep) with ``result.recorder.block_start`` its first tick;
    ``on_start(result)`` is called once before the clock starts (opening log files is setup,
    not the episode's time). ``should_stop()`` returning True stops the episode at the next
    block (signals).
    ``controller``: a Python controller object (``period_s``, ``reset``, ``step``, optional
    ``signals``) instead of the built-in law ``params`` describes (``params`` still gives the
    period and the episode's settings). ``params`` may itself be a plug-in — a
    :class:`~arm_testbed.control.plugin.PluginSpec` (a fresh instance per episode) or a protocol
    object — with the scenario's controller file as the episode's settings.
    ``keep_columns=True`` keeps every row in ``result.columns`` (memory grows with the
    horizon: short runs only).
    ``settled_from_s``: start of the settled window of the ``*_settled`` metrics (s).
    ``disturbance``: a disturbance plug-in (plant/disturbance_plugin.py: a DisturbanceSpec or
    an object with ``reset``/``torque``), ticked by sim/tick_loop.py.
    """
    seed = sc.seed if seed is None else seed
    duration = sc.duration_s if duration_s is None else duration_s
    sc = randomize.episode_plant(sc, seed)  # the true plant of a randomised scenario
    params, controller = _law(sc, params, controller)
    spt, n_ticks = control_ticks(sc, params, duration)
    Tc = params.period_s
    exo = exogenous or draw_exogenous(sc, seed, duration)
    plant = plant or make_plant(sc)
    B = max(1, int(round(block_s / Tc)))
    from arm_testbed.plant.mujoco_arm import ArmPhysics

    if not isinstance(plant, ArmPhysics):
        if controller is not None or disturbance is not None:
            raise InputError(str(sc.path), "backend", "a Python controller or disturbance "
                             "needs the MuJoCo arm")
        from arm_testbed.sim.reference_loop import run_reference_loop

        return run_reference_loop(sc, params, plant, exo, seed, duration, n_ticks, spt, B,
                                  on_block=on_block, should_stop=should_stop,
                                  keep_columns=keep_columns, settled_from_s=settled_from_s)
    ep = KernelEpisode(sc, params, plant, exo, n_ticks, B, builtin=controller is None)
    rec = ep.rec
    result = EpisodeResult(sc.name, seed, duration, sc.physics_dt_s, Tc, exo, rec, 0.0,
                           randomized=sc.randomized)
    switch_events(rec, exo.path)
    sink = BlockSink(result, sc.system.torque_limit, keep_columns, on_block, settled_from_s,
                     task_stream(sc, Tc))
    dist = _disturbance_instance(disturbance, result)
    if on_start is not None:
        on_start(result)
    if n_ticks:
        ep.warmup()
        if controller is not None:
            _start_controller(ep, controller, sc.limits)
    t0 = time.perf_counter()
    _step_blocks(ep, result, sink, controller, dist, n_ticks, should_stop)
    result.wall_s = time.perf_counter() - t0
    result.controller_state = ep.controller_state() if controller is None else {}
    result.signal_names = tuple(sink.signal_names)
    sink.finish()
    return result


def _start_controller(ep: KernelEpisode, controller, limits) -> None:
    """A Python controller's start: whether its ``step`` takes the reference (decided once),
    the scenario's limits given to it, and its ``reset`` at the measured x_0 and believed mode."""
    from arm_testbed.control.protocol import give_limits, step_takes_reference

    ep.takes_ref = step_takes_reference(controller)
    give_limits(controller, limits)
    controller.reset(ep.x0.copy(), int(ep.sig[1][0]))


def task_stream(sc: Scenario, period_s: float):
    """The tracking and limit metrics of a scenario that poses a reference or limits, else
    None (sim/task_metrics.py)."""
    if not (sc.reference.posed or sc.limits.posed):
        return None
    from arm_testbed.sim.task_metrics import TaskStream

    return TaskStream(sc.reference, sc.limits, period_s)


def _disturbance_instance(disturbance, result: EpisodeResult):
    """A fresh instance of the disturbance plug-in (plant/disturbance_plugin.py: a
    DisturbanceSpec or an object with ``reset``/``torque``) with its record on the result; None
    without one."""
    if disturbance is None:
        return None
    from arm_testbed.plant.disturbance_plugin import DisturbanceSpec, from_instance

    spec = disturbance if isinstance(disturbance, DisturbanceSpec) else from_instance(disturbance)
    result.disturbance = spec.record()
    return spec.make()


def _step_blocks(ep: KernelEpisode, result: EpisodeResult, sink: BlockSink, controller, dist,
                 n_ticks: int, should_stop) -> None:
    """The episode's ticks, a block at a time: one kernel call per block for the compiled law
    alone, else the Python tick loop over the same compiled stages (sim/tick_loop.py)."""
    rec, Tc, B = ep.rec, ep.Tc, ep.B
    k = 0
    if dist is not None:
        failed = reset_disturbance(dist, result.seed, ep.x0, int(ep.seg[1][0]))
        if failed is not None:
            record_stop(result, failed[0], 0.0, failed[1])
            k = n_ticks
    while k < n_ticks:
        if should_stop is not None and should_stop():
            record_stop(result, INTERRUPTED, k * Tc, SIGNAL_DETAIL)
            break
        k1 = min(k + B, n_ticks)
        ep.prepare_block(k, k1)
        if controller is None and dist is None:  # the compiled law: one kernel call per block
            out = ep.outcome(k, *ep.run_block(k, k1))
        else:  # a Python controller and/or disturbance between the same compiled stages
            out = python_block(ep, controller, dist, k, k1, sink, should_stop)
        rec.block_rows = out.rows
        rec.rows = k + out.rows
        sink.block(k)
        if out.stop is not None:
            record_stop(result, *out.stop)
            break
        k = k1


def _law(sc: Scenario, params, controller) -> tuple[ControllerParams, object | None]:
    """The episode's settings and its Python controller (None: the built-in law): a plug-in
    ``params`` (a PluginSpec or a protocol object) becomes a fresh instance with the scenario's
    controller file as settings, its ``period_s`` the control period."""
    if not isinstance(params, ControllerParams):
        from arm_testbed.control.plugin import episode_arguments

        params, controller = episode_arguments(sc, params)
    if controller is not None:
        params = _with_period(params, controller)
    return params, controller


def _with_period(params: ControllerParams, controller) -> ControllerParams:
    import dataclasses

    period = getattr(controller, "period_s", None)
    if not isinstance(period, int | float) or not math.isfinite(period) or period <= 0:
        raise InputError(type(controller).__name__, "period_s",
                         f"must be a positive number of seconds, got {period!r}")
    return dataclasses.replace(params, period_s=float(period))
