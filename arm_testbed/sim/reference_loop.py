"""The episode on a plant object in Python: the scipy ODE reference (Example 1's backend and the
arm's cross-check), which integrates each control period with ``solve_ivp`` and so has no
compiled tick. It records the same columns in the same blocks as the compiled kernel
(arm_testbed/sim/kernel.py runs the MuJoCo arm); ideal sensing (y = x, σ = r)."""

from __future__ import annotations

import math
import time

import numpy as np

from arm_testbed.control.law import CompositeController
from arm_testbed.control.params import ControllerParams
from arm_testbed.model.portable_linalg import matmul, row_squared_norms
from arm_testbed.model.scenario import Scenario
from arm_testbed.sim.blocks import (
    CONTROLLER_NONFINITE_DETAIL,
    DIVERGED,
    INTERRUPTED,
    NONFINITE,
    PLANT_NONFINITE_DETAIL,
    SIGNAL_DETAIL,
    BlockSink,
    EpisodeResult,
    diverged_detail,
    record_stop,
    switch_events,
)
from arm_testbed.telemetry.recorder import Recorder, column_shapes


def run_reference_loop(sc: Scenario, params: ControllerParams, plant, exo, seed: int,
                       duration: float, n_ticks: int, spt: int, B: int, *, on_block,
                       should_stop, keep_columns: bool, settled_from_s: float | None = None):
    system = sc.system
    Tc = params.period_s
    plant.begin(exo.path, n_ticks * spt, spt)
    ctrl = CompositeController(params, system if sc.design is None else sc.design)
    C1, C2 = system.stacked("C1"), system.stacked("C2")
    rec = Recorder(column_shapes(system.n, system.r, params.rbf.size, C1.shape[1], system.m),
                   B)
    result = EpisodeResult(sc.name, seed, duration, sc.physics_dt_s, Tc, exo, rec, 0.0,
                           randomized=sc.randomized)
    switch_events(rec, exo.path)
    sink = BlockSink(result, system.torque_limit, keep_columns, on_block,
                     *(() if settled_from_s is None else (settled_from_s,)))
    bound = sc.divergence_bound
    state = ctrl.initial_state(plant.x[None, :])
    mode_arr = np.zeros(1, dtype=np.int64)
    buf, offsets = rec.buffer, rec.offsets
    t0 = time.perf_counter()
    stopped = False
    rng = exo.rng()  # the stochastic signals' draws (model/stochastic.py), block by block
    for k0 in range(0, n_ticks, B):
        if should_stop is not None and should_stop():
            record_stop(result, INTERRUPTED, k0 * Tc, SIGNAL_DETAIL)
            break
        rec.block_start = k0
        plant.prepare_block(rng, k0, min(k0 + B, n_ticks))
        j = 0
        for k in range(k0, min(k0 + B, n_ticks)):
            j = k - k0
            t = k * Tc
            x, omega, mode, d0, f = plant.observe()
            sq = float(row_squared_norms(x[None, :])[0])
            if not (math.isfinite(sq) and math.isfinite(float(omega.sum()))):
                record_stop(result, NONFINITE, t, PLANT_NONFINITE_DETAIL)
                stopped = True
                break
            if sq > bound * bound:
                record_stop(result, DIVERGED, t, diverged_detail(math.sqrt(sq), bound))
                stopped = True
                break
            mode_arr[0] = mode
            prev_v, prev_theta = state.v[0], state.theta[0]
            state, out = ctrl.update(state, x[None, :], mode_arr)
            u = float(out.u[0])
            if not (math.isfinite(u) and math.isfinite(float(out.nn[0]))):
                record_stop(result, NONFINITE, t, CONTROLLER_NONFINITE_DETAIL)
                stopped = True
                break
            d1, d2, F = plant.exogenous_at(t, x)
            d_load = plant.load_at(t)
            pos, quat = plant.pose_at_tick()
            applied = plant.advance(u)
            omega_hat = out.omega_hat[0]
            for name, value in (("t", t), ("mode", mode + 1), ("x", x), ("omega", omega),
                                ("omega_hat", omega_hat), ("d0", d0), ("d0_hat", out.d0_hat[0]),
                                ("f", f), ("nn", out.nn[0]), ("u", u), ("sat_u", applied),
                                ("d3", applied - u), ("theta_norm", out.theta_norm[0]),
                                ("theta", prev_theta), ("v", prev_v),
                                ("z", matmul(C1[mode], x) + matmul(C2[mode], omega - omega_hat)),
                                ("d1", d1), ("d2", d2), ("F", F), ("payload_pos", pos),
                                ("link_quat", quat), ("y", x), ("sigma", mode + 1),
                                ("u_applied_cmd", u), ("d_load", d_load)):
                o, w = offsets[name]
                buf[j, o:o + w] = np.ravel(value)
            j += 1
        rec.block_rows = j
        rec.rows = k0 + j
        sink.block(k0)
        if stopped:
            break
    result.wall_s = time.perf_counter() - t0
    result.controller_state = state.as_dict()
    sink.finish()
    return result
