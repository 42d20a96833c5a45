"""The standard baselines as plug-in TOMLs (controllers/lqr.toml, pid.toml): their gains checked
independently, each run on the real MuJoCo arm through `run` and `sweep`, bad parameters one line
and exit 2."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.linalg
from conftest import ROOT, write

from arm_testbed.cli import main
from arm_testbed.control.lqr import PerModeLQR, design_model, load_model
from arm_testbed.control.pid import AntiWindupPID
from arm_testbed.control.plugin import read_params
from arm_testbed.model.discretize import zoh

BASELINES = ("lqr.toml", "pid.toml")


def cli_json(capsys, *args: str) -> tuple[int, dict | None, str]:
    rc = main(list(args))
    cap = capsys.readouterr()
    return rc, (json.loads(cap.out) if cap.out.strip() else None), cap.err


def _lqr() -> PerModeLQR:
    return PerModeLQR(**read_params(ROOT / "controllers" / "lqr.toml")[0])


# -- LQR: the gains against scipy's Riccati solver -----------------------------------------------
@pytest.mark.parametrize("gravity", [False, True])
def test_lqr_gains_solve_the_riccati_equation_and_stabilise_each_mode(gravity):
    kw = read_params(ROOT / "controllers" / "lqr.toml")[0]
    c = PerModeLQR(**{**kw, "linearize_gravity": gravity})
    system = load_model(kw["model"])
    assert len(c.K) == system.s == 3
    for i in range(system.s):
        A, B = design_model(system, i, gravity)
        phi, gam = zoh(A, B, c.period_s)  # the design model at T_c, from the mode table
        assert np.array_equal(phi, c.Phi[i]) and np.array_equal(gam, c.Gam[i])
        P_ref = scipy.linalg.solve_discrete_are(phi, gam, c.Q, c.R)  # LAPACK, independent
        P = c.P[i]
        assert np.allclose(P, P_ref, rtol=1e-8, atol=0.0)
        # the Riccati residual, in numpy
        resid = (phi.T @ P @ phi - phi.T @ P @ gam @ np.linalg.solve(c.R + gam.T @ P @ gam,
                 gam.T @ P @ phi) + c.Q - P)
        assert np.max(np.abs(resid)) <= 1e-9 * np.max(np.abs(P))
        K_ref = np.linalg.solve(c.R + gam.T @ P_ref @ gam, gam.T @ P_ref @ phi)
        assert np.allclose(c.K[i], K_ref, rtol=1e-7, atol=0.0)
        assert max(abs(np.linalg.eigvals(phi - gam @ c.K[i]))) < 1.0  # Φ − ΓK: stable


def test_lqr_gains_follow_the_mode_table(tmp_path):
    """The numbers come from models/: a heavier payload inertia in the table changes K."""
    text = (ROOT / "models" / "single_link_arm.toml").read_text()
    assert "inertia_kgm2 = 15.0" in text
    model = write(tmp_path, "arm.toml", text.replace("inertia_kgm2 = 15.0", "inertia_kgm2 = 30.0"))
    kw = read_params(ROOT / "controllers" / "lqr.toml")[0]
    a, b = _lqr(), PerModeLQR(**{**kw, "model": str(model)})
    assert not np.array_equal(a.K[0], b.K[0]) and np.array_equal(a.K[1], b.K[1])
    assert b.K[0][0, 1] > a.K[0][0, 1]  # more inertia, more rate feedback


# -- PID: back-calculation keeps the integrator bounded while saturated ----------------------------
def test_pid_back_calculation_bounds_the_integrator():
    kw = read_params(ROOT / "controllers" / "pid.toml")[0]
    held, free = AntiWindupPID(**kw), AntiWindupPID(**{**kw, "tracking_time_s": 1e9})
    x = np.array([0.8, 0.0])  # held away from the set point: the command saturates throughout
    for c in (held, free):
        c.reset(x, 0)
    for k in range(20_000):  # 20 s at 1 kHz
        assert held.step(k * 1e-3, x, 0) < -held.limit and free.step(k * 1e-3, x, 0) < -held.limit
    e, g = -0.8, held.mgl[0] * np.sin(0.8)
    # İ = k_i e + (−ρ − v)/T_t = 0 with v = k_p e + I + g: the integrator rests at I*
    rest = -held.limit - held.kp * e - g + held.tt * held.ki * e
    assert abs(held.integral - rest) < 1e-2 * max(1.0, abs(rest))
    assert free.integral == pytest.approx(held.ki * e * 20.0, rel=1e-3)  # without: winds up


# -- each baseline through the commands ------------------------------------------------------------
@pytest.mark.parametrize("toml", BASELINES)
def test_baseline_run_regulates(toml, capsys, tmp_path):
    rc, s, err = cli_json(capsys, "run", "--controller", f"controllers/{toml}", "--scenario",
                          "example2", "--duration", "3", "--seed", "2", "--out", str(tmp_path),
                          "--json")
    assert rc == 0, err
    assert s["status"] == "ok" and s["plugin"]["params_file"] == f"controllers/{toml}"
    assert s["plugin"]["spec"].split(":")[1] in ("PerModeLQR", "AntiWindupPID")
    assert s["x_final"] < 0.8  # |x1(0)| = 0.8 rad: heading back to the origin
    assert 0.0 <= s["saturation_fraction"] <= 1.0


@pytest.mark.parametrize("toml", BASELINES)
def test_baseline_sweep(toml, capsys, tmp_path):
    args = ("sweep", "--controller", f"controllers/{toml}", "--episodes", "2", "--duration",
            "0.4", "--workers", "1", "--out", str(tmp_path), "--json")
    rc, s, err = cli_json(capsys, *args)
    assert rc == 0, err
    assert s["engine"] == "episodes" and s["episodes"] == 2 and s["failures"] == 0
    rc, again, _ = cli_json(capsys, *args[:-1], "--name", "again", "--json")
    assert again["x_final_quantiles"] == s["x_final_quantiles"]  # deterministic


# -- bad parameters: one line, exit 2 --------------------------------------------------------------
BAD = {
    "lqr.toml": [("\nr = ", "\nr = -1.0 #", "r must be positive"),
                 ("\nq_x1 = ", "\nq_x1 = -1.0 #", "q_x1, q_x2 must be non-negative"),
                 ('model = "models/single_link_arm.toml"', 'model = "models/nope.toml"',
                  "model file not found"),
                 ("period_s = 0.001", "period_s = 0.001\ngain = 3.0", "gain")],
    "pid.toml": [("\nki = ", "\nki = -1.0 #", "ki must be a non-negative number"),
                 ("period_s = 0.001", "period_s = 0.001\ntracking_time_s = 0.0",
                  "tracking_time_s must be positive")],
}


@pytest.mark.parametrize(("toml", "case"), [(t, c) for t, cs in BAD.items() for c in cs])
def test_bad_params_are_one_line_exit_2(toml, case, capsys, tmp_path):
    old, new, message = case
    text = (ROOT / "controllers" / toml).read_text()
    assert old in text
    bad = write(tmp_path, toml, text.replace(old, new, 1))
    rc = main(["run", "--controller", str(bad), "--duration", "0.1", "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and str(bad) in err and message in err, err
    assert "Traceback" not in err
