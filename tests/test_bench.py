"""`arm-testbed bench --quick --json`: structure of the report only (no timed assertions: the
machines are shared and noisy, the bench reports ratios and whether targets are met)."""

from __future__ import annotations

import contextlib
import io
import json
import math
import statistics

import numpy as np
import pytest

from arm_testbed import cli
from arm_testbed.experiments import bench
from arm_testbed.experiments.bench.random_problems import random_system


def _finite_positive(x) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) and x > 0


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = cli.main(["bench", "--quick", "--json", "--out", str(out)])
    assert rc == 0
    lines = buf.getvalue().strip().splitlines()
    assert len(lines) == 1  # one JSON object, nothing else on stdout
    data = json.loads(lines[0])
    assert json.loads(out.read_text()) == data
    return data


def test_every_row_present(report):
    assert report["quick"] is True
    for key in bench.KEYS:
        row = report[key]
        assert "error" not in row, row
        assert isinstance(row["met"], bool)
        assert _finite_positive(row["ratio"]), (key, row["ratio"])
        assert _finite_positive(row["target"]), (key, row["target"])
        assert row["measured"] and row["baseline"] and row["target_text"]
    m = report["machine"]
    assert m["cores"] >= 1 and m["cpu"] and m["mujoco"] and m["integrator"].startswith("mjINT_")
    from arm_testbed.platform_fingerprint import fingerprint

    assert report["platform"] == fingerprint()  # CPU, ISA features, OS, libc, BLAS, versions


def test_episode_rows_consistent(report):
    p = report["episode_vs_physics"]
    for k in ("episode_wall_s", "episode_total_s", "bare_physics_s", "realtime_factor"):
        assert _finite_positive(p[k]), k
    assert p["physics_steps"] == round(p["episode_s"] / report["machine"]["physics_dt_s"])
    assert p["ratio"] == pytest.approx(p["episode_wall_s"] / p["bare_physics_s"])
    assert p["realtime_factor"] == pytest.approx(p["episode_s"] / p["episode_wall_s"])
    assert p["ratio_no_telemetry"] == pytest.approx(p["episode_no_telemetry_wall_s"]
                                                    / p["bare_physics_s"])
    assert p["met"] == (p["ratio"] <= p["target"] == 3.0
                        and p["ratio_no_telemetry"] <= p["target_no_telemetry"] == 1.5)

    o = report["episode_vs_ode"]
    for k in ("ode_wall_s", "mujoco_wall_s", "mujoco_telemetry_wall_s"):
        assert _finite_positive(o[k]), k
    assert o["ode_status"] == "ok"
    assert o["ratio"] == pytest.approx(o["mujoco_telemetry_wall_s"] / o["ode_wall_s"])
    assert o["met"] == (o["ratio"] <= 1.0)

    t = report["telemetry_overhead"]
    for k in ("with_total_s", "without_total_s", "with_wall_s", "without_wall_s"):
        assert _finite_positive(t[k]), k
    assert t["ratio"] == pytest.approx(t["with_total_s"] / t["without_total_s"])
    assert t["overhead"] == pytest.approx(t["ratio"] - 1.0)
    assert t["met"] == (t["overhead"] <= 0.15)
    assert t["mcap_bytes"] > 0 and t["rrd_bytes"] > 0


def test_montecarlo_rows_consistent(report):
    r = report["montecarlo_vs_rollout"]
    z = report["sizes"]
    assert r["episodes"] == z["sweep_episodes"]
    steps_per_episode = round(z["sweep_s"] / report["machine"]["physics_dt_s"])
    assert r["arm_steps"] >= r["episodes"] * steps_per_episode  # plus the L2-gain episodes
    for k in ("sweep_wall_s", "rollout_s", "rollout_us_per_arm_step", "sweep_us_per_arm_step"):
        assert _finite_positive(r[k]), k
    assert r["ratio"] == pytest.approx(r["sweep_wall_s"] / r["rollout_s"])
    assert r["rollout_s"] == pytest.approx(r["rollout_us_per_arm_step"] * 1e-6 * r["arm_steps"])
    assert r["met"] == (r["ratio"] <= 1.0)

    s = report["montecarlo_vs_serial"]
    for k in ("serial_equivalent_s", "serial_timed_s", "serial_per_episode_s", "speedup"):
        assert _finite_positive(s[k]), k
    assert s["serial_episodes_timed"] == z["serial_episodes"]
    assert s["sweep_wall_s"] == r["sweep_wall_s"]  # one sweep serves both rows
    assert s["ratio"] == pytest.approx(s["serial_equivalent_s"] / s["sweep_wall_s"])
    assert s["met"] == (s["speedup"] >= 10.0)


def test_thread_scaling_row_consistent(report):
    r = report["sweep_thread_scaling"]
    assert r["identical_results"] is True  # the threads change the time, never the numbers
    assert r["ratio"] == pytest.approx(r["one_thread_s"] / r["two_threads_s"])
    assert r["met"] == (r["ratio"] >= 1.8)
    assert _finite_positive(r["two_threads_cpu_per_wall"])


def test_physics_floor_rows_consistent(report):
    f = report["sweep_physics_floor"]
    for k in ("engine_us_per_tick", "kernel_us_per_tick", "bare_mj_step_us_per_tick",
              "rollout_us_per_tick"):
        assert _finite_positive(f[k]), k
    assert f["ratio"] == pytest.approx(f["engine_us_per_tick"] / f["bare_mj_step_us_per_tick"])
    left = f["left_us_per_tick"]
    assert left["total"] == pytest.approx(left["law_inputs_row"] + left["draws_stats_bookkeeping"])
    assert left["total"] == pytest.approx(f["engine_us_per_tick"] - f["bare_mj_step_us_per_tick"])
    p = report["physics_thread_scaling"]
    assert p["ratio"] == pytest.approx(p["one_thread_s"] / p["two_threads_s"])
    assert p["met"] == (p["ratio"] >= 1.8)


def test_long_run_memory_row_consistent(report):
    r = report["memory_long_run"]
    assert r["long"]["mcap_valid"] and r["short"]["mcap_valid"]
    assert r["long"]["duration_s"] == report["sizes"]["long_run_s"]
    assert r["ratio"] == pytest.approx(r["peak_rss_mb"] / 500.0)
    assert r["met"] == (r["peak_rss_mb"] <= 500.0)


def test_replay_memory_row_consistent(report):
    r = report["memory_replay"]
    assert r["long"]["duration_s"] == report["sizes"]["replay_long_s"]
    assert r["short"]["duration_s"] == report["sizes"]["replay_short_s"]
    for mode in ("replay", "verify"):
        assert _finite_positive(r["short"][f"{mode}_peak_mb"])
        assert r["growth"][mode] == pytest.approx(r["long"][f"{mode}_peak_mb"]
                                                  / r["short"][f"{mode}_peak_mb"])
    assert r["ratio"] == max(r["growth"].values()) and r["met"] == (r["ratio"] <= 1.3)


def test_replay_vs_run_row_consistent(report):
    r = report["replay_vs_run"]
    assert r["episode_s"] == report["sizes"]["episode_s"]
    assert _finite_positive(r["run_s"]) and _finite_positive(r["replay_s"])
    assert r["ratio"] == pytest.approx(r["replay_s"] / r["run_s"])
    assert r["met"] == (r["ratio"] <= 1.0)


def test_memory_row_consistent(report):
    m = report["memory"]
    assert _finite_positive(m["peak_rss_small_mb"]) and _finite_positive(m["peak_rss_big_mb"])
    assert m["ratio"] == pytest.approx(m["peak_rss_big_mb"] / m["peak_rss_small_mb"])
    assert m["met"] == (m["ratio"] <= 1.5)
    assert m["episodes_big"] > m["episodes_small"]


def test_synth_rows_consistent(report):
    s = report["synth_scaling"]
    z = report["sizes"]
    assert [(c["s"], c["n"]) for c in s["cells"]] == [(a, b) for a in z["synth_modes"]
                                                      for b in z["synth_states"]]
    for c in [*s["cells"], {"time_ratio": None, **s["arm"]}]:
        for sv in ("clarabel", "scs"):
            assert _finite_positive(c[sv]["seconds"])
            assert c[sv]["certified"], (c, sv)  # the random problems are built feasible
            assert _finite_positive(c[sv]["worst_margin"])
        if c["time_ratio"] is not None:
            assert c["time_ratio"] == pytest.approx(c["clarabel"]["seconds"] / c["scs"]["seconds"])
    three = [s["arm"]["clarabel"]["seconds"]] + [c["clarabel"]["seconds"] for c in s["cells"]
                                                 if c["s"] == 3]
    assert s["three_mode_max_s"] == pytest.approx(max(three))
    assert s["met"] == (s["three_mode_max_s"] <= 0.5)


def test_markdown_table_has_every_row(report):
    text = bench.markdown(report)
    for key in bench.KEYS:
        assert f"| `{key}` |" in text
    assert "| arm | 2 |" in text


def test_random_systems_reproducible_and_valid():
    a = random_system(4, 3, np.random.default_rng([7, 4, 3]))
    b = random_system(4, 3, np.random.default_rng([7, 4, 3]))
    assert a.s == 4 and a.n == 3 and a.r == 2
    assert np.array_equal(a.rates.known, b.rates.known, equal_nan=True)
    assert a.rates.admits(a.true_rates)
    for m in a.modes:
        ctrb = np.hstack([np.linalg.matrix_power(m.A, k) @ m.B for k in range(a.n)])
        assert np.linalg.matrix_rank(ctrb) == a.n  # stabilisable (controllable)


def test_only_rejects_unknown_rows(capsys):
    assert cli.main(["bench", "--only", "nope"]) == 2
    assert "--only" in capsys.readouterr().err


def test_profile_prints_the_episode_loop(capsys):
    assert cli.main(["bench", "--profile", "--profile-duration", "0.3"]) == 0
    out = capsys.readouterr().out
    assert "run_episode" in out


def test_cluster_row_consistent(report):
    r = report["cluster_vs_local"]
    assert r["statistics_equal"] is True and r["statistics_differ"] == []
    assert r["episodes"] == report["sizes"]["sweep_episodes"]
    assert r["ratio"] == pytest.approx(r["cluster_wall_s"] / r["local_wall_s"])
    assert r["local_wall_s"] == report["montecarlo_vs_rollout"]["sweep_wall_s"]  # one local sweep


def test_quick_rows_are_not_judged_against_full_size_targets(report):
    text = bench.markdown(report)
    assert report["targets_judged"] is False
    assert "targets are for the full sizes" in text and "**no**" not in text


def test_startup_rows_consistent(report):
    h = report["cli_help_s"]
    assert h["ratio"] == pytest.approx(max(h["help_s"], h["run_help_s"]) / 0.3)
    assert h["met"] == (max(h["help_s"], h["run_help_s"]) <= 0.3)
    s = report["startup_s"]
    assert s["startup_s"] == pytest.approx(s["process_s"] - s["episode_wall_s"])
    assert s["met"] == (s["process_s"] <= 1.0)
    for k in ("numba_import_s", "numba_floor_s", "numba_floor_no_scipy_s", "numba_floor_cli_s"):
        assert _finite_positive(s[k]) and len(s["floor_samples_s"][k]) == len(s["samples_s"])
    turns = zip(s["samples_s"], s["episode_samples_s"],
                s["floor_samples_s"]["numba_floor_cli_s"], strict=True)
    assert s["beyond_numba_floor_s"] == pytest.approx(
        statistics.median(w - e - f for w, e, f in turns))
    m = report["main_job_vs_episode"]
    assert set(m["files"]) == {"mcap", "rrd", "png"}
    assert m["ratio"] == pytest.approx(m["process_s"] / m["episode_wall_s"])
    assert m["met"] == (m["ratio"] <= 1.5)


def test_figures_row_is_the_redraw_over_the_runs_drawing(report):
    f = report["figures_vs_run_figure"]
    assert _finite_positive(f["figures_s"]) and _finite_positive(f["run_figure_s"])
    assert f["figures_s"] == min(f["samples"]["figures_s"])
    assert f["run_figure_s"] == min(f["samples"]["run_figure_s"])
    assert f["ratio"] == pytest.approx(f["figures_s"] / f["run_figure_s"])
    assert f["met"] == (f["ratio"] <= 2.0)
    assert _finite_positive(report["main_job_vs_episode"]["figure_s"])


def test_every_row_has_a_measuring_function_in_the_table_order():
    from arm_testbed.flags.bench import KEYS

    assert tuple(bench.ROWS) == KEYS == bench.KEYS


def test_a_typed_row_renders_to_the_json_keys_and_the_table():
    row = bench.BenchRow("startup_s", value=2.0, target=1.0, met=False, measured="process 2 s",
                         baseline="episode 0.001 s", target_text="<= 1 s",
                         details={"process_s": 2.0})
    js = row.to_json()
    assert js == {"process_s": 2.0, "ratio": 2.0, "target": 1.0, "met": False,
                  "measured": "process 2 s", "baseline": "episode 0.001 s",
                  "target_text": "<= 1 s", "unit": "ratio"}
    result = bench.BenchResult(machine={"cpu": "c", "cores": 2, "cores_usable": 2, "python": "3",
                                        "mujoco": "m", "integrator": "mjINT_EULER",
                                        "physics_dt_s": 5e-4},
                               platform={}, quick=False, sizes={},
                               rows={"startup_s": row, "cli_help_s": bench.RowFailure(
                                   "cli_help_s", "RuntimeError: x")})
    assert result.failed
    text = bench.markdown(result)
    assert "| `startup_s` | process 2 s | episode 0.001 s | 2 | <= 1 s | **no** |" in text
    assert "| `cli_help_s` | error: RuntimeError: x |" in text
    assert text.index("`cli_help_s`") < text.index("`startup_s`")  # the table's order
