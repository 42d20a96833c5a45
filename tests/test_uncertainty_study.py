"""The uncertainty study (`robustness --only load_std,payload_mismatch`): its cells run on the
same seeds per row, draw the same plants per row, give a containment fraction in [0, 1] and a
`run` line that reproduces an episode; bad levels are one line and exit 2."""

from __future__ import annotations

import json
import shlex

import pytest

from tests.conftest import cli


def test_uncertainty_cells_run_on_the_same_seeds_and_plants_per_row(tmp_path):
    p = cli("robustness", "--only", "load_std,payload_mismatch", "--controllers",
            "composite,DOBC,ADRC,SMC", "--episodes", "2", "--duration", "3", "--workers", "2",
            "--json", "--out", str(tmp_path), timeout=600)
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    assert res["complete"] and len(res["seeds"]) == 2
    assert [i["name"] for i in res["imperfections"]] == ["load_std", "payload_mismatch"]
    assert res["imperfections"][0]["levels"] == [0.0, 0.1, 0.2, 0.4]
    assert res["imperfections"][1]["levels"] == [0.0, 0.1, 0.3, 0.5]
    assert res["controllers"] == ["composite", "DOBC", "ADRC", "SMC"]
    assert len(res["cells"]) == len(res["controllers"]) * 7
    draws: dict[float, list] = {}
    ideal = {c["controller"]: c for c in res["cells"] if c["imperfection"] == "ideal"}
    for c in res["cells"]:
        assert [e["seed"] for e in c["per_episode"]] == res["seeds"]  # the same seeds per row
        assert c["failures"] == 0
        f = c["inside_certified_fraction"]  # the composite design's set, for every law
        assert f is not None and 0.0 <= f <= 1.0
        assert all(isinstance(e["inside_certified"], bool) for e in c["per_episode"])
        xf = c["x_final"]
        assert xf["min"] <= xf["mean"] <= xf["max"] and xf["std"] >= 0
        if c["imperfection"] == "payload_mismatch":
            got = [e["randomized"]["payload_mass_kg"] for e in c["per_episode"]]
            draws.setdefault(c["level"], []).append(got)
        else:
            assert all("randomized" not in e for e in c["per_episode"])
        if c["imperfection"] == "load_std":  # the load reaches the arm
            assert c["x_final"]["mean"] != ideal[c["controller"]]["x_final"]["mean"]
    for rows in draws.values():
        assert len(rows) == len(res["controllers"])
        assert all(r == rows[0] for r in rows)  # every controller met the same plants
        assert rows[0][0] != rows[0][1]  # each episode its own plant
    assert res["png"] and (tmp_path / "robustness_example2_seed1_n2.png").stat().st_size > 10_000


def test_a_cells_run_line_reproduces_its_episode(tmp_path):
    p = cli("robustness", "--only", "payload_mismatch", "--levels", "0.4", "--controllers",
            "composite", "--episodes", "2", "--duration", "3", "--workers", "2",
            "--out", str(tmp_path), timeout=600)
    assert p.returncode == 0, p.stderr
    assert "| payload_mismatch | 0.4 | composite |" in p.stdout
    line = next(ln for ln in p.stdout.splitlines()
                if ln.startswith("worst: composite, payload_mismatch 0.4"))
    x_final = float(line.split("(x_final ")[1].split(")")[0])
    argv = shlex.split(line.split("`")[1])[1:]  # drop "arm-testbed"
    r = cli(*argv, "--json", "--out", str(tmp_path), "--no-mcap", "--no-rrd", "--no-figure")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert f"{out['x_final']:.3g}" == f"{x_final:.3g}"
    assert out["randomized"]["payload_mass_kg"]["drawn"] != out["randomized"][
        "payload_mass_kg"]["design"]


@pytest.mark.parametrize("args, flag", [
    (["--only", "load_std", "--levels", "-0.1"], "--levels"),
    (["--only", "load_std", "--levels", "0.2,0.1"], "--levels"),
    (["--only", "payload_mismatch", "--levels", "1.5"], "--levels"),
    (["--only", "payload_mismatch", "--levels", "0.1,x"], "--levels"),
    (["--only", "load_std,payload_mismatch", "--levels", "0.1"], "--levels"),
    (["--levels", "0.1"], "--levels"),
    (["--only", "load_torque"], "--only"),
    (["--only", "load_std", "--controllers", "composite,NMPC"], "--controllers"),
], ids=["negative-std", "decreasing", "fraction-over-1", "not-a-number", "two-names",
        "no-only", "unknown-name", "unknown-controller"])
def test_bad_level_input_is_one_line_and_exit_2(tmp_path, args, flag):
    p = cli("robustness", *args, "--episodes", "1", "--duration", "1", "--out", str(tmp_path))
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and flag in lines[0] and "Traceback" not in p.stderr
    assert not list(tmp_path.iterdir())  # nothing written
