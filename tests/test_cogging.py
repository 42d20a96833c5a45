"""The parametric unknown torques f(x) (cogging, friction; model/disturbance.py) on the real MuJoCo
plant and the ODE backend, the scenario example2_cogging and its network (issue 11, item 4)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from arm_testbed.cli import main
from arm_testbed.commands.runner import load_setup
from arm_testbed.model import scenario
from arm_testbed.model.disturbance import Nonlinearity
from arm_testbed.plant.ode import OdePlant
from arm_testbed.sim.episode import run_episode


@pytest.fixture(scope="module")
def cogging():
    return scenario.load("example2_cogging")


def test_the_scenario_reads_its_cogging_table(cogging):
    f = cogging.disturbances.f
    assert f.kind == "cogging" and f.params == (0.1, 60.0, 1.0)
    assert f.bound == 0.1
    x = np.array([[0.3, -0.2], [0.0, 0.0]])
    np.testing.assert_allclose(f(x), 0.1 * np.sin(60.0 * x[:, 0] + 1.0), rtol=0, atol=1e-15)


def test_bare_string_kinds_keep_working(example2):
    f = example2.disturbances.f
    assert f.kind == "x1_sin_x2" and f.params == ()
    assert f(np.array([0.5, 0.3])) == 0.5 * math.sin(0.3)


def _numpy_f(f: Nonlinearity, x: np.ndarray) -> np.ndarray:
    """The torque from its formula in numpy, independent of the compiled definition."""
    if f.kind == "cogging":
        a, n, p = f.params
        return a * np.sin(n * x[:, 0] + p)
    c, v = f.params
    return -c * np.tanh(x[:, 1] / v)


@pytest.mark.parametrize("f", [Nonlinearity("cogging", (0.1, 60.0, 1.0)),
                               Nonlinearity("friction", (0.3, 0.01))],
                         ids=["cogging", "friction"])
def test_compiled_f_is_the_formula_on_mujoco_and_the_ode(cogging, f):
    """The compiled kernel's f column (the torque MuJoCo got through qfrc_applied) and the ODE
    backend's equal the numpy formula at the recorded states, and the two plants agree."""
    sc = dataclasses.replace(cogging, disturbances=dataclasses.replace(cogging.disturbances, f=f))
    _, params = load_setup("example2_cogging", None)
    a = run_episode(sc, params, seed=1, duration_s=2.0, keep_columns=True).columns
    b = run_episode(sc, params, seed=1, duration_s=2.0, plant=OdePlant(sc),
                    keep_columns=True).columns
    for c in (a, b):
        np.testing.assert_allclose(c["f"], _numpy_f(f, c["x"]), rtol=1e-12, atol=1e-15)
    assert np.ptp(a["f"]) > 0.5 * f.params[0]  # the torque did vary along the run
    np.testing.assert_allclose(a["x"], b["x"], atol=2e-4)


def test_cogging_scenario_runs_and_replays(tmp_path, capsys):
    rc = main(["run", "--scenario", "example2_cogging", "--duration", "2", "--out",
               str(tmp_path), "--json", "--no-rrd", "--no-figure"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["scenario"] == "example2_cogging" and out["status"] == "ok"
    assert math.isfinite(out["x_rms"]) and out["theta_norm_max"] >= 0.0
    # the log names the scenario's cogging table: replay re-simulates it bit for bit
    assert main(["replay", out["mcap"], "--verify", "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["verify"]["identical"] and again["metrics_match_run"]


def test_network_layout_ablation_short(capsys):
    argv = ["ablate", "--scenario", "example2_cogging", "--rows", "network-layout",
            "--episodes", "2", "--duration", "2", "--settled-from", "1", "--workers", "1",
            "--json"]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["row_set"] == "network-layout" and out["scenario"] == "example2_cogging"
    rows = {r["row"]: r for r in out["rows"]}
    assert len(rows) == 5 and "DOBC, no network" in rows
    for r in rows.values():
        assert r["failures"] == 0 and math.isfinite(r["x_rms"])
        assert r["x_final_min"] <= r["x_final"] <= r["x_final_max"]
    shaped = [r for r in rows.values() if r["row"].startswith("shape-matched")]
    assert len(shaped) == 1 and shaped[0]["controller"].endswith("example2_cogging_shaped.toml")


def test_the_set_point_centre_removes_the_cogging_offset():
    """The finding of controllers/README.md ("The cogging design"), seed 1, 40 s: DOBC leaves the
    part of f(0) = 0.084 N·m that its exosystem model cannot hold (x_final ≈ 1e-3 rad); the
    scenario's one-centre network without leakage removes it; with the σ-leakage μ = 2 the same
    network ties DOBC."""
    sc, composite = load_setup("example2_cogging", None)
    _, dobc = load_setup("example2_cogging", None, {"kind": "dobc"})
    _, leaky = load_setup("example2_cogging", None, {"adaptive_law": "theorem2", "mu": 2.0})
    xf = {name: run_episode(sc, p, seed=1, duration_s=40.0).metrics["x_final"]
          for name, p in (("composite", composite), ("dobc", dobc), ("leaky", leaky))}
    assert xf["dobc"] > 5e-4
    assert xf["composite"] < 0.1 * xf["dobc"]
    assert abs(xf["leaky"] / xf["dobc"] - 1.0) < 0.05
