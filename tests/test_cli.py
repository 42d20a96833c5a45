"""The command line itself: building the parser imports nothing heavy, every flag says what it
does and what its default is, and the lists of shipped files in the help are the folders'."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import pytest

from arm_testbed import paths
from arm_testbed.cli import build_parser, main

HEAVY = ("rerun", "matplotlib", "mujoco", "numba", "scipy", "cvxpy")


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


@pytest.mark.parametrize("argv", [["--help"], ["run", "--help"], ["synth", "--help"],
                                  ["sweep", "--help"], ["view", "--help"], ["bench", "--help"]])
def test_help_imports_no_heavy_module(argv):
    """`arm-testbed --help` and `COMMAND --help` in a fresh process: none of the heavy
    libraries is in sys.modules afterwards (they cost seconds to import)."""
    code = ("import sys, contextlib, io\n"
            "from arm_testbed.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            f"    rc = main({argv!r})\n"
            f"heavy = sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r})\n"
            "print(rc, ' '.join(heavy))\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    rc, _, heavy = p.stdout.strip().partition(" ")
    assert rc == "0" and heavy == "", f"{argv}: imported {heavy}"


def test_building_the_parser_imports_no_command_body():
    code = ("import sys\nfrom arm_testbed.cli import build_parser\nbuild_parser()\n"
            "print(' '.join(sorted(m for m in sys.modules if m.startswith('arm_testbed.commands.')"
            " or m.split('.')[0] in ('numpy',) + " + repr(HEAVY) + ")))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == ""


def test_every_flag_has_help_and_its_default():
    """Walk every subparser: each argument has a help text; each option that takes a value
    shows its default (argparse's value, or the help saying what ``default`` is)."""
    missing, no_default = [], []
    for name, sp in _subparsers(build_parser()).items():
        fmt = sp._get_formatter()
        for a in sp._actions:
            if isinstance(a, argparse._HelpAction):
                continue
            label = f"{name} {'/'.join(a.option_strings) or a.dest}"
            if not (a.help or "").strip():
                missing.append(label)
                continue
            if not a.option_strings or a.nargs == 0:  # positionals, switches
                continue
            shown = fmt._expand_help(a)  # what --help prints for it
            if "default" not in shown:
                no_default.append(label)
    assert not missing, f"flags without help: {missing}"
    assert not no_default, f"flags whose help shows no default: {no_default}"


def test_shipped_lists_are_the_folders(capsys):
    scenarios = sorted(p.stem for p in paths.SCENARIOS.glob("*.toml"))
    controllers = sorted(p.name for p in paths.CONTROLLERS.glob("*.toml"))
    assert main(["run", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "(" + ", ".join(scenarios) + ")" in text
    assert ", ".join(controllers) in text.replace("- ", "-")
    assert main(["sweep", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "mujoco.rollout" not in text  # only the bench's baseline uses it now
    assert main(["--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "open a .rrd recording (or an .mcap log)" not in text


def test_parser_constants_agree_with_the_modules_that_use_them():
    """The light flag modules repeat a few names and defaults of heavy modules."""
    from arm_testbed.commands import robustness as rob_cmd
    from arm_testbed.control import params
    from arm_testbed.experiments import ablation, bench
    from arm_testbed.flags import ablate as ablate_flags
    from arm_testbed.flags import bench as bench_flags
    from arm_testbed.flags import common
    from arm_testbed.flags import robustness as rob_flags
    from arm_testbed.sim import metrics

    assert common.SETTLED_FROM_S == metrics.SETTLED_FROM_S
    assert common.KINDS == params.KINDS
    assert common.OBSERVER_INPUTS == params.OBSERVER_INPUTS
    assert common.LAWS == params.LAWS
    assert ablate_flags.ROW_SETS == tuple(ablation.ROW_SETS)
    assert bench_flags.KEYS == bench.KEYS
    assert rob_flags.DEFAULT_DURATION_S == rob_cmd.DEFAULT_DURATION_S


def test_json_of_a_command_still_runs_its_body(tmp_path, capsys):
    """The lazy ``func`` imports and runs the command's body (one short run)."""
    rc = main(["run", "--duration", "0.05", "--no-rrd", "--no-mcap", "--no-figure", "--out",
               str(tmp_path), "--json"])
    assert rc == 0
    assert json.loads(capsys.readouterr().out)["duration_s"] == 0.05


@pytest.mark.parametrize("argv, target", [
    (["figures", "{d}/r.mcap", "--out", "{d}"], "r.png"),
    (["figures", "{d}/r.mcap", "--out", "{d}"], "r_phase.png"),
    (["sweep", "--episodes", "2", "--duration", "0.2", "--out", "{d}", "--name", "s"], "s.png"),
    (["robustness", "--episodes", "1", "--duration", "0.2", "--out", "{d}", "--name", "b"],
     "b.png"),
    (["report", "--quick", "--out", "{d}/rep.md"], "rep.md"),
    (["bench", "--quick", "--only", "memory", "--out", "{d}/b.json"], "b.json"),
    (["view", "{d}/r.rrd", "--screenshot", "{d}/shot.png"], "shot.png"),
], ids=["figures", "figures-phase", "sweep", "robustness", "report", "bench", "view"])
def test_no_command_writes_onto_an_existing_file_without_force(tmp_path, capsys, argv, target):
    """One line naming the file and --force, exit 2, the file as it was, nothing else written."""
    for name in ("r.mcap", "r.rrd"):
        (tmp_path / name).write_bytes(b"")
    (tmp_path / target).write_bytes(b"mine")
    before = set(tmp_path.iterdir())
    rc = main([a.format(d=tmp_path) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1, err
    assert str(tmp_path / target) in err and "--force" in err, err
    assert (tmp_path / target).read_bytes() == b"mine"
    assert set(tmp_path.iterdir()) == before


def test_rerun_and_matplotlib_are_imported_only_for_what_needs_them(tmp_path):
    code = ("import sys, contextlib, io\nfrom arm_testbed.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            f"    rc = main(['run', '--duration', '0.05', '--out', {str(tmp_path)!r}, '--no-rrd',"
            " '--no-figure'])\n"
            "print(rc, 'rerun' in sys.modules, 'matplotlib' in sys.modules)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert p.stdout.split() == ["0", "False", "False"], p.stderr


def test_a_short_run_says_why_its_settled_metrics_are_blank(tmp_path, capsys):
    assert main(["run", "--duration", "0.05", "--no-rrd", "--no-mcap", "--no-figure", "--out",
                 str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "ends before the settled window starts at t = 10 s" in out
