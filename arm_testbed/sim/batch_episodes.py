"""Many Example-2 episodes in lockstep: the batched controller (arrays shaped (E, ·), the same
:class:`~arm_testbed.control.law.CompositeController` as a single run), the same per-tick plant
inputs (:class:`~arm_testbed.plant.matched.MatchedInputs`) and the arms stepped by
``mujoco.rollout``. Statistics are streamed; no per-episode traces are kept (``trace`` keeps
them, for tests with a few episodes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from arm_testbed.control.law import CompositeController
from arm_testbed.control.params import ControllerParams
from arm_testbed.model.scenario import Scenario
from arm_testbed.plant.batch import BatchArm
from arm_testbed.plant.matched import MatchedInputs
from arm_testbed.sim.batch_kernel import DIVERGED, MUJOCO, NONFINITE, accumulate, screen
from arm_testbed.sim.episode import Exogenous
from arm_testbed.sim.metrics import FINAL_WINDOW_S


@dataclass
class BatchStats:
    """Streamed statistics of E episodes (grid sums over the episodes alive at each point)."""

    sum_x2: np.ndarray
    sum_x4: np.ndarray
    count: np.ndarray
    x_final: np.ndarray  # (E,) mean ‖x‖ over the last 5 s; NaN for failed episodes
    saturation: np.ndarray  # (E,) fraction of ticks with |u| > ρ
    l2_num: np.ndarray  # (E,) Σ ‖z‖² over ticks
    l2_den: np.ndarray  # (E,) Σ (d1² + d2² + d3²)
    failed: np.ndarray  # (E,) bool
    stop_reason: list[str | None]
    stop_time: np.ndarray  # (E,) s, NaN when the episode ran to the end
    ticks_run: int = 0
    interrupted: bool = False
    arm_steps: int = 0
    trace: dict[str, np.ndarray] = field(default_factory=dict)


def _mode_schedule(exos: list[Exogenous], t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per episode: the tick at which each path segment starts (first tick at or after the
    switch, as MatchedInputs.tick_modes) and its mode, padded with a never-reached tick."""
    width = max(len(e.path.times) for e in exos) + 1
    start = np.full((len(exos), width), np.iinfo(np.int64).max, dtype=np.int64)
    modes = np.zeros((len(exos), width), dtype=np.int64)
    for i, e in enumerate(exos):
        n = len(e.path.times)
        start[i, :n] = np.searchsorted(t, e.path.times, side="left")
        modes[i, :n] = e.path.modes
        modes[i, n:] = e.path.modes[-1]
    start[:, 0] = 0
    return start, modes


def run_batch(sc: Scenario, params: ControllerParams, exos: list[Exogenous], duration_s: float,
              n_grid: int, grid_ticks: int, *, nthread: int, should_stop=None,
              trace: bool = False, zero_start: np.ndarray | None = None) -> BatchStats:
    """Run ``exos`` in lockstep. ``zero_start`` (E,) bool marks episodes that start from
    x = 0, ω = 0 (the L2-gain runs) instead of the scenario's initial state; they ride in the
    same batch but stay out of the E‖x‖² grid sums."""
    system = sc.system
    E = len(exos)
    Tc = params.period_s
    spt = int(round(Tc / sc.physics_dt_s))
    n_ticks = int(math.floor(duration_s / Tc + 1e-9))
    rho, bound = system.torque_limit, sc.divergence_bound
    inputs = MatchedInputs(sc, Tc, n_ticks)
    seg_start, seg_mode = _mode_schedule(exos, inputs.t)
    ptr = np.zeros(E, dtype=np.int64)
    zero = np.zeros(E, dtype=bool) if zero_start is None else np.asarray(zero_start, dtype=bool)
    x0 = np.where(zero[:, None], 0.0, np.asarray(system.x0, dtype=float))
    arm = BatchArm(sc, E, spt, nthread, x0=x0)
    ctrl = CompositeController(params, system)
    C1, C2 = system.stacked("C1"), system.stacked("C2")
    x = arm.x
    state = ctrl.initial_state(x)
    omega = np.where(zero[:, None], 0.0, np.asarray(system.omega0, dtype=float))
    nominal = ~zero
    st = BatchStats(np.zeros(n_grid), np.zeros(n_grid), np.zeros(n_grid, dtype=np.int64),
                    np.full(E, np.nan), np.zeros(E), np.zeros(E), np.zeros(E),
                    np.zeros(E, dtype=bool), [None] * E, np.full(E, np.nan))
    alive = np.ones(E, dtype=bool)
    alive_ticks = np.zeros(E)
    sat_count = np.zeros(E)
    final_sum = np.zeros(E)
    final_n = 0
    t_last = (n_ticks - 1) * Tc
    final_from = t_last - FINAL_WINDOW_S + 1e-12
    if trace:
        for name in ("x", "u", "omega", "omega_hat", "mode"):
            st.trace[name] = []
    reasons = {NONFINITE: "nonfinite", DIVERGED: "diverged", MUJOCO: "mujoco_warning"}
    mode = np.zeros(E, dtype=np.int64)
    x2 = np.empty(E)
    code = np.zeros(E, dtype=np.int64)
    C1, C2 = np.ascontiguousarray(C1), np.ascontiguousarray(C2)

    def record_stops(t: float) -> None:
        for e in np.flatnonzero(code):  # rare: only at the tick an episode stops
            st.stop_reason[e], st.stop_time[e] = reasons[int(code[e])], t

    try:
        for k in range(n_ticks):
            t = k * Tc
            x = arm.x
            screen(k, x, arm.state[:, 0], k * spt * arm.dt, alive, bound, seg_start, seg_mode,
                   ptr, mode, x2, code)
            record_stops(t)
            if should_stop is not None and should_stop():
                st.interrupted = True
                break
            if not alive.any():
                break
            arm.park(~alive)  # finished episodes are parked at their initial state
            state, out = ctrl.update(state, x, mode)
            u = out.u
            g = k // grid_ticks if k % grid_ticks == 0 and k // grid_ticks < n_grid else -1
            accumulate(g, t >= final_from, x, x2, alive, nominal, u, omega, out.omega_hat, mode,
                       C1, C2, rho, inputs.d2[k], st.sum_x2, st.sum_x4, st.count, alive_ticks,
                       sat_count, final_sum, st.l2_num, st.l2_den, code)
            record_stops(t)
            if t >= final_from:
                final_n += 1
            if trace:
                for name, v in (("x", x), ("u", u), ("omega", omega),
                                ("omega_hat", out.omega_hat), ("mode", mode)):
                    st.trace[name].append(v.copy())
            tau, _, _, omega_next = inputs.tick(omega, x, mode, k)
            arm.advance(u, np.where(alive, tau, 0.0), mode)
            omega = omega_next
            st.ticks_run = k + 1
            st.arm_steps += E * spt
    finally:
        arm.close()
    st.failed = ~alive & np.array([r is not None for r in st.stop_reason])
    st.saturation = sat_count / np.maximum(alive_ticks, 1)
    if final_n:
        st.x_final = np.where(st.failed, np.nan, final_sum / final_n)
    if trace:
        st.trace = {k: np.stack(v, axis=1) for k, v in st.trace.items()}
    return st
