"""The batched Monte Carlo path (episodes in lockstep through mujoco.rollout) runs the same
control law and plant inputs as a single run: with one episode it gives the same numbers, bit
for bit, and an episode gives the same bits whatever batch it is part of."""

from __future__ import annotations

import numpy as np
import pytest

from arm_testbed.commands import runner
from arm_testbed.sim.batch_episodes import run_batch
from arm_testbed.sim.episode import draw_exogenous, run_episode
from arm_testbed.sim.montecarlo import episode_seeds, sweep

FIELDS = ("x", "u", "omega", "omega_hat")


@pytest.fixture(scope="module")
def setup():
    sc, params = runner.load_setup("example2", None)
    seeds = episode_seeds(1, 5)
    return sc, params, seeds, [draw_exogenous(sc, s, 3.0) for s in seeds]


def test_one_episode_batch_equals_single_run(setup):
    sc, params, seeds, exos = setup
    b = run_batch(sc, params, exos[:1], 3.0, 300, 10, nthread=2, trace=True)
    c = run_episode(sc, params, seed=seeds[0], duration_s=3.0, keep_columns=True).columns
    for name in FIELDS:
        np.testing.assert_array_equal(b.trace[name][0], c[name], err_msg=name)
    np.testing.assert_array_equal(b.trace["mode"][0] + 1, c["mode"])


def test_episode_bits_do_not_depend_on_the_batch(setup):
    sc, params, seeds, exos = setup
    b = run_batch(sc, params, exos, 3.0, 300, 10, nthread=2, trace=True)
    b1 = run_batch(sc, params, exos[3:4], 3.0, 300, 10, nthread=1, trace=True)
    for name in FIELDS:
        np.testing.assert_array_equal(b.trace[name][3], b1.trace[name][0], err_msg=name)
    for e in (1, 4):
        c = run_episode(sc, params, seed=seeds[e], duration_s=3.0, keep_columns=True).columns
        np.testing.assert_array_equal(b.trace["x"][e], c["x"])


def test_batched_sweep_matches_episode_by_episode_sweep():
    kw = dict(episodes=6, seed=2, duration_s=2.0, l2_episodes=6)
    a = sweep("example2", None, {}, engine="batched", **kw)
    b = sweep("example2", None, {}, engine="episodes", workers=1, **kw)
    sa, sb = a.summary(), b.summary()
    assert sa["engine"] == "batched" and sb["engine"] == "episodes"
    for key in ("ms_bound", "x_final_p95", "saturation_fraction_mean", "l2_gain_p95"):
        assert sa[key] == pytest.approx(sb[key], rel=1e-12, abs=1e-15), key
    np.testing.assert_allclose(a.ms_mean, b.ms_mean, rtol=1e-12)
    assert sa["arm_steps"] == 2 * 6 * 4000  # nominal + zero-state episodes, 2 s at 2 kHz


def test_batched_sweep_is_reproducible_and_thread_independent():
    kw = dict(episodes=5, seed=4, duration_s=1.0)
    a = sweep("example2", None, {}, workers=1, **kw)
    b = sweep("example2", None, {}, workers=2, **kw)
    assert a.summary() == b.summary()
    np.testing.assert_array_equal(a.ms_mean, b.ms_mean)
