"""LMI synthesis (Theorems 2 and 4): real cvxpy + Clarabel solves, numpy re-check, CLI contract."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest
from conftest import ROOT, cli, write

from arm_testbed.cli import main
from arm_testbed.commands import synth as synth_cmd
from arm_testbed.control.params import load_controller
from arm_testbed.synthesis import lmi, theorem2, theorem4
from arm_testbed.synthesis.toml_out import dumps

ARM_KAPPA = 10.0  # the gain bound of the shipped controllers/example2_thm4.toml


def _hurwitz(system, K, L) -> None:
    h = lmi.hurwitz_report(system, K, L)
    assert all(h["closed_loop_hurwitz"]), h["closed_loop_eig"]
    assert all(h["observer_hurwitz"]), h["observer_eig"]


def _psi_by_hand(system, i, X, S, K, L, P2, gamma, mu):
    """Ψ_i of eq. (46) written out from docs/paper.md §3 for the TRM of eq. (48), independently
    of the package's block builder (plain numpy, modes 0-based)."""
    m = system.modes[i]
    lam = system.rates.known
    R1, R2 = K[i : i + 1] @ X[i], P2 @ L
    Xi = X[i]
    u11 = m.A @ Xi + m.B @ R1
    u11 = u11 + u11.T + mu * m.M @ m.M.T
    known = [j for j in range(3) if not np.isnan(lam[i, j])]
    if i in known:
        u11 = u11 + lam[i, i] * Xi
    if len(known) < 3:  # a row with unknown entries: Σ_{S_k} λij S_i
        u11 = u11 + sum(lam[i, j] for j in known) * S[i]
    sch = [j for j in known if j != i and lam[i, j] > 0]
    u22 = P2 @ m.W + R2 @ m.B @ m.V
    u22 = u22 + u22.T
    n, r, p = 2, 2, m.C1.shape[0]
    z = np.zeros
    cols_x = [u11, m.B @ m.V + mu * m.M @ m.M.T @ R2.T,
              np.hstack([m.B, m.E, z((n, 1)), m.B]), Xi @ m.N.T, z((n, 1)), z((n, 1))]
    cols_x += [np.sqrt(lam[i, j]) * Xi for j in sch] + [Xi @ m.C1.T]
    cols_e = [None, u22, np.hstack([R2 @ m.B, R2 @ m.E, P2 @ m.G, R2 @ m.B]), z((r, 1)),
              R2 @ m.M, R2 @ m.B] + [z((r, n)) for _ in sch] + [m.C2.T]
    sizes = [n, r, 4, 1, 1, 1] + [n] * len(sch) + [p]
    diag = [None, None, -gamma**2 * np.eye(4), -mu * np.eye(1), -np.eye(1) / mu, -np.eye(1)]
    diag += [-X[j] for j in sch] + [-np.eye(p)]
    k = len(sizes)
    rows = [[z((sizes[a], sizes[b])) for b in range(k)] for a in range(k)]
    for b in range(k):
        rows[0][b] = cols_x[b]
        rows[b][0] = cols_x[b].T
    for b in range(1, k):
        rows[1][b] = cols_e[b]
        rows[b][1] = cols_e[b].T
    for a in range(2, k):
        rows[a][a] = diag[a]
    return np.block(rows)


def _independent_recheck(system, r, gamma) -> None:
    """Ψ_i (46), (44), (45), X1i ≻ 0 and P2 ≻ 0 from the returned numbers, built by hand."""
    X, S = r.X1, r.S
    for i in range(system.s):
        psi = _psi_by_hand(system, i, X, S, r.K, r.L, r.P2, gamma, 1.0)
        assert np.linalg.eigvalsh(psi).max() < 0, i
        assert np.linalg.eigvalsh(X[i]).min() > 0
    assert np.linalg.eigvalsh(r.P2).min() > 0
    # (44) for the unknown off-diagonal rates of eq. (48), (45) for λ11
    for i, j in [(0, 2), (2, 0), (2, 1)]:
        blk = np.block([[S[i], X[i]], [X[i], -X[j]]])
        assert np.linalg.eigvalsh(blk).max() <= 0
    assert np.linalg.eigvalsh(X[0] + S[0]).min() >= 0


@pytest.mark.parametrize("which", ["example1", "example2"])
def test_theorem4_gamma1_both_examples(which, example1, example2):
    sc = example1 if which == "example1" else example2
    r = theorem4.synthesize(sc.system, gamma=1.0, mu_i=[1.0] * sc.system.s)
    assert r.status == "optimal" and r.ok, (r.status, r.failing, r.detail)
    assert r.gamma == pytest.approx(1.0)
    # the numpy re-check covers every block: (44), (45), Ψ_i (46), X1i ≻ 0, P2 ≻ 0
    names = set(r.margins)
    assert {f"Psi_{i} (eq. 46)" for i in (1, 2, 3)} <= names
    assert "X1_1 + S_1 (eq. 45)" in names  # λ11 is unknown in eq. (48)
    assert "unknown-rate condition mode 1, j = 3 (eq. 44)" in names
    assert "unknown-rate condition mode 2, j = 1 (eq. 44)" not in names  # row 2 fully known
    _independent_recheck(sc.system, r, 1.0)
    _hurwitz(sc.system, r.K, r.L)


def test_recheck_rejects_a_tampered_solution(example1):
    """The numpy re-check is not a rubber stamp: flipping L breaks Ψ_i."""
    sysm = example1.system
    r = theorem4.synthesize(sysm, gamma=1.0)
    assert r.ok
    v = lmi.Vars(X=list(r.X1), S=[np.zeros((2, 2))] * 3, R1=[r.K[i : i + 1] @ r.X1[i]
                 for i in range(3)], P2=r.P2, R2=r.P2 @ (-r.L), gamma_sq=1.0)
    chk = lmi.recheck(theorem4.blocks(sysm, v, 1.0, [1.0] * 3))
    assert not chk.ok
    assert any(n.startswith("Psi_") for n in chk.failing)


def test_psi_structure_sqrt_rates(example2):
    """Υ17 carries √λij (not λij) and Υ77 = −X_j; mode 2 (fully known row) has two X_j blocks."""
    sysm = example2.system
    X = [np.eye(2) * (k + 1) for k in range(3)]
    v = lmi.Vars(X=X, S=[np.zeros((2, 2))] * 3, R1=[np.zeros((1, 2))] * 3, P2=np.eye(2),
                 R2=np.zeros((2, 2)), gamma_sq=1.0)
    psi = theorem4.psi(sysm, 1, v, 1.0, 1.0)
    n, r, nd, qu = 2, 2, 4, 1
    off = n + r + nd + qu + qu + 1
    assert psi.shape == (off + 2 * n + 2, off + 2 * n + 2)  # + z (p = 2)
    np.testing.assert_allclose(psi[:n, off : off + n], np.sqrt(0.1) * X[1])
    np.testing.assert_allclose(psi[off : off + n, off : off + n], -X[0])
    np.testing.assert_allclose(psi[off + n : off + 2 * n, off + n : off + 2 * n], -X[2])
    # Υ11 of mode 2 contains λ22 X_2 = −0.2 X_2 and μ M Mᵀ
    m = sysm.modes[1]
    expect = -0.2 * X[1] + m.M @ m.M.T + (m.A @ X[1] + (m.A @ X[1]).T)
    np.testing.assert_allclose(psi[:n, :n], expect)
    np.testing.assert_allclose(psi, psi.T)


def test_theorem2_example1(example1):
    r = theorem2.synthesize(example1.system)
    assert r.ok, (r.status, r.failing, r.detail)
    assert r.mu > 0 and r.Q > 0 and all(t > 0 for t in r.tau)
    # θ block: λ τ_i − μ + q Q < 0 (eq. 35)
    assert all(theorem2.LAMBDA * t - r.mu + theorem2.Q_DECAY * r.Q < 0 for t in r.tau)
    _hurwitz(example1.system, r.K, r.L)


def test_minimize_gamma_respects_gain_bound(tmp_path, example2):
    out = tmp_path / "min.toml"
    p = cli("synth", "--minimize-gamma", "--max-gain", str(ARM_KAPPA), "--out", str(out),
            "--json")
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert set(d) >= {"status", "gamma", "K", "L", "solve_s", "min_margin", "out"}
    assert d["status"] == "optimal" and d["out"] == str(out)
    K, L = np.array(d["K"]), np.array(d["L"])
    assert all(np.linalg.norm(k) <= ARM_KAPPA * (1 + 1e-6) for k in K)
    assert np.linalg.norm(L, 2) <= ARM_KAPPA * (1 + 1e-6)  # κ_L defaults to κ
    fixed = theorem4.synthesize(example2.system, gamma=1.0, max_gain=ARM_KAPPA,
                                max_observer_gain=ARM_KAPPA)
    assert fixed.ok
    assert d["gamma"] <= 1.0 + 1e-9  # no larger than the γ = 1 design with the same bound
    params = load_controller(out, example2.system)
    assert params.gamma == pytest.approx(d["gamma"])


def test_infeasible_request_writes_nothing(tmp_path):
    out = tmp_path / "never.toml"
    p = cli("synth", "--scenario", "example1", "--gamma", "1e-6", "--max-gain", "1",
            "--out", str(out))
    assert p.returncode == 1
    assert "infeasible" in p.stderr and "Psi_" in p.stderr and "no gain file written" in p.stderr
    assert "Traceback" not in p.stderr
    assert not out.exists() and list(tmp_path.iterdir()) == []

def test_infeasible_request_json(tmp_path, capsys):
    out = tmp_path / "never.toml"
    code = main(["synth", "--scenario", "example1", "--gamma", "1e-6", "--max-gain", "1",
                 "--out", str(out), "--json"])
    assert code == 1
    cap = capsys.readouterr()
    d = json.loads(cap.out)  # exactly one JSON object
    assert "no gain file written" in cap.err
    assert d["status"] == "infeasible" and d["out"] is None and d["K"] is None
    assert any(f.startswith("Psi_") for f in d["failing"])
    assert not out.exists()


def test_synth_file_is_a_controller_file(tmp_path, example1):
    out = tmp_path / "ex1_thm2.toml"
    p = cli("synth", "--scenario", "example1", "--theorem", "2", "--out", str(out))
    assert p.returncode == 0, p.stderr
    assert "wrote" in p.stdout
    params = load_controller(out, example1.system)
    assert params.adaptive_law == "theorem2" and params.mu > 0
    assert params.X1 is not None and np.allclose(params.P1, np.linalg.inv(params.X1))
    prov = tomllib.loads(out.read_text())["provenance"]
    for key in ("theorem", "solver", "solve_s", "min_margin", "epsilon", "scenario",
                "scenario_sha256", "max_gain", "created_utc", "q", "lambda"):
        assert key in prov, key
    assert prov["scenario_sha256"] == example1.sha256
    assert prov["q"] == theorem2.Q_DECAY
    assert [p.name for p in tmp_path.iterdir()] == ["ex1_thm2.toml"]  # no temp file left


def test_scs_selectable(example1):
    r = theorem4.synthesize(example1.system, gamma=1.0, solver="scs")
    assert r.solver == "scs" and r.ok, (r.status, r.failing)
    _hurwitz(example1.system, r.K, r.L)


def test_bad_synth_input(tmp_path, capsys):
    out = str(tmp_path / "x.toml")
    assert main(["synth", "--theorem", "2", "--gamma", "1", "--out", out]) == 2
    assert "Theorem 2 has no attenuation level" in capsys.readouterr().err
    assert main(["synth", "--mu", "1", "2", "--out", out]) == 2
    assert "--mu" in capsys.readouterr().err
    assert main(["synth", "--max-gain", "-3", "--out", out]) == 2
    text = (ROOT / "scenarios" / "example1.toml").read_text()
    scen = write(tmp_path, "typo.toml", text.replace("gamma = 1.0", "gama = 1.0"))
    assert main(["synth", "--scenario", str(scen), "--out", out]) == 2
    err = capsys.readouterr().err
    assert "synthesis.gama" in err and "unknown key" in err
    assert not (tmp_path / "x.toml").exists()


def test_help_defaults_match_modules():
    assert synth_cmd.HELP_EPSILON == lmi.EPSILON
    assert synth_cmd.HELP_LAMBDA == theorem2.LAMBDA
    assert synth_cmd.HELP_Q == theorem2.Q_DECAY
    assert set(synth_cmd.SOLVER_NAMES) == set(lmi.SOLVERS)


def test_toml_writer_round_trip():
    doc = {"a": {"x": 1.5e-7, "k": [[1.0, -2.0]], "t": [[[1.0, 0.0], [0.0, 1.0]]] * 2,
                 "s": 'q"uote', "b": True, "sub": {"weird key (eq. 4)": -0.25}}}
    back = tomllib.loads(dumps(doc, "header\nline"))
    assert back == {"a": {"x": 1.5e-7, "k": [[1.0, -2.0]], "t": [[[1.0, 0.0], [0.0, 1.0]]] * 2,
                          "s": 'q"uote', "b": True, "sub": {"weird key (eq. 4)": -0.25}}}


GENERIC = """
[scenario]
name = "generic3"
backend = "ode"
duration_s = 5.0

[system]
torque_limit = 5.0

[[system.modes]]
A = [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, -2.0, 0.5]]
B = [[0.0], [0.0], [1.0]]
E = [[0.1], [0.0], [0.2]]
M = [[0.1, 0.0], [0.0, 0.0], [0.0, 0.1]]
N = [[0.1, 0.0, 0.0], [0.0, 0.0, 0.1]]
W = [[-0.1]]
G = [[1.0]]
V = [[1.0]]
C1 = [[1.0, 0.0, 0.0]]
C2 = [[0.0]]

[[system.modes]]
A = [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.5, -1.0]]
B = [[0.0], [1.0], [2.0]]
E = [[0.0], [0.1], [0.1]]
M = [[0.0, 0.1], [0.1, 0.0], [0.0, 0.0]]
N = [[0.0, 0.1, 0.0], [0.1, 0.0, 0.0]]
W = [[-0.2]]
G = [[1.0]]
V = [[0.5]]
C1 = [[0.0, 1.0, 0.0]]
C2 = [[0.1]]

[system.rates]
generator = [[-1.0, 1.0], ["?", "?"]]

[system.initial]
x = [0.1, 0.0, 0.0]
omega = [0.0]
mode = 1
"""


def test_any_dimensions(tmp_path, capsys):
    """s = 2 modes, n = 3 states, r = 1 exosystem state, 2 uncertainty channels, a TRM row
    that is entirely unknown: both theorems solve and the file loads."""
    from arm_testbed.model import scenario

    scen = write(tmp_path, "generic3.toml", GENERIC)
    sc = scenario.load(scen)
    for thm in ("4", "2"):
        out = tmp_path / f"g{thm}.toml"
        assert main(["synth", "--scenario", str(scen), "--theorem", thm, "--out", str(out),
                     "--json"]) == 0
        d = json.loads(capsys.readouterr().out)
        assert np.array(d["K"]).shape == (2, 3) and np.array(d["L"]).shape == (1, 3)
        assert all(d["closed_loop_hurwitz"]) and all(d["observer_hurwitz"])
        params = load_controller(out, sc.system)
        assert params.rbf.size == 5**3
