"""Every synthesized controller file in controllers/ says in its header the command that
regenerates it, and that command (a real cvxpy + Clarabel solve) gives the shipped numbers; no
command writes over a shipped file without --force."""

from __future__ import annotations

import json
import shlex
import tomllib

import numpy as np
import pytest

from arm_testbed import paths
from arm_testbed.cli import main

SYNTHESIZED = sorted(p for p in paths.CONTROLLERS.glob("*.toml")
                     if p.read_text().startswith("# Synthesized by `arm-testbed synth`"))
#: Relative tolerance on K, L, X1: the solves are deterministic on one machine (example 1 to
#: the bit, example 2 to ~1e-13); the observer-decay bisection of example2_design.toml lands
#: ~2e-8 apart across machines' floating-point paths.
RTOL = 1e-6


def header_command(path) -> list[str]:
    lines = [ln[2:] for ln in path.read_text().splitlines() if ln.startswith("# arm-testbed ")]
    assert len(lines) == 1, f"{path.name}: no single '# arm-testbed synth ...' header line"
    argv = shlex.split(lines[0])
    assert argv[:2] == ["arm-testbed", "synth"] and argv[-1] == "--force", lines[0]
    return argv[1:]


def test_the_synthesized_files_are_found():
    assert {p.name for p in SYNTHESIZED} >= {"example2_thm4.toml", "example2_design.toml",
                                              "example1_thm4.toml", "example1_thm2.toml"}


@pytest.mark.parametrize("path", SYNTHESIZED, ids=lambda p: p.name)
def test_header_command_regenerates_the_shipped_file(path, tmp_path, capsys):
    argv = header_command(path)
    i = argv.index("--out")
    assert paths.ROOT / argv[i + 1] == path  # the header names the file itself
    argv[i + 1] = str(tmp_path / path.name)
    assert main([*argv, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["certified"]
    shipped = tomllib.loads(path.read_text())
    again = tomllib.loads((tmp_path / path.name).read_text())
    for table in ("controller", "adaptation", "rbf"):
        assert again[table] == shipped[table], table
    for key, value in shipped["gains"].items():
        np.testing.assert_allclose(again["gains"][key], value, rtol=RTOL, atol=1e-12,
                                   err_msg=f"{path.name}: gains.{key}")
    keep = ("theorem", "gamma", "objective", "status", "solver", "epsilon", "mu_i", "lambda",
            "q", "max_gain", "max_observer_gain", "scenario", "scenario_sha256")
    assert {k: again["provenance"].get(k) for k in keep} == \
        {k: shipped["provenance"].get(k) for k in keep}
    # the provenance's command is the header's, bar --out and --force
    assert shlex.split(shipped["provenance"]["command"])[1:] == header_command(path)[:-1]


def test_plain_synth_writes_under_logs_not_over_a_shipped_file(tmp_path, monkeypatch, capsys):
    """Without --out, synth writes logs/<scenario>_thm<T>.toml, and refuses to replace an
    existing file (the shipped ones included) without --force, before solving."""
    monkeypatch.setattr(paths, "LOGS", tmp_path / "logs")
    target = tmp_path / "logs" / "example1_thm4.toml"
    assert main(["synth", "--scenario", "example1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["out"] == str(target) and target.exists()
    before = target.read_bytes()
    assert main(["synth", "--scenario", "example1"]) == 2
    err = capsys.readouterr().err
    assert str(target) in err and "--force" in err and err.count("\n") == 1
    assert target.read_bytes() == before
    assert main(["synth", "--scenario", "example1", "--force"]) == 0
    shipped = paths.CONTROLLERS / "example2_thm4.toml"
    before = shipped.read_bytes()
    assert main(["synth", "--max-gain", "10", "--out", str(shipped)]) == 2
    assert "--force" in capsys.readouterr().err
    assert shipped.read_bytes() == before


@pytest.mark.parametrize("name", ["example2_cogging_design.toml", "example2_cogging_shaped.toml"])
def test_derived_files_carry_the_designs_gains(name):
    """The cogging controllers are example2_design.toml's gains with another network (their
    headers say so): regenerating the design regenerates their gains."""
    path = paths.CONTROLLERS / name
    assert "example2_design.toml" in path.read_text().split("[controller]")[0]
    design = tomllib.loads((paths.CONTROLLERS / "example2_design.toml").read_text())["gains"]
    assert tomllib.loads(path.read_text())["gains"] == design
