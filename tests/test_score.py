"""`arm-testbed score`: the scorecard's JSON and ranks, --resume, a stop by signal and bad input,
on a short test suite (tests/data/suite_test.toml: 2 cells x 2 seeds x 2 s, the scenario's
composite law and the PID plug-in, one missing cell)."""

from __future__ import annotations

import json
import signal
from pathlib import Path

from conftest import ROOT, cli

from arm_testbed.experiments.scorecard import compute, suite
from arm_testbed.sim.montecarlo import episode_seeds
from tests.phases import signal_at_phase

SUITE = ROOT / "tests" / "data" / "suite_test.toml"


def _suite_copy(tmp_path: Path, **replace: str) -> Path:
    """The test suite with lines replaced (``old=new``), beside its controllers folder."""
    text = SUITE.read_text()
    for old, new in replace.items():
        assert old in text
        text = text.replace(old, new)
    text = text.replace('plugins = "suite_controllers"',
                        f'plugins = "{(SUITE.parent / "suite_controllers").as_posix()}"')
    p = tmp_path / "suite.toml"
    p.write_text(text)
    return p


def test_json_keys_ranks_and_resume(tmp_path):
    res = tmp_path / "resume"
    args = ["score", "--suite", str(SUITE), "--resume", str(res), "--out", str(tmp_path),
            "--json"]
    first = cli(*args, "--all", "--doc", str(tmp_path / "doc" / "scorecard.md"))
    assert first.returncode == 0, first.stderr
    d = json.loads(first.stdout)
    for key in ("suite", "suite_version", "cells", "ranks", "episode_seeds"):
        assert key in d
    assert (d["suite"], d["suite_version"], d["partial"]) == ("test", 1, False)
    assert d["episode_seeds"] == episode_seeds(3, 2)
    cells = {c["name"]: c for c in d["cells"]}
    assert cells["later"]["status"] == "missing" and "not built yet" in cells["later"]["missing"]
    assert cells["nominal"]["status"] == "run"
    for cell, metrics in (("nominal", ("x_final", "saturation_fraction", "failed")),
                          ("offset", ("x_final", "failed"))):
        assert set(d["ranks"][cell]) == set(metrics)
        for m in metrics:
            order = d["ranks"][cell][m]["order"]
            means = {r["controller"]: cells[cell]["results"][r["controller"]]["stats"][m]["mean"]
                     for r in order}
            assert {r["controller"] for r in order} == {"composite", "pid"}
            a, b = order
            assert means[a["controller"]] <= means[b["controller"]]
            if means[a["controller"]] == means[b["controller"]]:  # a tie is stated
                assert a["rank"] == b["rank"] == 1 and a["tied_with"] == [b["controller"]]
            else:
                assert (a["rank"], b["rank"]) == (1, 2)
    st = cells["nominal"]["results"]["pid"]["stats"]["x_final"]
    assert st["n"] == 2 and st["min"] <= st["mean"] <= st["max"]
    assert "## later" in (tmp_path / "doc" / "scorecard.md").read_text()
    assert (tmp_path / "doc" / "scorecard.png").stat().st_size > 0
    stored = sorted(res.glob("*.json"))
    assert [p.name for p in stored] == ["nominal__composite.json", "nominal__pid.json",
                                        "offset__composite.json", "offset__pid.json"]
    mtimes = {p.name: p.stat().st_mtime_ns for p in stored}

    again = cli(*args, "--controller", "pid")  # every pair done: all resumed, none rewritten
    assert again.returncode == 0, again.stderr
    d2 = json.loads(again.stdout)
    assert sorted(d2["resumed"]) == [f"{c}/{k}" for c in ("nominal", "offset")
                                     for k in ("composite", "pid")]
    assert d2["computed"] == [] and d2["controller"] == "pid"
    assert {p.name: p.stat().st_mtime_ns for p in res.glob("*.json")} == mtimes
    assert d2["ranks"]["nominal"]["x_final"]["scored"]["controller"] == "pid"
    assert d2["cells"][0]["results"]["pid"]["stats"] == cells["nominal"]["results"]["pid"]["stats"]

    # a changed suite version is not resumed silently: one line naming the file and the field
    bumped = _suite_copy(tmp_path, **{"version = 1": "version = 2"})
    bad = cli("score", "--suite", str(bumped), "--resume", str(res), "--out", str(tmp_path),
              "--controller", "pid", "--name", "bumped")
    assert bad.returncode == 2, bad.stderr
    line = bad.stderr.strip().splitlines()[-1]
    assert "identity.suite_version" in line and str(res) in line and "Traceback" not in bad.stderr
    assert {p.name: p.stat().st_mtime_ns for p in res.glob("*.json")} == mtimes


def test_sigint_stops_with_a_partial_result(tmp_path):
    """SIGINT while the second pair's sweep runs: out within 1.5 s, the first pair in the
    partial JSON and in --resume, nothing else written."""
    longer = _suite_copy(tmp_path, **{"duration_s = 2.0": "duration_s = 60.0"})
    res = tmp_path / "resume"
    # the second pair's sweep is running 0.3 s after it is announced
    rc, elapsed, out, err = signal_at_phase(
        ["score", "--suite", str(longer), "--all", "--json", "--resume", str(res), "--out",
         str(tmp_path / "out"), "--doc", str(tmp_path / "doc.md")], "sweep episodes",
        signal.SIGINT, timeout=300, after_s=0.3, after_phase="score nominal / pid")
    assert rc == 130, err
    assert elapsed < 1.5, f"{elapsed:.2f} s from SIGINT to the exit"
    assert "Traceback" not in err and "partial" in err
    d = json.loads(out)
    assert d["partial"] is True and d["interrupted_by_signal"] == signal.SIGINT
    assert d["computed"] == ["nominal/composite"]
    assert [p.name for p in res.glob("*.json")] == ["nominal__composite.json"]
    assert not (tmp_path / "out").exists() and not (tmp_path / "doc.md").exists()


def test_bad_input_is_one_line_exit_2(tmp_path):
    bad_metric = _suite_copy(tmp_path, **{'metrics = ["x_final", "failed"]':
                                          'metrics = ["x_final", "speed"]'})
    r = cli("score", "--suite", str(bad_metric), "--controller", "pid")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().count("\n") == 0
    assert str(bad_metric) in r.stderr and "cells[1].metrics" in r.stderr and "speed" in r.stderr
    r = cli("score", "--suite", str(SUITE), "--controller", "nosuch")
    assert r.returncode == 2 and "--controller" in r.stderr and "nosuch" in r.stderr
    assert r.stderr.strip().count("\n") == 0
    r = cli("score", "--suite", "no_such_suite", "--all")
    assert r.returncode == 2 and "--suite" in r.stderr


def test_v1_suite_names_its_cells_and_controllers():
    """The shipped suite: versioned, the five regulation cells plus the two missing ones, and
    every plug-in TOML of controllers/ (but the mode-blind ADRC variant) joins the built-ins."""
    s = suite.load("v1")
    assert s.version >= 1 and s.episodes == 8
    names = [c.name for c in s.cells]
    assert names[:5] == ["regulation_nominal", "regulation_realistic", "cogging",
                         "payload_offset", "stochastic_load"]
    assert {c.scenario for c in s.runnable()} >= {"example2", "example2_realistic",
                                                  "example2_cogging", "example2_offset",
                                                  "example2_uncertain"}
    ctrl = [e.name for e in s.controllers]
    assert ctrl[:2] == ["composite", "DOBC"] and {"adrc", "lqr", "pid", "smc"} <= set(ctrl)
    assert "adrc_nominal" not in ctrl
    entry, shipped = compute.scored_entry(s, "controllers/pid.toml")
    assert shipped and entry.name == "pid"


def test_rank_ties():
    order = compute.rank({"a": 2.0, "b": 1.0, "c": 2.0, "d": None})
    assert [(r["controller"], r["rank"]) for r in order] == [("b", 1), ("a", 2), ("c", 2),
                                                             ("d", 4)]
    assert order[1]["tied_with"] == ["c"]


def test_a_tracking_cell_scores_track_err_rms(tmp_path):
    """A cell on the tracking scenario reports track_err_rms per seed (the sweep's per-episode
    RMS of x1 − r); v1's tracking cell reports it instead of x_final."""
    p = _suite_copy(tmp_path, **{
        'scenario = "example2_not_yet"\nmetrics = ["x_final"]\nmissing_reason = "not built yet"':
        'scenario = "example2_tracking"\nmetrics = ["track_err_rms", "failed"]'})
    s = suite.load(p)
    cell = next(c for c in s.runnable() if c.name == "later")
    pr = compute.run_pair(s, cell, s.entry("composite"), compute.Options(episodes=2))
    assert pr.status == "done" and set(pr.per_episode) == {"track_err_rms", "failed"}
    per = pr.per_episode["track_err_rms"]
    assert len(per) == 2 and all(v is not None and 0 < v < 0.1 for v in per)
    assert pr.stats["track_err_rms"]["n"] == 2
    v1 = {c.name: c for c in suite.load("v1").cells}["tracking_limits"]
    assert v1.metrics == ("track_err_rms", "saturation_fraction", "failed") and v1.missing is None


def test_a_limits_cell_reports_the_limit_metrics_beside_its_ranked_ones(tmp_path):
    """``report``: the joint-limit metrics of the sweep's episodes (their statistics, per seed)
    beside the ranked metrics, with no rank; v1's tracking_limits cell reports them and ranks
    what it ranked before (version 1 kept); a metric both ranked and reported is refused."""
    lim = ["limit_violations", "limit_violation_max_rad", "time_at_limit_s"]
    p = _suite_copy(tmp_path, **{
        'scenario = "example2_not_yet"\nmetrics = ["x_final"]\nmissing_reason = "not built yet"':
        'scenario = "example2_tracking"\nmetrics = ["track_err_rms"]\nreport = '
        + json.dumps(lim)})
    s = suite.load(p)
    cell = next(c for c in s.runnable() if c.name == "later")
    assert cell.metrics == ("track_err_rms",) and cell.report == tuple(lim)
    pr = compute.run_pair(s, cell, s.entry("composite"), compute.Options(episodes=2))
    assert pr.status == "done" and set(pr.per_episode) == {"track_err_rms", *lim}
    assert pr.per_episode["limit_violations"] == [0, 0]  # ±0.6 rad moves, range ±1.2 rad
    assert pr.stats["time_at_limit_s"] == {"mean": 0.0, "std": 0.0, "min": 0.0, "max": 0.0,
                                           "n": 2}
    assert pr.identity["reported"] == lim
    other = next(c for c in s.runnable() if c.name == "nominal")
    ident = compute.run_pair(s, other, s.entry("composite"), compute.Options(episodes=2)).identity
    assert "reported" not in ident  # a cell without `report` keeps its stored pairs' identity
    ranks = compute.ranks_of(s, {(cell.name, "composite"): pr}, [s.entry("composite")], None)
    assert set(ranks["later"]) == {"track_err_rms"}
    from arm_testbed.experiments.scorecard import render

    card = compute.Scorecard(s, None, [s.entry("composite")], [1, 2], 2,
                             {(cell.name, "composite"): pr}, ranks, False, None, 0.0)
    md = render.markdown(card)
    assert "`limit_violations` (reported, not ranked)" in md
    row = next(r for r in render.to_json(card)["cells"] if r["name"] == "later")
    assert row["reported"] == lim and row["metrics"] == ["track_err_rms"]
    v1 = {c.name: c for c in suite.load("v1").cells}
    assert suite.load("v1").version == 1 and v1["tracking_limits"].report == tuple(lim)
    assert v1["tracking_limits"].metrics == ("track_err_rms", "saturation_fraction", "failed")
    assert all(not c.report for n, c in v1.items() if n != "tracking_limits")
    bad = _suite_copy(tmp_path, **{'metrics = ["x_final", "failed"]':
                                   'metrics = ["x_final", "failed"]\nreport = ["failed"]'})
    r = cli("score", "--suite", str(bad), "--controller", "composite", "--out", str(tmp_path))
    assert r.returncode == 2 and "report" in r.stderr and "Traceback" not in r.stderr
