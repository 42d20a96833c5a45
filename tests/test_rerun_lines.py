"""Every row rerunnable: ablate, sweep and robustness give each episode's seed (as `run --seed`
takes it, JSON key episode_seeds) and a `run` line for the table's worst and best episode; that
line reproduces the episode's metrics."""

from __future__ import annotations

import json
import math
import shlex

from arm_testbed.cli import main
from arm_testbed.experiments.episode_lines import extremes
from arm_testbed.sim.montecarlo import episode_seeds


def _run(line: str, tmp_path, capsys) -> dict:
    argv = shlex.split(line)
    assert argv[:2] == ["arm-testbed", "run"], line
    capsys.readouterr()
    assert main([*argv[1:], "--json", "--no-mcap", "--no-rrd", "--no-figure", "--out",
                 str(tmp_path)]) == 0
    return json.loads(capsys.readouterr().out)


def test_ablation_rows_rerun_with_run(tmp_path, capsys):
    assert main(["ablate", "--rows", "network", "--episodes", "2", "--duration", "0.6",
                 "--seed", "5", "--workers", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["episode_seeds"] == episode_seeds(5, 2)
    assert out["settled_window_too_short"] is True
    episodes = [e for r in out["rows"] for e in r["per_episode"]]
    assert [e["seed"] for e in out["rows"][0]["per_episode"]] == out["episode_seeds"]
    worst, best = extremes(episodes)
    for e in (worst, best, *[e for e in episodes if "--leakage" in (e["run"] or "")][:1]):
        got = _run(e["run"], tmp_path, capsys)
        for k in ("x_rms", "x_final", "dob_err_rms", "nn_err_rms", "saturation_fraction"):
            assert got[k] == e[k], (e["run"], k)
    assert main(["ablate", "--rows", "network", "--episodes", "1", "--duration", "0.3",
                 "--workers", "1"]) == 0
    text = capsys.readouterr().out
    assert "worst episode:" in text and "best episode:" in text and "`arm-testbed run " in text
    assert "before the settled window starts at 10 s" in text  # the blank columns explained


def test_sweep_episodes_rerun_with_run(tmp_path, capsys):
    assert main(["sweep", "--episodes", "3", "--duration", "0.6", "--seed", "2", "--workers",
                 "1", "--out", str(tmp_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["episode_seeds"] == episode_seeds(2, 3)
    worst, best = extremes(out["per_episode"])
    for e in (worst, best):
        got = _run(e["run"], tmp_path, capsys)
        assert math.isclose(got["x_final"], e["x_final"], rel_tol=1e-12), e


def test_robustness_ideal_cells_rerun_with_run_and_short_horizon_warns(tmp_path, capsys):
    from arm_testbed.experiments.robustness import rerun_notes

    assert main(["robustness", "--episodes", "1", "--duration", "0.3", "--workers", "2",
                 "--out", str(tmp_path), "--json"]) == 0
    cap = capsys.readouterr()
    res = json.loads(cap.out)
    warn = [ln for ln in cap.err.splitlines() if "settled window" in ln]
    assert len(warn) == 1 and "warning" in warn[0]
    assert res["settled_window_too_short"] is True
    assert res["episode_seeds"] == episode_seeds(res["seed"], 1)
    notes = rerun_notes(res, "example2", None, 0.3)
    picked = [n for n in notes if "`arm-testbed run" in n]
    assert len(picked) == 2
    # every controller's ideal cell has the same seeds: each note names its controller and
    # seed ("worst ideal-cell episode: MPC, ideal, seed S ..."), and its run line gives that
    # cell's x_final
    ideal = {(r["controller"], e["seed"]): e["x_final"] for r in res["cells"]
             if r["imperfection"] == "ideal" for e in r["per_episode"]}
    for note in picked:
        controller = note.split(": ", 1)[1].split(",")[0]
        seed = int(note.split(" seed ")[1].split(" ")[0])
        got = _run(note.split("`")[1], tmp_path, capsys)
        assert got["x_final"] == ideal[(controller, seed)], note
