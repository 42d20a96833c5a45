"""The harness: a setup resolved once, sweeps of the objects the caller holds (not of their
files), and the run info of logs of any age."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import arm_testbed as at
from arm_testbed.errors import InputError
from arm_testbed.harness import setup as harness_setup
from arm_testbed.harness.run_info import LoggedRun, RunInfo
from arm_testbed.sim import montecarlo


def _moved(sc, factor: float):
    """The scenario with its initial state scaled in memory (its file and text unchanged)."""
    return dataclasses.replace(sc, system=dataclasses.replace(
        sc.system, x0=np.asarray(sc.system.x0, dtype=float) * factor))


def test_a_sweep_runs_the_scenario_in_memory_not_its_file():
    sc = at.load_scenario("example2")
    kw = {"episodes": 2, "seed": 1, "duration_s": 0.3, "workers": 1}
    as_file = at.sweep(sc, **kw)
    moved = _moved(sc, 0.5)
    in_memory = at.sweep(moved, **kw)
    assert in_memory["ms_mean"] != as_file["ms_mean"]
    x0 = np.asarray(moved.system.x0, dtype=float)
    assert in_memory["ms_mean"][0] == pytest.approx(float(x0 @ x0))


def test_units_on_other_processes_refuse_a_scenario_changed_in_memory():
    sc = _moved(at.load_scenario("example1"), 0.5)
    with pytest.raises(InputError, match="changed in memory"):
        at.sweep(sc, episodes=2 * montecarlo.CHUNK, seed=1, duration_s=0.05, workers=2)


def test_the_spec_is_built_from_the_scenario_text():
    sc = at.load_scenario("example2")
    edited = dataclasses.replace(sc, text=sc.text + "\n# edited in memory\n")
    params = harness_setup.resolve_controller(edited, None)
    spec = montecarlo.make_spec(edited, params, {}, episodes=1, seed=1, duration_s=0.1)
    assert spec.scenario_bytes == edited.text.encode("utf-8")


def test_setup_resolves_once_with_its_widths():
    setup = harness_setup.resolve("example2", None, seed=4, duration_s=0.5)
    assert (setup.n, setup.m) == (2, 1)
    assert setup.seed == 4 and setup.duration_s == 0.5 and not setup.law.is_plugin
    assert setup.settings() is setup.params
    info = RunInfo.of(setup, {"verdict": "verified"})
    assert info.as_dict()["control_dt"] == setup.period_s and "plugin" not in info.as_dict()


def test_logged_run_reads_record_first_then_run_info_then_defaults():
    old = LoggedRun.read(None, {"scenario": "s", "controller": "a/c.toml", "seed": 3,
                                "backend": "mujoco"})
    assert (old.title, old.arm, old.rho(1.0)) == ("s — c.toml, seed 3", True, 1.0)
    new = LoggedRun.read({"scenario_name": "r", "controller_path": "x/k.toml", "seed": 5,
                          "torque_limit": 2.5}, {"scenario": "s", "torque_limit": 9.0})
    assert (new.title, new.rho(), new.arm) == ("r — k.toml, seed 5", 2.5, False)
    assert LoggedRun.read(None, None).rho() == float("inf")
