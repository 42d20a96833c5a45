"""Controller plug-ins (issue 14): a file written from the README runs through run, sweep,
ablate, replay (--verify), figures and view; faults stop the episode with controller_error;
bad files are one line, exit 2; the Python API gives `run --json`'s metrics; the built-in law
through the plug-in path is bit-identical to its compiled path; the baselines' observers work."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, write

import arm_testbed as at
from arm_testbed.cli import main
from arm_testbed.control.law import CompositeController
from arm_testbed.control.params import load_controller
from arm_testbed.sim.episode import run_episode
from arm_testbed.sim.metrics import METRIC_KEYS
from arm_testbed.telemetry.mcap_read import read_log
from arm_testbed.telemetry.rerun_log import rerun_binary

PD = "examples/pd_controller.py:PD"
PD_PARAMS = "examples/pd.toml"


def cli_json(capsys, *args: str) -> tuple[int, dict | None, str]:
    rc = main(list(args))
    cap = capsys.readouterr()
    return rc, (json.loads(cap.out) if cap.out.strip() else None), cap.err


def cli_json_text(capsys, *args: str) -> tuple[int, str, str]:
    rc = main(list(args))
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


# -- the README's controller through every command ----------------------------------------------
@pytest.fixture(scope="module")
def pd_run(tmp_path_factory):
    """`run` of the README's PD plug-in (1.2 s), its files and its JSON."""
    out = tmp_path_factory.mktemp("pd")
    rc = main(["run", "--controller", PD, "--controller-params", PD_PARAMS, "--duration", "1.2",
               "--seed", "3", "--out", str(out), "--name", "pd", "--json"])
    return rc, out


def test_run_writes_a_complete_log(pd_run, capsys):
    rc, out = pd_run
    assert rc == 0
    log = read_log(out / "pd.mcap")
    assert log.complete, log.problems
    assert log.ticks == 1200
    assert log.summary["kind"] == "plugin" and log.summary["status"] == "ok"
    assert log.summary["plugin"]["spec"] == PD
    rec = log.record["controller_plugin"]
    import hashlib

    assert rec["sha256"] == hashlib.sha256((ROOT / "examples/pd_controller.py").read_bytes()
                                           ).hexdigest()
    assert rec["kwargs"]["kp"] == 8.0
    # signals() on a topic of its own, equal to the recorded command (the PD's u_pd is u)
    assert log.topic_counts["/controller/signals"] == 1200
    assert bits(log.columns["signals/u_pd"]).tolist() == bits(log.columns["u"]).tolist()
    assert (out / "pd.rrd").stat().st_size > 0 and (out / "pd.png").exists()


def test_rrd_has_the_signals_series(pd_run):
    _, out = pd_run
    printed = subprocess.run([*rerun_binary(), "rrd", "print", str(out / "pd.rrd")],
                             capture_output=True, text=True, timeout=120)
    assert printed.returncode == 0, printed.stderr
    rows = sum(int(m.group(1)) for m in re.finditer(
        r"with (\d+) rows \([^)]*\) - /signals/controller/u_pd - data columns", printed.stdout))
    assert rows == 1200  # one row per control tick


def test_replay_and_verify_need_the_plugin_named(pd_run, capsys):
    _, out = pd_run
    log = str(out / "pd.mcap")
    rc, s, _ = cli_json(capsys, "replay", log, "--json")
    assert rc == 0 and s["metrics_match_run"] is True and s["kind"] == "plugin"
    # nothing compared: "not verified" (exit 2), with the reason and the flag to add
    rc, s, err = cli_json(capsys, "replay", log, "--verify", "--json")
    assert rc == 2 and s["verify"]["identical"] is False
    assert s["verify"]["outcome"] == "not_verified" and s["verify"]["compared_ticks"] == 0
    assert "give --controller" in s["verify"]["first_difference"]["problem"]  # never imported
    assert s["verify"]["flag"] == f"--controller {PD}"
    assert "NOT VERIFIED" in err and f"add --controller {PD}" in err and "DIFFERENT" not in err
    rc, text, err = cli_json_text(capsys, "replay", log, "--verify")
    assert rc == 2 and "verify: NOT VERIFIED" in text and "DIFFERENT" not in text
    rc, s, _ = cli_json(capsys, "replay", log, "--verify", "--controller", PD, "--json")
    assert rc == 0 and s["verify"] == {"identical": True, "compared_ticks": 1200,
                                       "first_difference": None, "outcome": "identical",
                                       "resimulated_ticks": 1200}


def test_verify_refuses_a_changed_file(tmp_path, capsys):
    src = shutil.copy(ROOT / "examples/pd_controller.py", tmp_path / "pd.py")
    spec = f"{src}:PD"
    rc = main(["run", "--controller", spec, "--duration", "0.3", "--out", str(tmp_path),
               "--name", "a", "--json", "--no-rrd", "--no-figure"])
    capsys.readouterr()
    assert rc == 0
    # a plug-in outside the project: the log names its file by name and SHA-256, no path
    log = read_log(tmp_path / "a.mcap")
    sha = log.record["controller_plugin"]["sha256"]
    assert log.record["controller_plugin"]["spec"] == "pd.py:PD"
    assert log.record["controller_plugin"]["source_path"] == f"pd.py (sha256 {sha})"
    assert log.run_info["plugin"]["spec"] == "pd.py:PD"
    texts = json.dumps([log.record, log.run_info, log.summary, log.logs])
    assert str(tmp_path) not in texts and str(tmp_path.resolve()) not in texts
    Path(src).write_text(Path(src).read_text().replace("self.kp, self.kd = kp, kd",
                                                       "self.kp, self.kd = 2 * kp, kd"))
    rc, s, _ = cli_json(capsys, "replay", str(tmp_path / "a.mcap"), "--verify", "--controller",
                        spec, "--json")
    assert rc == 2 and "differs from the logged" in s["verify"]["first_difference"]["problem"]
    assert s["verify"]["outcome"] == "not_verified" and "--controller" in s["verify"]["flag"]


def test_figures_and_view(pd_run, capsys):
    _, out = pd_run
    rc, s, _ = cli_json(capsys, "figures", str(out / "pd.mcap"), "--out", str(out / "fig"),
                        "--json")
    assert rc == 0 and Path(s["png"]).stat().st_size > 0
    rc = main(["view", str(out / "pd.rrd"), "--dry-run"])
    assert rc == 0 and str(out / "pd.rrd") in capsys.readouterr().out


def test_sweep_runs_a_plugin_episode_by_episode(capsys, tmp_path):
    args = ("sweep", "--controller", PD, "--controller-params", PD_PARAMS, "--episodes", "2",
            "--duration", "0.4", "--workers", "1", "--out", str(tmp_path), "--json")
    rc, s, _ = cli_json(capsys, *args)
    assert rc == 0 and s["engine"] == "episodes" and s["episodes"] == 2
    assert s["gain_verdict"] == "not_applicable" and s["plugin"]["spec"] == PD
    for key in ("ms_bound", "x_final_p95", "saturation_fraction_mean", "l2_gain_p95", "failures"):
        assert key in s  # the statistics of the built-in law's sweep, same form
    assert s["design_gamma"] is None
    assert s["left_certified_fraction"] is None and s["certified_levels"] is None  # no certificate
    # the same seeds, episode by episode: run --seed of the first episode seed gives its x_final
    rc, again, _ = cli_json(capsys, *args[:-1], "--name", "again", "--json")
    assert again["x_final_quantiles"] == s["x_final_quantiles"]


def test_ablate_has_baseline_rows_and_the_plugin_row(capsys):
    rc, s, _ = cli_json(capsys, "ablate", "--controller", PD, "--controller-params", PD_PARAMS,
                        "--episodes", "1", "--duration", "0.3", "--workers", "1", "--json")
    assert rc == 0
    rows = {r["row"]: r for r in s["rows"]}
    assert f"plug-in {PD}" in rows and rows[f"plug-in {PD}"]["failures"] == 0
    for label in ("linear ADRC, b0 = 1/J_i (mode used)",
                  "linear ADRC, b0 = 1/J_nominal (mode unused)", "sliding mode, boundary layer",
                  "designed: composite, observer fed sat(u), sigma-law"):
        assert rows[label]["failures"] == 0 and np.isfinite(rows[label]["x_rms"])


# -- faults: controller_error, exit 3, the log complete -----------------------------------------
FAULTS = {
    "raises": ("raise RuntimeError('boom at ' + str(round(t, 3)))", "RuntimeError: boom at 0.25"),
    "nan": ("return float('nan')", "step() returned nan"),
    "string": ("return 'left'", "not a finite number"),
}


@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_faulty_plugin_stops_with_controller_error(fault, tmp_path, capsys):
    body, message = FAULTS[fault]
    src = write(tmp_path, "bad.py", f"""
        class Bad:
            period_s = 0.001

            def reset(self, x0, mode):
                pass

            def step(self, t, x, mode):
                if t >= 0.25:
                    {body}
                return 0.0
        """)
    rc, s, err = cli_json(capsys, "run", "--controller", f"{src}:Bad", "--duration", "1",
                          "--out", str(tmp_path), "--name", "bad", "--json", "--no-figure")
    assert rc == 3
    assert s["status"] == "controller_error" and s["stop_time_s"] == pytest.approx(0.25)
    log = read_log(tmp_path / "bad.mcap")
    assert log.complete, log.problems  # closed normally, with its summary
    assert log.ticks == 250 and log.stop["reason"] == "controller_error"
    assert message in log.stop["detail"]
    assert any(message in text for _, _, text in log.logs)  # and in the /run/log topic


BAD_FILES = {
    "missing file": ("nowhere/none.py:PD", None, "controller file not found"),
    "syntax error": ("{d}/syn.py:PD", "def broken(:\n", "cannot import (SyntaxError"),
    "import error": ("{d}/imp.py:PD", "import no_such_module_xyz\n", "ModuleNotFoundError"),
    "no class": ("{d}/nocls.py:Missing", "class PD:\n    period_s = 0.001\n",
                 "no such class"),
    "no step": ("{d}/nostep.py:PD", "class PD:\n    period_s = 0.001\n"
                "    def reset(self, x0, mode):\n        pass\n", "has no method step()"),
    "bad period": ("{d}/per.py:PD", "class PD:\n    period_s = 0.0007\n"
                   "    def reset(self, x0, mode):\n        pass\n"
                   "    def step(self, t, x, mode):\n        return 0.0\n",
                   "not an integer multiple of the physics step"),
    "missing module": ("no_such_pkg_xyz.mod:PD", None, "cannot import module"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_plugin_is_one_line_exit_2(case, tmp_path, capsys):
    spec, text, message = BAD_FILES[case]
    spec = spec.format(d=tmp_path)
    if text is not None:
        (tmp_path / spec.split(":")[0].split("/")[-1]).write_text(text)
    rc = main(["run", "--controller", spec, "--duration", "0.1", "--out", str(tmp_path)])
    cap = capsys.readouterr()
    assert rc == 2, cap.err
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0]
    assert not list(tmp_path.glob("*.mcap*"))  # nothing written


def test_bad_plugin_through_the_real_cli_has_no_traceback(tmp_path):
    (tmp_path / "syn.py").write_text("def broken(:\n")
    p = subprocess.run([sys.executable, "-m", "arm_testbed.cli", "run", "--controller",
                        f"{tmp_path}/syn.py:PD", "--duration", "0.1", "--out", str(tmp_path)],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and "syn.py" in p.stderr


def test_bad_params_name_the_params_file(tmp_path, capsys):
    params = write(tmp_path, "p.toml", "[params]\nkp = 1.0\nno_such_argument = 2\n")
    rc = main(["run", "--controller", PD, "--controller-params", str(params), "--duration", "0.1",
               "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2 and str(params) in err and "unexpected keyword argument" in err
    rc = main(["run", "--controller", PD, "--kind", "dobc", "--duration", "0.1"])
    assert rc == 2 and "--kind" in capsys.readouterr().err  # built-in-law flags are refused


# -- the API -------------------------------------------------------------------------------------
def test_api_metrics_equal_run_json(tmp_path, capsys, example2):
    rc, s, _ = cli_json(capsys, "run", "--controller", PD, "--controller-params", PD_PARAMS,
                        "--duration", "0.8", "--seed", "5", "--out", str(tmp_path), "--name",
                        "cli", "--json", "--no-figure")
    res = at.simulate(example2, PD, controller_params=PD_PARAMS, seed=5, duration_s=0.8,
                      out=tmp_path, name="api")
    assert rc == 0 and res.status == "ok"
    assert res.metrics == {k: s[k] for k in METRIC_KEYS}
    assert res.columns["x"].shape == (800, 2) and res.columns["u"].shape == (800,)
    assert res.mcap == tmp_path / "api.mcap" and res.rrd == tmp_path / "api.rrd"
    assert {k for k in s if k not in ("wall_s", "realtime_factor", "mcap", "rrd")} <= set(res.summary)


def test_api_takes_a_ready_object_and_sweeps_it(example2):
    import importlib.util

    spec = importlib.util.spec_from_file_location("pd_example", ROOT / "examples/pd_controller.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    res = at.simulate(example2, mod.PD(kp=8.0, kd=6.0), seed=2, duration_s=0.5)
    again = at.simulate(example2, PD, seed=2, duration_s=0.5)  # the same class and arguments
    assert bits(res.columns["x"]).tolist() == bits(again.columns["x"]).tolist()
    stats = at.sweep(example2, mod.PD(), episodes=2, seed=1, duration_s=0.3)
    assert stats["episodes"] == 2 and stats["engine"] == "episodes"
    assert len(stats["ms_mean"]) == len(stats["t_grid"]) == 30


def test_builtin_law_through_the_plugin_path_is_bit_identical(example2):
    """The composite law as a protocol object (reset/step from Python) gives the very states and
    commands of its compiled fast path."""
    params = load_controller(example2.controller_path, example2.system, example2.physics_dt_s)
    fast = run_episode(example2, params, seed=4, duration_s=1.0, keep_columns=True)
    slow = run_episode(example2, CompositeController(params, example2.system), seed=4,
                       duration_s=1.0, keep_columns=True)
    for col in ("x", "u", "sat_u", "mode"):
        assert np.array_equal(fast.columns[col], slow.columns[col]), col
    assert np.array_equal(fast.columns["d0_hat"], slow.columns["signals/d0_hat"])
    assert np.array_equal(fast.columns["nn"], slow.columns["signals/nn"])


# -- the baselines -------------------------------------------------------------------------------
@pytest.mark.parametrize("toml", ["adrc.toml", "adrc_nominal.toml", "smc.toml"])
def test_shipped_baselines_run(toml, example2):
    res = at.simulate(example2, ROOT / "controllers" / toml, seed=1, duration_s=2.0)
    assert res.status == "ok"
    x = res.columns["x"]
    assert np.linalg.norm(x[-1]) < np.linalg.norm(x[0])  # heading back to the origin
    if toml.startswith("adrc"):  # the ESO tracks the measured angle and the rate it infers
        tail = slice(1000, None)
        assert np.max(np.abs(res.columns["signals/eso_x1"][tail] - x[tail, 0])) < 1e-3
        assert np.max(np.abs(res.columns["signals/eso_x2"][tail] - x[tail, 1])) < 2e-2


def test_examples_compare_script_prints_both(tmp_path):
    p = subprocess.run([sys.executable, "examples/compare.py", "--seeds", "2", "--duration",
                        "0.5"], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "composite law" in p.stdout and "PD plug-in" in p.stdout
    assert p.stdout.count("| 0/2 |") == 2


def test_the_readme_controller_runs_as_written(tmp_path, capsys):
    """The class in the README's 'Writing a controller' section, copied verbatim, is a plug-in."""
    text = (ROOT / "README.md").read_text()
    section = text.split("## Writing a controller", 1)[1]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    src = tmp_path / "readme_pd.py"
    src.write_text(code)
    params = write(tmp_path, "p.toml", "[params]\nkp = 8.0\nkd = 6.0\n"
                   "payload_torque_Nm = [0.98, 0.392, 0.588]\n")
    rc, s, _ = cli_json(capsys, "run", "--controller", f"{src}:PD", "--controller-params",
                        str(params), "--duration", "0.3", "--out", str(tmp_path), "--name", "r",
                        "--json", "--no-figure")
    assert rc == 0 and s["status"] == "ok" and (tmp_path / "r.rrd").stat().st_size > 0
    rc, v, _ = cli_json(capsys, "replay", str(tmp_path / "r.mcap"), "--verify", "--controller",
                        f"{src}:PD", "--json")
    assert rc == 0 and v["verify"]["identical"]


def test_sweep_unit_ships_the_plugin_as_content(tmp_path, example2):
    """A sweep's work unit carries the plug-in (spec, arguments, the file's bytes and SHA-256):
    rebuilt from the spec's content alone (as on a worker or a Dask cluster) it gives the
    numbers of the unit run on the client's objects."""
    from arm_testbed.control.plugin import load_plugin
    from arm_testbed.sim import montecarlo

    src = shutil.copy(ROOT / "examples/pd_controller.py", tmp_path / "pd_unit.py")
    spec = load_plugin(f"{src}:PD", ROOT / PD_PARAMS, physics_dt_s=example2.physics_dt_s)
    sw = montecarlo.make_spec(example2, spec, {}, episodes=2, seed=3, duration_s=0.3,
                              engine="episodes")
    assert sw.plugin and spec.sha256.encode() in sw.plugin
    here = montecarlo.run_unit_on(example2, spec, sw, 0)
    Path(src).unlink()  # the worker needs nothing from this filesystem
    there = montecarlo.run_unit(sw, 0)
    assert there.done == here.done == 2
    assert np.array_equal(there.sum_x2, here.sum_x2) and there.x_final == here.x_final
    assert there.l2_gain == here.l2_gain
