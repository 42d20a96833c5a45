"""The compiled episode kernel gives the bits of the Python tick loop it replaced (stored
references: tests/data/kernel_reference.json, sweep_reference.json)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests import kernel_reference as ref


@pytest.mark.parametrize("case", ref.CASES, ids=[c[0] for c in ref.CASES])
def test_columns_bit_identical_to_reference(case):
    from arm_testbed.sim.episode import run_episode

    want = json.loads(ref.REFERENCE.read_text())[case[0]]
    sc, params, seed, duration = ref.case_setup(case)
    res = run_episode(sc, params, seed=seed, duration_s=duration, keep_columns=True)
    got = ref.describe(res.columns, res.stop_reason)
    assert got["rows"] == want["rows"] and got["stop_reason"] == want["stop_reason"]
    bad = [k for k in ref.COLUMNS if got["sha256"][k] != want["sha256"][k]]
    assert not bad, (bad, got["x_last"], want["x_last"])


def test_sweep_bit_identical_to_reference():
    from arm_testbed.sim.montecarlo import sweep

    want = json.loads(ref.SWEEP_REFERENCE.read_text())
    res = sweep("example2", ref.ROOT / ref.CONTROLLER, {}, workers=1, **ref.SWEEP_KW)
    s = res.summary()
    for k, v in want["summary"].items():
        assert s[k] == v, k
    np.testing.assert_array_equal(res.ms_mean, want["ms_mean"])


# -- the Python controller path: the same compiled stages around a Python step ----------------
class PyComposite:
    """The built-in composite law driven through the Controller protocol from Python."""

    def __init__(self, params, system) -> None:
        from arm_testbed.control.law import CompositeController

        self.law = CompositeController(params, system)
        self.period_s = params.period_s
        self.calls = 0

    def reset(self, x0, mode) -> None:
        self.state = self.law.initial_state(np.asarray(x0)[None, :])

    def step(self, t, x, mode) -> float:
        self.calls += 1
        self.state, out = self.law.update(self.state, x[None, :], np.array([mode]))
        self.last = out
        return float(out.u[0])

    def signals(self) -> dict:
        return {"d0_hat": float(self.last.d0_hat[0]), "calls": self.calls}


@pytest.fixture(scope="module")
def example():
    from arm_testbed.commands import runner

    return runner.load_setup("example2", None)


def test_python_controller_gives_the_kernel_bits(example):
    from arm_testbed.sim.episode import run_episode

    sc, params = example
    a = run_episode(sc, params, seed=11, duration_s=2.5, keep_columns=True)
    ctrl = PyComposite(params, sc.system)
    b = run_episode(sc, params, seed=11, duration_s=2.5, keep_columns=True, controller=ctrl)
    assert ctrl.calls == 2500 and b.stop_reason is None
    for name in ("t", "mode", "x", "omega", "d0", "f", "u", "sat_u", "d3", "d1", "d2", "F",
                 "payload_pos", "link_quat", "y", "sigma", "u_applied_cmd"):
        np.testing.assert_array_equal(a.columns[name], b.columns[name], err_msg=name)
    # its signals() are recorded per tick, names fixed at the first tick
    assert b.signal_names == ("d0_hat", "calls")
    np.testing.assert_array_equal(b.columns["signals/d0_hat"], a.columns["d0_hat"])
    np.testing.assert_array_equal(b.columns["signals/calls"], np.arange(1, 2501))


class Failing:
    period_s = 0.001

    def __init__(self, when: int, how: str) -> None:
        self.when, self.how, self.k = when, how, 0

    def reset(self, x0, mode) -> None:
        self.k = 0

    def step(self, t, x, mode):
        self.k += 1
        if self.k <= self.when:
            return 0.0
        if self.how == "raise":
            raise RuntimeError("boom")
        return float("nan") if self.how == "nan" else "a string"


@pytest.mark.parametrize("how", ["raise", "nan", "str"])
def test_controller_error_stops_with_a_complete_record(example, how):
    from arm_testbed.sim.episode import run_episode

    sc, params = example
    res = run_episode(sc, params, seed=1, duration_s=2.0, keep_columns=True,
                      controller=Failing(1234, how))
    assert res.stop_reason == "controller_error"
    assert res.stop_time_s == pytest.approx(1.234)
    assert res.recorder.rows == 1234 and len(res.columns["t"]) == 1234
    assert ("boom" in res.stop_detail) if how == "raise" else ("step() returned" in res.stop_detail)
    assert res.recorder.events[-1]["kind"] == "stop"


def test_stop_signal_acts_at_the_next_block(example):
    from arm_testbed.sim.episode import run_episode

    sc, params = example
    blocks = []
    res = run_episode(sc, params, seed=1, duration_s=10.0, should_stop=lambda: len(blocks) >= 2,
                      on_block=lambda r, cols: blocks.append(len(cols["t"])))
    assert res.stop_reason == "interrupted" and res.stop_time_s == pytest.approx(2.0)
    assert blocks == [1000, 1000] and res.recorder.rows == 2000


def test_a_run_holds_one_block(example):
    """The block buffer is one block whatever the horizon; metrics streamed over blocks equal
    the metrics of the whole columns; the envelope is bounded."""
    from arm_testbed.sim.episode import run_episode
    from arm_testbed.sim.metrics import episode_metrics

    sc, params = example
    res = run_episode(sc, params, seed=2, duration_s=3.5, keep_columns=True)
    assert all(len(v) == 1000 for v in res.recorder.columns.values())
    assert res.metrics == episode_metrics(res.columns, sc.system.torque_limit)
    t, s = res.envelope.series()
    np.testing.assert_array_equal(t, res.columns["t"])  # short: the exact samples
    np.testing.assert_array_equal(s["u"], res.columns["u"])


def test_envelope_is_bounded_and_brackets_the_signal():
    from arm_testbed.telemetry.recorder import Envelope

    rng = np.random.default_rng(0)
    n = 50_000
    u = np.cumsum(rng.normal(size=n))
    t = np.arange(n) * 1e-3
    env = Envelope(max_buckets=256)
    for a in range(0, n, 777):  # blocks of any size
        env.update(a, t[a:a + 777], {"u": u[a:a + 777]})
    assert len(env.start) <= 256 and env.stride >= n // 256
    for b, k in enumerate(env.start):
        seg = u[k:k + env.stride]
        assert env.lo["u"][b] == seg.min() and env.hi["u"][b] == seg.max()
    ts, s = env.series()
    assert len(ts) == 2 * len(env.start) and s["u"].min() == u.min() and s["u"].max() == u.max()


def test_mode_switch_is_another_model_for_the_same_data(example):
    """The schedule applies a switch at the first tick at or after it, as the path says."""
    from arm_testbed.sim.episode import draw_exogenous, run_episode, tick_schedule

    sc, params = example
    exo = draw_exogenous(sc, 11, 6.0)
    start, modes = tick_schedule(exo.path, params.period_s)
    assert len(start) >= 2
    res = run_episode(sc, params, seed=11, duration_s=6.0, keep_columns=True, exogenous=exo)
    c = res.columns
    np.testing.assert_array_equal(c["mode"] - 1, exo.path.mode_at(c["t"]))
    np.testing.assert_array_equal(c["sigma"], c["mode"])  # exact mode observation
    np.testing.assert_array_equal(c["y"], c["x"])  # ideal sensors: y = x, bit for bit


def test_mjcf_without_joint_sensors_is_an_input_error(tmp_path):
    """The controller reads the sensors, never qpos/qvel: an MJCF without them is refused."""
    from arm_testbed.errors import InputError
    from arm_testbed.plant.mjcf import check_mjcf
    from tests.conftest import ROOT

    text = (ROOT / "models/single_link_arm.xml").read_text()
    for sensor in ('<jointpos name="shoulder_angle" joint="shoulder"/>',
                   '<jointvel name="shoulder_rate" joint="shoulder"/>'):
        assert sensor in text
        bad = tmp_path / "arm.xml"
        bad.write_text(text.replace(sensor, ""))
        with pytest.raises(InputError) as err:
            check_mjcf(bad)
        assert "sensor" in str(err.value) and str(bad) in str(err.value)


def test_kernel_reads_the_sensors_not_qpos(example):
    """y comes from d.sensordata: the sensors' addresses are what the kernel reads."""
    from arm_testbed.plant.mujoco_arm import ArmPhysics

    sc, _ = example
    ph = ArmPhysics(sc)
    adr_q, adr_qd = ph.sensor_adr
    ph.reset(np.array([0.3, -0.2]), 0)
    assert ph.data.sensordata[adr_q] == 0.3 and ph.data.sensordata[adr_qd] == -0.2
