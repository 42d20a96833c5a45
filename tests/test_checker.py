"""The independent gain checker: printed gains vs synthesized ones, real solves, CLI contract."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import ROOT, cli, controller_file

from arm_testbed.cli import main
from arm_testbed.synthesis import checker, theorem4
from arm_testbed.synthesis.lmi import hurwitz_report

CONTROLLERS = ROOT / "controllers"


def _check(path, sc):
    gf = checker.read_gain_file(path, sc.system)
    return checker.check(sc.system, gf, mu_i=[1.0] * sc.system.s)


def test_paper_eq53_observer_not_hurwitz_cli():
    p = cli("check-gains", str(CONTROLLERS / "paper_eq53.toml"), "--json")
    assert p.returncode == 1, p.stderr  # not certified
    d = json.loads(p.stdout)
    assert d["observer_hurwitz"] == [False, False, False]  # docs/paper.md §4: positive trace
    assert d["closed_loop_hurwitz"] == [True, True, True]
    assert d["certified_gamma"] is None
    assert d["verdict"] == "rejected"
    assert d["scenario"] == "example2"
    # the same L with the opposite sign is a working observer gain (a sign-convention probe)
    assert d["probes"]["negated_L"]["observer_hurwitz"] == [True, True, True]
    assert d["probes"]["negated_L"]["certified_gamma"] is not None


@pytest.mark.parametrize("name, observer", [("paper_eq49", [False, False, True]),
                                            ("paper_eq50", [False, True, True])])
def test_paper_example1_gains_rejected(name, observer, example1):
    res = _check(CONTROLLERS / f"{name}.toml", example1)
    assert res.observer_hurwitz == observer
    assert all(res.closed_loop_hurwitz)
    assert res.verdict == "rejected" and res.certified_gamma is None
    assert res.claimed_theorem == (2 if name == "paper_eq49" else 4)


@pytest.mark.parametrize("name, scen", [("example2_thm4", "example2"),
                                        ("example2_design", "example2"),
                                        ("example1_thm4", "example1"),
                                        ("example1_thm2", "example1")])
def test_shipped_synthesized_files_certified(name, scen, example1, example2):
    sc = example1 if scen == "example1" else example2
    res = _check(CONTROLLERS / f"{name}.toml", sc)
    assert res.verdict == "certified", res.reasons
    assert all(res.observer_hurwitz) and all(res.closed_loop_hurwitz)
    if res.claimed_theorem == 4:
        assert res.theorem4.feasible
        assert res.certified_gamma is not None and res.certified_gamma <= 1.0 + 1e-9
    else:
        assert res.theorem2.feasible


def test_flags_known_non_hurwitz_observer_and_accepts_synthesized(tmp_path, example1):
    sysm = example1.system
    r = theorem4.synthesize(sysm, gamma=1.0)
    assert r.ok
    good = controller_file(tmp_path / "good.toml", K=r.K, L=r.L, X1=r.X1)
    bad_L = -r.L  # a known non-Hurwitz observer gain for this system
    assert not all(hurwitz_report(sysm, r.K, bad_L)["observer_hurwitz"])
    bad = controller_file(tmp_path / "bad.toml", K=r.K, L=bad_L, X1=r.X1)
    ok = _check(good, example1)
    assert ok.verdict == "certified" and all(ok.observer_hurwitz)
    assert ok.certified_gamma is not None and ok.certified_gamma <= 1.0 + 1e-9
    ko = _check(bad, example1)
    assert ko.verdict == "rejected" and not all(ko.observer_hurwitz)
    assert ko.certified_gamma is None
    expected = [bool(np.all(np.linalg.eigvals(m.W + bad_L @ m.B @ m.V).real < 0))
                for m in sysm.modes]
    assert ko.observer_hurwitz == expected
    assert ko.theorem4.failing  # the failing blocks are named


def test_weaker_claim(tmp_path, capsys):
    text = (CONTROLLERS / "example2_thm4.toml").read_text()
    assert "\ngamma = 1.0\n" in text
    f = tmp_path / "overclaim.toml"
    f.write_text(text.replace("\ngamma = 1.0\n", "\ngamma = 0.001\n", 1))
    assert main(["check-gains", str(f), "--json"]) == 1
    d = json.loads(capsys.readouterr().out)
    assert d["verdict"] == "weaker" and d["claimed_gamma"] == 0.001
    assert d["certified_gamma"] > 0.001


def test_check_gains_bad_input(tmp_path, capsys):
    assert main(["check-gains", str(tmp_path / "missing.toml")]) == 2
    assert "not found" in capsys.readouterr().err
    f = controller_file(tmp_path / "wrong.toml", K=[[1.0, 2.0]], L=[[0.0, 0.0], [0.0, 0.0]])
    assert main(["check-gains", str(f), "--scenario", "example1"]) == 2
    assert "gains.K" in capsys.readouterr().err
