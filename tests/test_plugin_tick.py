"""The plug-in tick loop (sim/tick_loop.py over sim/callback_kernel.py): what a plug-in's
``step`` is given each tick, where a poll of the stop flag falls, and that a signal or any
BaseException raised inside ``step`` reaches the caller through the compiled block."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import ROOT

from arm_testbed.sim.episode import run_episode
from arm_testbed.telemetry.mcap_read import read_log
from tests.phases import wait_for_part


class Keeper:
    """Keeps every argument it was given; returns a small PD torque (N·m)."""

    period_s = 0.001

    def __init__(self, mutate: bool = False) -> None:
        self.mutate = mutate
        self.calls: list[tuple] = []

    def reset(self, x0, mode) -> None:
        self.calls = []

    def step(self, t, x, mode, ref):
        self.calls.append((t, x, mode, ref))
        u = -2.0 * x[0] - 1.0 * x[1]
        if self.mutate:  # a plug-in may scribble on what it was given
            x[:] = 1e9
            ref[:] = -1e9
        return u


@pytest.fixture(scope="module")
def example():
    from arm_testbed.harness import setup

    return setup.load_setup("example2", None)


def test_step_gets_fresh_copies_of_y_and_ref_each_tick(example):
    sc, params = example
    a, b = Keeper(), Keeper(mutate=True)
    ra = run_episode(sc, params, seed=3, duration_s=1.5, keep_columns=True, controller=a)
    rb = run_episode(sc, params, seed=3, duration_s=1.5, keep_columns=True, controller=b)
    assert len(a.calls) == 1500 and ra.stop_reason is None
    cols = ra.columns
    for k, (t, x, mode, ref) in enumerate(a.calls):
        assert type(t) is float and t == cols["t"][k]
        assert type(mode) is int and mode == cols["sigma"][k] - 1
        assert x.dtype == np.float64 and x.shape == (2,) and x.flags.owndata
        assert ref.dtype == np.float64 and ref.shape == (3,) and ref.flags.owndata
        np.testing.assert_array_equal(x, cols["y"][k])
        np.testing.assert_array_equal(ref, np.zeros(3))
    assert len({id(c[1]) for c in a.calls}) == 1500  # a new array each tick, kept ones intact
    for name in ("x", "y", "u", "sat_u", "omega"):  # scribbling on them changes nothing
        np.testing.assert_array_equal(cols[name], rb.columns[name], err_msg=name)


def test_a_poll_stops_after_the_hundredth_tick_of_its_group(example):
    """``should_stop`` is polled after every 100th tick of a block: a stop asked for while
    tick 1234 runs ends the episode after tick 1299, with its rows equal to a full run's."""
    sc, params = example
    c = Keeper()
    full = run_episode(sc, params, seed=4, duration_s=2.0, keep_columns=True, controller=Keeper())
    res = run_episode(sc, params, seed=4, duration_s=2.0, keep_columns=True, controller=c,
                      should_stop=lambda: len(c.calls) >= 1234)
    assert res.stop_reason == "interrupted" and res.stop_time_s == pytest.approx(1.3)
    assert res.recorder.rows == 1300 and len(c.calls) == 1300
    for name in ("t", "x", "u", "sat_u"):
        np.testing.assert_array_equal(res.columns[name], full.columns[name][:1300])


class RaisesAt:
    period_s = 0.001

    def __init__(self, exc: BaseException) -> None:
        self.exc, self.k = exc, 0

    def reset(self, x0, mode) -> None:
        self.k = 0

    def step(self, t, x, mode):
        self.k += 1
        if self.k == 700:
            raise self.exc
        return 0.0


def test_a_base_exception_in_step_reaches_the_caller(example):
    sc, params = example
    c = RaisesAt(KeyboardInterrupt())
    with pytest.raises(KeyboardInterrupt):
        run_episode(sc, params, seed=1, duration_s=2.0, controller=c)
    assert c.k == 700  # not one step more


def test_sigint_stops_a_plugin_run_within_a_second(tmp_path):
    """The real CLI with the README's PD plug-in: SIGINT while the episode runs exits 130
    within a second with a complete log."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "arm_testbed.cli", "run", "--controller",
         "examples/pd_controller.py:PD", "--controller-params", "examples/pd.toml",
         "--duration", "600", "--out", str(tmp_path), "--name", "p", "--json", "--no-figure",
         "--no-rrd"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_part(proc, tmp_path / "p.mcap.part", 300_000)
        sent = time.monotonic()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
        elapsed = time.monotonic() - sent
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert elapsed < 1.0, f"{elapsed:.2f} s"
    assert "Traceback" not in err, err
    assert json.loads(out)["status"] == "interrupted"
    assert read_log(tmp_path / "p.mcap").complete
