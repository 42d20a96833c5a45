"""Short versions of the experiment commands: structure and sanity (finite, bounded, same
seed → same result). Full horizons belong to the main job and the report."""

from __future__ import annotations

import json
import math

import pytest

from arm_testbed.cli import main

RUN_KEYS = ("scenario", "seed", "duration_s", "physics_dt", "mode_switches", "wall_s",
            "realtime_factor", "x_rms", "x_final", "dob_err_rms", "nn_err_rms",
            "saturation_fraction", "u_max", "applied_max", "theta_norm_max", "mcap", "rrd")


def run_json(capsys, *argv: str) -> tuple[int, dict]:
    rc = main(list(argv))
    return rc, json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("kind", ["composite", "dobc", "nn", "state_feedback"])
def test_every_controller_kind_runs_on_the_arm(kind, tmp_path, capsys):
    rc, out = run_json(capsys, "run", "--kind", kind, "--duration", "1", "--out", str(tmp_path),
                       "--json", "--no-rrd", "--no-figure")
    assert rc == 0 and out["kind"] == kind
    for key in RUN_KEYS:
        assert key in out, key
    assert out["applied_max"] <= out["torque_limit"] < out["u_max"]
    if kind in ("state_feedback", "dobc"):
        assert out["theta_norm_max"] == 0.0


def test_example1_runs_on_the_ode_backend(tmp_path, capsys):
    rc, out = run_json(capsys, "run", "--scenario", "example1", "--duration", "1", "--out",
                       str(tmp_path), "--json", "--no-rrd")
    assert rc == 0 and out["backend"] == "ode" and out["status"] == "ok"
    assert math.isfinite(out["x_rms"]) and out["x_rms"] < 1.0
    assert (tmp_path / f"{out['mcap'].rsplit('/', 1)[-1]}").exists()


def test_sweep_structure_and_same_seed_same_numbers(tmp_path, capsys):
    argv = ["sweep", "--episodes", "8", "--duration", "2", "--out", str(tmp_path), "--json"]
    rc, a = run_json(capsys, *argv, "--name", "a")
    assert rc == 0
    for key in ("episodes", "ms_bound", "x_final_p95", "l2_gain_p95", "wall_s"):
        assert key in a, key
    assert a["episodes"] == 8 and a["failures"] == 0
    assert 0 < a["ms_bound"] < 10 and math.isfinite(a["x_final_p95"])
    assert 0 < a["l2_gain_p95"] < 10
    assert (tmp_path / "a.png").exists()
    rc, b = run_json(capsys, *argv, "--name", "b", "--workers", "1")
    for key in ("ms_bound", "x_final_p95", "l2_gain_p95", "saturation_fraction_mean"):
        assert a[key] == b[key], key
    rc, c = run_json(capsys, *argv, "--name", "c", "--sample-rates")
    assert rc == 0 and c["sample_rates"] and c["ms_bound"] == a["ms_bound"]  # same x(0)


def test_ablate_short(capsys):
    argv = ("ablate", "--episodes", "2", "--duration", "2", "--settled-from", "1", "--json")
    rc, out = run_json(capsys, *argv)
    assert rc == 0 and out["settled_from_s"] == 1.0
    rows = {r["row"]: r for r in out["rows"]}
    assert len(rows) == 16  # 9 of the composite law, its parts and gain files; 7 baseline plug-ins
    assert {"linear ADRC, b0 = 1/J_i (mode used)", "linear ADRC, b0 = 1/J_nominal (mode unused)",
            "sliding mode, boundary layer", "per-mode LQR",
            "PID, anti-windup, gravity feed-forward",
            "linear MPC, input and angle constraints (OSQP)",
            "H∞ state feedback, mode-independent"} <= set(rows)
    for r in rows.values():
        for key in ("x_rms", "x_final", "dob_err_rms", "nn_err_rms", "saturation_fraction",
                    "failures", "x_final_std", "x_final_min", "x_final_max",
                    "dob_err_rms_settled"):
            assert key in r
        assert r["failures"] == 0 and math.isfinite(r["x_rms"])
        assert r["x_final_min"] <= r["x_final"] <= r["x_final_max"]
        assert r["dob_err_rms_settled_min"] <= r["dob_err_rms_settled_max"]
    rc, again = run_json(capsys, *argv)
    assert [r["x_rms"] for r in again["rows"]] == [r["x_rms"] for r in out["rows"]]


def test_designed_observer_estimates_d0_after_the_transient(tmp_path, capsys):
    """The designed default against state feedback alone (no observer), 10 s, errors over
    t >= 7 s: the high-gain observer peaks in the saturated transient (it also absorbs f(x(t))),
    so the comparison is made after it, as the paper's Fig. 8 is read."""
    errs = {}
    for kind in ("composite", "state_feedback"):
        rc, out = run_json(capsys, "run", "--duration", "10", "--settled-from", "7", "--kind",
                           kind, "--out", str(tmp_path), "--name", kind, "--json", "--no-rrd",
                           "--no-mcap", "--no-figure")
        assert rc == 0
        errs[kind] = out["dob_err_rms_settled"]
    assert errs["composite"] < 0.05 * errs["state_feedback"]


def test_figures_from_a_log(tmp_path, capsys):
    rc, out = run_json(capsys, "run", "--duration", "1", "--out", str(tmp_path), "--name", "f",
                       "--json", "--no-rrd", "--no-figure")
    rc = main(["figures", out["mcap"], "--out", str(tmp_path / "figs"), "--json"])
    fig = json.loads(capsys.readouterr().out)
    assert rc == 0 and fig["ticks"] == 1000
    for name in ("f.png", "f_phase.png"):  # Fig. 8 and the phase plane with the ellipsoids
        png = tmp_path / "figs" / name
        assert png.exists() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert fig["phase_png"] == str(tmp_path / "figs" / "f_phase.png")


def test_report_quick(tmp_path, capsys):
    from arm_testbed import paths
    from arm_testbed.experiments.report import readme as regions

    out = tmp_path / "docs" / "reproduction.md"
    readme = tmp_path / "README.md"
    shipped = (paths.ROOT / "README.md").read_text()
    readme.write_text(shipped)
    assert main(["report", "--quick", "--out", str(out), "--readme", str(readme)]) == 0
    filled = readme.read_text()
    before, after = regions.regions(shipped), regions.regions(filled)
    assert set(after) == set(before) == set(regions.GENERATORS)  # every region filled
    for name, body in after.items():
        assert body.strip() and body != before[name], name  # the quick run's numbers went in
    assert "5 s, `--seed 1`" in after["realistic_vs_ideal"]  # the short horizon is named
    assert regions.REGION.sub("", filled) == regions.REGION.sub("", shipped)  # the rest is kept
    text = out.read_text()
    for heading in ("## Gains", "## Example 2", "## Example 1", "## Monte Carlo", "## Ablation",
                    "## Network variants", "## Robustness"):
        assert heading in text
    # the quick robustness study: the first imperfection, the two built-in controllers, 1 seed
    assert after["robustness"].startswith("`arm-testbed robustness --episodes 1 --duration 3`")
    assert "| encoder resolution |" in after["robustness"] and "x_final DOBC" in after["robustness"]
    assert "--scenario example2_cogging --rows network-layout --episodes 2` (5 s" in \
        after["cogging_layout"]
    assert "rejected" in text and "certified" in text
    assert "example2_design.toml" in text and "paper (Fig. 8)" in text  # side by side
    assert "ever left the certified ellipsoids x'P1i x ≤ c_i: 100.0 % (x(0) = [0.8, 0] is " \
        "outside)" in text  # the sweep's certificate line: x(0) starts outside
    for ref in ("figures/example2_example2_thm4.png", "figures/example2_sweep.png",
                "figures/example2_example2_design_phase.png",
                "figures/example1_thm4_fig2_modes.png", "figures/robustness_example2.png"):
        assert ref in text and (out.parent / ref).exists(), ref


def test_every_readme_region_has_a_generator_and_its_shape():
    """The README's generated regions: each named once, closed, with a generator, and each
    shaped as its generator writes it (the same table header; the numbers come from `report
    --readme README.md` at the shipped horizons)."""
    from arm_testbed import paths
    from arm_testbed.experiments.report import readme as regions

    text = (paths.ROOT / "README.md").read_text()
    names = regions.region_names(text)
    assert sorted(names) == sorted(regions.GENERATORS)
    assert regions.fill(text, {n: regions.regions(text)[n] for n in names}) == text
    body = regions.regions(text)
    assert body["ablation"].startswith("| controller | x_final | observer err RMS, t ≥ 10 s |")
    assert body["realistic_vs_ideal"].startswith("| scenario | controller | x_final (rad) |")
    assert "70 s, `--seed 1`" in body["realistic_vs_ideal"]
    assert body["main_job"].startswith("`example2_design.toml`, seed 1, 70 s: after t ≥ 10 s")
    assert body["design_targets"].startswith("**The design meets the targets on every seed** "
                                             "(8 seeds, 70 s)")
    for name, rows in (("offset_network", "example2_offset --rows network"),
                       ("cogging_layout", "example2_cogging --rows network-layout")):
        assert body[name].startswith(f"`arm-testbed ablate --scenario {rows} --episodes 8` "
                                     "(70 s, the same seeds in every row"), name
        assert "| controller | x_final | observer err RMS, t ≥ 10 s |" in body[name], name
    assert body["robustness"].startswith("`arm-testbed robustness --episodes 4 --duration 30` "
                                         "(seed 1")
    assert "| imperfection | level | x_final composite |" in body["robustness"]


def test_a_region_without_a_generator_is_refused(tmp_path, capsys):
    readme = tmp_path / "README.md"
    readme.write_text("a\n<!-- report:begin nope -->\nold\n<!-- report:end nope -->\n")
    rc = main(["report", "--quick", "--out", str(tmp_path / "r.md"), "--readme", str(readme)])
    err = capsys.readouterr().err
    assert rc == 2 and "README.md: nope: region has no generator" in err, err
    assert "old" in readme.read_text() and not (tmp_path / "r.md").exists()  # nothing written


def test_help_on_every_command(capsys):
    from arm_testbed.cli import build_parser

    assert main(["--help"]) == 0
    commands = build_parser()._subparsers._group_actions[0].choices
    assert {"run", "synth", "check-gains", "replay", "view", "figures", "sweep", "ablate",
            "report", "bench"} <= set(commands)
    for name in commands:
        assert main([name, "--help"]) == 0, name
        assert "usage: arm-testbed " + name in capsys.readouterr().out
