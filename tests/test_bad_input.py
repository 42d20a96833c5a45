"""Malformed inputs (scenario, mode table, controller file, MJCF, CLI flags): each gives one line
on stderr naming the file and the key, exit code 2, no traceback, nothing written to logs."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from arm_testbed.cli import main
from tests.conftest import ROOT

SCN = (ROOT / "scenarios/example2.toml").read_text()
TABLE = (ROOT / "models/single_link_arm.toml").read_text()
CTRL = (ROOT / "controllers/paper_eq53.toml").read_text()
MJCF = (ROOT / "models/single_link_arm.xml").read_text()


def sub(old: str, new: str, count: int = 1):
    def edit(text: str) -> str:
        assert old in text, old
        return text.replace(old, new, count)

    return edit


# (id, file edited, edit, expected file name in message, expected key/phrase in message)
CASES = [
    # scenario
    ("scenario-missing-table", "scn", sub("[scenario]", "[scenari]"), "scn.toml", "scenario"),
    ("scenario-unknown-key", "scn", sub("duration_s = 70.0", "duraton_s = 70.0"), "scn.toml",
     "scenario.duraton_s"),
    ("scenario-duration-type", "scn", sub("duration_s = 70.0", 'duration_s = "long"'), "scn.toml",
     "scenario.duration_s"),
    ("scenario-duration-negative", "scn", sub("duration_s = 70.0", "duration_s = -1.0"),
     "scn.toml", "scenario.duration_s"),
    ("scenario-dt-zero", "scn", sub("physics_dt_s = 0.0005", "physics_dt_s = 0.0"), "scn.toml",
     "scenario.physics_dt_s"),
    ("scenario-seed-string", "scn", sub("seed = 1", 'seed = "abc"'), "scn.toml", "scenario.seed"),
    ("scenario-backend", "scn", sub('backend = "mujoco"', 'backend = "bullet"'), "scn.toml",
     "scenario.backend"),
    ("scenario-model-missing", "scn", sub("MODEL_PATH", "/nonexistent/arm.xml"), "scn.toml",
     "scenario.model"),
    ("scenario-table-missing", "scn", sub("TABLE_PATH", "/nonexistent/table.toml"), "scn.toml",
     "scenario.mode_table"),
    ("disturbance-kind", "scn", sub('kind = "decaying_sine"', 'kind = "chirp"'), "scn.toml",
     "disturbance.d2.kind"),
    ("disturbance-F-too-big", "scn", sub('F = { kind = "sine", amplitude = 1.0',
                                          'F = { kind = "sine", amplitude = 2.0'),
     "scn.toml", "disturbance.F"),
    ("disturbance-d1-on-arm", "scn", sub("[disturbance]", '[disturbance]\nd1 = "zero"'),
     "scn.toml", "disturbance.d1"),
    ("disturbance-nonlinearity", "scn", sub('f = "x1_sin_x2"', 'f = "x1_cos_x2"'), "scn.toml",
     "disturbance.f"),
    ("scenario-toml-syntax", "scn", sub("[disturbance]", "[disturbance"), "scn.toml",
     "not valid TOML"),
    # the parametric f(x) kinds (issue 11: cogging, friction), read strictly like the signals
    ("cogging-bare-string", "scn", sub('f = "x1_sin_x2"', 'f = "cogging"'), "scn.toml",
     "disturbance.f"),
    ("cogging-missing-amplitude", "scn",
     sub('f = "x1_sin_x2"', 'f = { kind = "cogging", cycles_per_rev = 60.0 }'), "scn.toml",
     "disturbance.f.amplitude_nm"),
    ("cogging-zero-period", "scn",
     sub('f = "x1_sin_x2"', 'f = { kind = "cogging", amplitude_nm = 0.1, cycles_per_rev = 0 }'),
     "scn.toml", "disturbance.f.cycles_per_rev"),
    ("cogging-amplitude-string", "scn",
     sub('f = "x1_sin_x2"', 'f = { kind = "cogging", amplitude_nm = "big", cycles_per_rev = 6 }'),
     "scn.toml", "disturbance.f.amplitude_nm"),
    ("cogging-phase-inf", "scn",
     sub('f = "x1_sin_x2"', 'f = { kind = "cogging", amplitude_nm = 0.1, cycles_per_rev = 6, '
                            'phase_rad = inf }'), "scn.toml", "disturbance.f.phase_rad"),
    ("cogging-missing-period", "scn",
     sub('f = "x1_sin_x2"', 'f = { kind = "cogging", amplitude_nm = 0.1, periods_per_rad = 6 }'),
     "scn.toml", "disturbance.f.cycles_per_rev"),
    ("cogging-typo-key", "scn",
     sub('f = "x1_sin_x2"', 'f = { kind = "cogging", amplitude_nm = 0.1, cycles_per_rev = 6, '
                            'phase = 1.0 }'), "scn.toml", "disturbance.f.phase"),
    ("nonlinearity-kind-in-table", "scn", sub('f = "x1_sin_x2"', 'f = { kind = "ripple" }'),
     "scn.toml", "disturbance.f.kind"),
    ("nonlinearity-number", "scn", sub('f = "x1_sin_x2"', 'f = 3.0'), "scn.toml",
     "disturbance.f"),
    ("friction-negative-scale", "scn",
     sub('f = "x1_sin_x2"', 'f = { kind = "friction", coulomb_nm = 0.1, '
                            'velocity_scale_rad_s = -0.01 }'),
     "scn.toml", "disturbance.f.velocity_scale_rad_s"),
    ("friction-negative-level", "scn",
     sub('f = "x1_sin_x2"', 'f = { kind = "friction", coulomb_nm = -0.1, '
                            'velocity_scale_rad_s = 0.01 }'),
     "scn.toml", "disturbance.f.coulomb_nm"),
    # issue 16: a non-finite mu_i reached cvxpy through the gain check ("Problem data contains
    # NaN or Inf" traceback); every [synthesis] number is now checked when the scenario is read
    ("synthesis-mu-inf", "scn", sub("mu = [1.0, 1.0, 1.0]", "mu = [1.0, inf, 1.0]"), "scn.toml",
     "synthesis.mu"),
    ("synthesis-mu-negative", "scn", sub("mu = [1.0, 1.0, 1.0]", "mu = [1.0, -1.0, 1.0]"),
     "scn.toml", "synthesis.mu"),
    ("synthesis-mu-count", "scn", sub("mu = [1.0, 1.0, 1.0]", "mu = [1.0, 1.0]"), "scn.toml",
     "synthesis.mu"),
    ("synthesis-gamma-nan", "scn", sub("gamma = 1.0", "gamma = nan"), "scn.toml",
     "synthesis.gamma"),
    ("synthesis-unknown-key", "scn", sub("max_gain = 10.0", "max_gian = 10.0"), "scn.toml",
     "synthesis.max_gian"),
    ("scenario-huge-integer", "scn", sub("seed = 1", "seed = 99999999999999999999"),
     "scn.toml", "scenario.seed"),
    ("scenario-dt-too-fine", "scn", sub("physics_dt_s = 0.0005", "physics_dt_s = 1e-300"),
     "scn.toml", "scenario.physics_dt_s"),
    ("scenario-name-path", "scn", sub('name = "example2"', 'name = "../../x"'), "scn.toml",
     "scenario.name"),
    ("disturbance-huge-amplitude", "scn", sub("amplitude = 0.1", "amplitude = 1e300"),
     "scn.toml", "disturbance.d2.amplitude"),
    # mode table
    ("table-negative-mass", "table", sub("payload_mass_kg = 0.5", "payload_mass_kg = -0.5"),
     "table.toml", "modes[0].payload_mass_kg"),
    ("table-negative-inertia", "table", sub("inertia_kgm2 = 5.0", "inertia_kgm2 = -5.0"),
     "table.toml", "modes[1].inertia_kgm2"),
    ("table-inertia-below-payload", "table", sub("inertia_kgm2 = 5.0", "inertia_kgm2 = 0.001"),
     "table.toml", "modes[1].inertia_kgm2"),
    ("table-rho-zero", "table", sub("torque_limit_Nm = ", "torque_limit_Nm = 0.0 #"),
     "table.toml", "arm.torque_limit_Nm"),
    ("table-V-shape", "table", sub("V = [[1.2, 0.0]]", "V = [[1.2]]"), "table.toml",
     "modes[1].V"),
    ("table-W-nan", "table", sub("W = [[0.0, 0.5], [-0.5, 0.0]]", "W = [[nan, 0.5], [-0.5, 0.0]]"),
     "table.toml", "modes[0].W"),
    ("table-M-inf", "table", sub("M = [[0.1], [0.0]]", "M = [[inf], [0.0]]"), "table.toml",
     "modes[1].M"),
    ("table-mode-typo", "table", sub("payload_mass_kg = 0.2", "payload_mass_kg = 0.2\nmas = 1.0"),
     "table.toml", "modes[1].mas"),
    ("trm-not-square", "table",
     sub('generator = [["?", 0.5, "?"], [0.1, -0.2, 0.1], ["?", "?", -0.1]]',
         'generator = [["?", 0.5], [0.1, -0.2, 0.1], ["?", "?", -0.1]]'),
     "table.toml", "rates.generator"),
    ("trm-negative-offdiag", "table", sub("[0.1, -0.2, 0.1], [\"?\", \"?\", -0.1]]",
                                          "[-0.1, -0.2, 0.1], [\"?\", \"?\", -0.1]]"),
     "table.toml", "rates.generator[1]"),
    ("trm-positive-diag", "table", sub("[0.1, -0.2, 0.1], [\"?\", \"?\", -0.1]]",
                                       "[0.1, 0.2, 0.1], [\"?\", \"?\", -0.1]]"),
     "table.toml", "rates.generator[1][1]"),
    ("trm-cannot-complete", "table", sub('["?", "?", -0.1]]', '[0.3, "?", -0.1]]'),
     "table.toml", "rates.generator[2]"),
    ("trm-row-sum", "table", sub("[0.1, -0.2, 0.1], [\"?\"", "[0.1, -0.3, 0.1], [\"?\""),
     "table.toml", "rates.generator[1]"),
    ("trm-true-nan", "table", sub("true = [[-0.8, 0.5, 0.3]", 'true = [["?", 0.5, 0.3]'),
     "table.toml", "rates.true"),
    ("trm-true-disagrees", "table", sub("true = [[-0.8, 0.5, 0.3]", "true = [[-0.9, 0.6, 0.3]"),
     "table.toml", "rates.true"),
    ("trm-mode-count", "table",
     sub('generator = [["?", 0.5, "?"], [0.1, -0.2, 0.1], ["?", "?", -0.1]]',
         'generator = [["?", 0.5], [0.1, -0.1]]'),
     "table.toml", "rates.generator"),
    ("initial-mode-range", "table", sub("mode = 1 ", "mode = 4 "), "table.toml", "initial.mode"),
    ("table-damping-inf", "table", sub("damping_Nms_per_rad = 1.0", "damping_Nms_per_rad = inf"),
     "table.toml", "arm.damping_Nms_per_rad"),
    ("table-gravity-negative", "table", sub("gravity_m_s2 = 9.8", "gravity_m_s2 = -9.8"),
     "table.toml", "arm.gravity_m_s2"),
    ("table-V-huge", "table", sub("V = [[1.2, 0.0]]", "V = [[1.2e300, 0.0]]"), "table.toml",
     "modes[1].V"),
    ("trm-true-inf", "table", sub("true = [[-0.8, 0.5, 0.3]", "true = [[-inf, 0.5, 0.3]"),
     "table.toml", "rates.true"),
    # controller
    ("ctrl-K-shape", "ctrl", sub("[-32.8456, -28.4849]]", "[-32.8456]]"), "ctrl.toml", "gains.K"),
    ("ctrl-Q-negative", "ctrl", sub("Q = 1.0", "Q = -1.0"), "ctrl.toml", "adaptation.Q"),
    ("ctrl-Q-not-pd", "ctrl", sub("Q = 1.0", "Q = " + str([[1.0 if i == j else 0.0 for j in range(25)]
                                                           for i in range(24)] + [[0.0] * 24 + [-1.0]])),
     "ctrl.toml", "adaptation.Q"),
    ("ctrl-X1-not-pd", "ctrl", sub('P1_source = "lyapunov"',
                                   "X1 = [[[1.0, 0.0], [0.0, -1.0]], [[1.0, 0.0], [0.0, 1.0]], "
                                   "[[1.0, 0.0], [0.0, 1.0]]]"),
     "ctrl.toml", "gains.X1[0]"),
    ("ctrl-period-not-multiple", "ctrl", sub("period_s = 0.001", "period_s = 0.00075"),
     "ctrl.toml", "controller.period_s"),
    ("ctrl-unknown-law", "ctrl", sub('adaptive_law = "theorem4"', 'adaptive_law = "theorem7"'),
     "ctrl.toml", "controller.adaptive_law"),
    ("ctrl-unknown-kind", "ctrl", sub('kind = "composite"', 'kind = "pid"'), "ctrl.toml",
     "controller.kind"),
    ("ctrl-missing-gains", "ctrl", sub("[gains]", "[gain]"), "ctrl.toml", "gain"),
    ("ctrl-rbf-width", "ctrl", sub("width = 0.5", "width = 0.0"), "ctrl.toml", "rbf.width"),
    ("ctrl-grid-count-huge", "ctrl", sub("[-1.0, 1.0, 5], [-1.0, 1.0, 5]", "[-1.0, 1.0, 100000], "
                                         "[-1.0, 1.0, 5]"), "ctrl.toml", "rbf.grid[0]"),
    ("ctrl-grid-nan", "ctrl", sub("[-1.0, 1.0, 5], [-1.0, 1.0, 5]", "[nan, 1.0, 5], "
                                  "[-1.0, 1.0, 5]"), "ctrl.toml", "rbf.grid[0]"),
    ("ctrl-K-inf", "ctrl", sub("[-32.8456, -28.4849]]", "[-32.8456, -inf]]"), "ctrl.toml",
     "gains.K"),
    ("ctrl-period-inf", "ctrl", sub("period_s = 0.001", "period_s = inf"), "ctrl.toml",
     "controller.period_s"),
    # MJCF
    ("mjcf-does-not-compile", "mjcf", sub("<worldbody>", "<worldbody><bogus/>"), "arm.xml",
     "does not compile"),
    ("mjcf-no-shoulder", "mjcf", sub('joint name="shoulder"', 'joint name="elbow"'), "arm.xml",
     "shoulder"),
    ("mjcf-no-payload", "mjcf", sub('body name="payload"', 'body name="load"'), "arm.xml",
     "payload"),
    ("mjcf-no-motor", "mjcf", sub('motor name="shoulder_motor"', 'motor name="m"'), "arm.xml",
     "shoulder_motor"),
]


def _prepare(tmp_path: Path, target: str, edit) -> tuple[Path, Path]:
    scn = SCN.replace('model = "models/single_link_arm.xml"', 'model = "MODEL_PATH"')
    scn = scn.replace('mode_table = "models/single_link_arm.toml"', 'mode_table = "TABLE_PATH"')
    scn = re.sub(r'(?m)^controller = .*$', 'controller = "CTRL_PATH"', scn)
    texts = {"scn": scn, "table": TABLE, "ctrl": CTRL, "mjcf": MJCF}
    texts[target] = edit(texts[target])
    files = {"scn": tmp_path / "scn.toml", "table": tmp_path / "table.toml",
             "ctrl": tmp_path / "ctrl.toml", "mjcf": tmp_path / "arm.xml"}
    texts["scn"] = (texts["scn"].replace("MODEL_PATH", str(files["mjcf"]))
                    .replace("TABLE_PATH", str(files["table"]))
                    .replace("CTRL_PATH", str(files["ctrl"])))
    for k, p in files.items():
        p.write_text(texts[k])
    return files["scn"], tmp_path / "logs"


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_malformed_input_is_one_line_exit_2(case, tmp_path, capsys):
    _, target, edit, fname, key = case
    scn, logs = _prepare(tmp_path, target, edit)
    rc = main(["run", "--scenario", str(scn), "--duration", "0.01", "--out", str(logs)])
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert fname in lines[0] and key in lines[0], lines[0]
    assert "Traceback" not in err
    assert not logs.exists() or not any(logs.iterdir())


def test_unmodified_copy_runs(tmp_path, capsys):
    """The harness itself is sound: the untouched copies run."""
    scn, logs = _prepare(tmp_path, "scn", lambda t: t)
    assert main(["run", "--scenario", str(scn), "--duration", "0.01", "--out", str(logs),
                 "--json", "--allow-unverified"]) == 0


def test_rejected_gains_are_refused_unless_allowed(tmp_path, capsys):
    """The printed eq. (53) gains fail the checker: `run` refuses them (exit 2, nothing
    written) unless --allow-unverified is given, and then the log records it."""
    logs = tmp_path / "logs"
    ctrl = str(ROOT / "controllers/paper_eq53.toml")
    rc = main(["run", "--controller", ctrl, "--duration", "0.01", "--out", str(logs)])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert "paper_eq53.toml: gains:" in err and "--allow-unverified" in err
    assert not logs.exists() or not any(logs.iterdir())
    rc = main(["run", "--controller", ctrl, "--duration", "0.05", "--out", str(logs),
               "--allow-unverified", "--json", "--name", "unverified"])
    assert rc == 0
    import json

    from arm_testbed.telemetry.mcap_read import read_log

    summary = json.loads(capsys.readouterr().out)
    assert summary["gains_unverified"] is True and summary["gain_verdict"] == "rejected"
    assert read_log(logs / "unverified.mcap").run_info["gains_unverified"] is True


@pytest.mark.parametrize(
    "argv, phrase",
    [
        (["run", "--duration", "abc"], "--duration"),
        (["run", "--duration", "nan"], "--duration"),
        (["run", "--seed", "-3"], "--seed"),
        (["run", "--seed", "1.5"], "--seed"),
        (["run", "--scenario", "no_such_scenario"], "unknown scenario"),
        (["run", "--controller", "/nonexistent/ctrl.toml"], "controller file not found"),
    ],
)
def test_bad_flags(argv, phrase, tmp_path, capsys):
    rc = main([*argv, "--out", str(tmp_path / "logs")]) if argv[0] == "run" else main(argv)
    err = capsys.readouterr().err
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and phrase in err, err
    assert not re.search("Traceback", err)
