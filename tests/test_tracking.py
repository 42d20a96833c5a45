"""Reference tracking ([reference]) and joint limits ([limits]) on the real MuJoCo arm: the
closed-form references, bad input (one line, exit 2), the zero reference's regulation bits, the
composite law and the shipped baselines tracking example2_tracking, MuJoCo's limit constraint
stopping the arm, the metrics, and x_ref through the MCAP log and replay --verify."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import ROOT, write

from arm_testbed.cli import main
from arm_testbed.errors import InputError
from arm_testbed.harness.setup import load_setup
from arm_testbed.model import scenario
from arm_testbed.model.reference import MJ_PEAK_A, MJ_PEAK_V, Reference, move_duration
from arm_testbed.sim.episode import run_episode
from arm_testbed.telemetry.mcap_read import read_log

TRACK = (ROOT / "scenarios" / "example2_tracking.toml").read_text()
EX2 = (ROOT / "scenarios" / "example2.toml").read_text()


def _table(text: str, name: str, body: str) -> str:
    """``text`` with its ``[name]`` table replaced by ``body`` (or ``body`` appended)."""
    head = f"[{name}]\n"
    if head not in text:
        return text + "\n" + head + body + "\n"
    a = text.index(head)
    b = text.find("\n[", a + len(head))
    return text[:a] + head + body + "\n" + (text[b + 1:] if b >= 0 else "")


def _move(kind: str) -> Reference:
    pts, times, v, a = (0.6, -0.6), (0.5, 4.0), 1.0, 2.0
    durs = tuple(move_duration(kind, p - q, v, a) for p, q in zip(pts, (0.0, 0.6), strict=True))
    return Reference(kind=kind, setpoints_rad=pts, times_s=times, max_velocity_rad_s=v,
                     max_acceleration_rad_s2=a, durations_s=durs)


# -- the closed forms ----------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["min_jerk", "trapezoidal"])
def test_moves_are_rest_to_rest_within_their_limits(kind):
    ref = _move(kind)
    s = ref.samples(0, 8000, 0.001)
    t = np.arange(8000) * 0.001
    assert ref.at(0.0) == (0.0, 0.0, 0.0) and ref.at(7.9) == (-0.6, 0.0, 0.0)
    end = ref.times_s[0] + ref.durations_s[0]
    assert ref.at(end) == (0.6, 0.0, 0.0)
    assert np.max(np.abs(s[:, 1])) <= 1.0 + 1e-12 and np.max(np.abs(s[:, 2])) <= 2.0 + 1e-12
    # the limit that binds is reached (the shortest move under the limits)
    assert max(np.max(np.abs(s[:, 1])), np.max(np.abs(s[:, 2])) / 2.0) > 0.97
    # ṙ and r̈ are the derivatives of r (trapezoidal: r̈ jumps, so a looser check there)
    dr = np.diff(s[:, 0]) / 0.001
    assert np.max(np.abs(dr - 0.5 * (s[1:, 1] + s[:-1, 1]))) < 1e-5
    if kind == "min_jerk":
        dv = np.diff(s[:, 1]) / 0.001
        # (the jerk jumps at a move's start and end: the trapezoid rule's error there is
        # h·Δjerk/8 ≈ 5e-4 here; 1e-4 elsewhere would fail only at those ticks)
        assert np.max(np.abs(dv - 0.5 * (s[1:, 2] + s[:-1, 2]))) < 1e-3
        T = ref.durations_s[0]
        assert T == max(MJ_PEAK_V * 0.6, math.sqrt(MJ_PEAK_A * 0.6 / 2.0))
    assert np.all(np.diff(t) > 0)


def test_steps_sine_and_zero():
    st = Reference(kind="steps", setpoints_rad=(0.2, -0.1), times_s=(1.0, 2.0), initial_rad=0.05)
    assert st.at(0.5) == (0.05, 0.0, 0.0) and st.at(1.0) == (0.2, 0.0, 0.0)
    assert st.at(2.5) == (-0.1, 0.0, 0.0) and st.step_times() == (1.0, 2.0)
    sn = Reference(kind="sine", amplitude_rad=0.3, frequency_hz=0.5, offset_rad=0.1)
    w = math.pi
    assert sn.at(0.7) == (0.1 + 0.3 * math.sin(w * 0.7), 0.3 * w * math.cos(w * 0.7),
                          -0.3 * w * w * math.sin(w * 0.7))
    assert Reference().at(3.0) == (0.0, 0.0, 0.0) and not Reference().posed


def test_the_reference_module_is_on_the_portable_result_path():
    from tests.test_portability import RESULT_PATH

    assert ROOT / "arm_testbed" / "model" / "reference.py" in RESULT_PATH
    assert ROOT / "arm_testbed" / "model" / "limits.py" in RESULT_PATH
    assert ROOT / "arm_testbed" / "sim" / "task_metrics.py" in RESULT_PATH


# -- bad input -----------------------------------------------------------------------------------
BAD = [
    ("reference", 'kind = "spline"', "kind"),
    ("reference", 'kind = "steps"\nsetpoints_rad = [0.1, 0.2]\ntimes_s = [1.0]', "times_s"),
    ("reference", 'kind = "steps"\nsetpoints_rad = [0.1, 0.2]\ntimes_s = [2.0, 1.0]', "times_s"),
    ("reference", 'kind = "min_jerk"\nsetpoints_rad = [0.6]\ntimes_s = [1.0]\n'
     'max_velocity_rad_s = 0.0\nmax_acceleration_rad_s2 = 1.0', "max_velocity_rad_s"),
    ("reference", 'kind = "trapezoidal"\nsetpoints_rad = [0.6, -0.6]\ntimes_s = [1.0, 1.5]\n'
     'max_velocity_rad_s = 0.3\nmax_acceleration_rad_s2 = 0.05', "times_s"),
    ("reference", 'kind = "sine"\namplitude_rad = 0.1\nfrequency_hz = 1.0\nsetpoints_rad = [1]',
     "setpoints_rad"),
    ("reference", 'kind = "sine"\namplitude_rad = "big"\nfrequency_hz = 1.0', "amplitude_rad"),
    ("limits", "joint_range_rad = [1.2, -1.2]", "joint_range_rad"),
    ("limits", "max_velocity_rad_s = -1.0", "max_velocity_rad_s"),
    ("limits", "stop_on_violation = true", "stop_on_violation"),
    ("limits", "joint_range = [-1, 1]", "joint_range"),
]


@pytest.mark.parametrize(("table", "body", "key"), BAD)
def test_bad_reference_and_limits_are_one_line_exit_2(table, body, key, tmp_path, capsys):
    p = write(tmp_path, "bad.toml", _table(TRACK, table, body))
    with pytest.raises(InputError) as exc:
        scenario.load(p)
    assert exc.value.key == f"{table}.{key}", exc.value.one_line()
    assert main(["run", "--scenario", str(p), "--duration", "0.1", "--out", str(tmp_path),
                 "--no-rrd", "--no-mcap", "--no-figure"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(p) in err and key in err and "Traceback" not in err


def test_the_ode_backend_refuses_a_reference(tmp_path):
    text = (ROOT / "scenarios" / "example1.toml").read_text()
    p = write(tmp_path, "ode.toml", text + '\n[reference]\nkind = "sine"\namplitude_rad = 0.1\n'
              'frequency_hz = 0.2\n')
    with pytest.raises(InputError) as exc:
        scenario.load(p)
    assert exc.value.key == "reference" and "MuJoCo" in exc.value.problem


# -- the zero reference: the regulation bits -----------------------------------------------------
def test_zero_reference_and_unposed_limits_keep_the_regulation_bits(tmp_path):
    p = write(tmp_path, "zero.toml", EX2 + '\n[reference]\nkind = "zero"\n\n[limits]\n')
    sc0, params = load_setup("example2", None)
    sc1, _ = load_setup(str(p), None)
    a = run_episode(sc0, params, duration_s=1.0, keep_columns=True)
    b = run_episode(sc1, params, duration_s=1.0, keep_columns=True)
    for name, col in a.columns.items():
        assert col.tobytes() == b.columns[name].tobytes(), name
    assert not np.any(b.columns["x_ref"]) and "track_err_rms" not in b.metrics
    assert "limit_violations" not in b.metrics


# -- tracking ------------------------------------------------------------------------------------
def _steps_scenario(tmp_path, extra_limits: str = "") -> scenario.Scenario:
    text = _table(TRACK, "reference", 'kind = "steps"\nsetpoints_rad = [0.3]\ntimes_s = [0.5]')
    if extra_limits:
        text = _table(text, "limits", extra_limits)
    return scenario.load(write(tmp_path, "steps.toml", text))


def test_composite_law_tracks_with_the_design_feedforward(tmp_path):
    sc, params = load_setup("example2_tracking", None)
    res = run_episode(sc, params, duration_s=6.0, keep_columns=True)
    c, m = res.columns, res.metrics
    assert res.stop_reason is None
    r = np.array([sc.reference.at(k * params.period_s)[:2] for k in range(len(c["t"]))])
    assert np.array_equal(c["x_ref"], r)  # the logged reference is the closed form's
    assert c["x_ref"][-1, 0] > 0.3  # the move is under way
    e = c["x"][:, 0] - c["x_ref"][:, 0]
    assert m["track_err_rms"] == pytest.approx(math.sqrt(np.mean(e**2)), rel=1e-12)
    assert m["track_err_peak"] == pytest.approx(np.max(np.abs(e)), rel=1e-12)
    assert m["track_err_peak"] < 0.08  # it follows the move (regulation would stay near 0)
    assert m["limit_violations"] == 0 and m["time_at_limit_s"] == 0.0
    fig = res.figure_columns()  # the figure's min/max envelope keeps the reference
    assert fig["x_ref"].shape[1] == 2
    assert fig["x_ref"][:, 0].max() == c["x_ref"][:, 0].max()
    assert fig["x_ref"][:, 1].max() == c["x_ref"][:, 1].max()
    assert len(m["settle_times_s"]) == 3 and m["settle_times_s"][2] is None  # not reached


def test_settle_time_of_a_step(tmp_path):
    sc = _steps_scenario(tmp_path)
    _, params = load_setup("example2_tracking", None)
    res = run_episode(sc, params, duration_s=4.0, keep_columns=True)
    c, m = res.columns, res.metrics
    e = np.abs(c["x"][:, 0] - c["x_ref"][:, 0])
    t = c["t"]
    above = np.flatnonzero((t >= 0.5) & (e >= 0.05))
    if above.size == 0:  # below the tolerance from the step on
        want = float(t[np.flatnonzero(t >= 0.5)[0]]) - 0.5
    else:
        want = None if above[-1] == len(t) - 1 else float(t[above[-1] + 1]) - 0.5
    assert m["settle_times_s"] == [want]


def test_the_plug_in_gets_the_reference_and_three_argument_steps_still_run(tmp_path):
    sc, params = load_setup("example2_tracking", None)

    class Four:
        period_s = 0.001
        limits = None

        def reset(self, x0, mode):
            self.refs = []

        def step(self, t, x, mode, ref):
            self.refs.append(np.array(ref))
            return -5.0 * (x[0] - ref[0]) - 5.0 * (x[1] - ref[1])

    class Three:
        period_s = 0.001

        def reset(self, x0, mode):
            self.n = 0

        def step(self, t, x, mode):
            self.n += 1
            return 0.0

    four, three = Four(), Three()
    res = run_episode(sc, params, duration_s=2.0, controller=four, keep_columns=True)
    got = np.array(four.refs)
    assert np.array_equal(got[:, :2], res.columns["x_ref"])
    assert np.array_equal(got, sc.reference.samples(0, len(got), 0.001))
    assert four.limits is sc.limits and four.limits.joint_range_rad == (-1.2, 1.2)
    run_episode(sc, params, duration_s=0.5, controller=three)
    assert three.n == 500


@pytest.mark.parametrize("name", ["lqr", "pid", "adrc", "smc", "mpc", "hinf"])
def test_shipped_baselines_run_the_tracking_scenario(name, tmp_path, capsys):
    rc = main(["run", "--scenario", "example2_tracking", "--controller",
               str(ROOT / "controllers" / f"{name}.toml"), "--duration", "5", "--out",
               str(tmp_path), "--no-rrd", "--no-mcap", "--no-figure", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["status"] == "ok", out
    for key in ("track_err_rms", "track_err_peak", "settle_times_s", "limit_violations",
                "limit_violation_max_rad", "time_at_limit_s"):
        assert key in out, key
    assert math.isfinite(out["track_err_rms"]) and out["limit_violations"] == 0


def test_baselines_keep_their_regulation_bits_with_a_zero_reference():
    from arm_testbed.control.adrc import LinearADRC
    from arm_testbed.control.hinf import HinfStateFeedback
    from arm_testbed.control.lqr import PerModeLQR
    from arm_testbed.control.mpc import LinearMPC
    from arm_testbed.control.pid import AntiWindupPID
    from arm_testbed.control.plugin import read_params
    from arm_testbed.control.smc import BoundaryLayerSMC

    zero = np.zeros(3)
    for cls, f in ((PerModeLQR, "lqr"), (AntiWindupPID, "pid"), (LinearADRC, "adrc"),
                   (BoundaryLayerSMC, "smc"), (LinearMPC, "mpc"), (HinfStateFeedback, "hinf")):
        kw = read_params(ROOT / "controllers" / f"{f}.toml")[0]
        a, b = cls(**kw), cls(**kw)
        x0 = np.array([0.8, 0.0])
        a.reset(x0, 0)
        b.reset(x0, 0)
        for k, x in enumerate(np.array([[0.8, 0.0], [0.79, -0.3], [0.0, 0.0], [-0.2, 0.4]])):
            ua, ub = a.step(k * 1e-3, x, k % 3), b.step(k * 1e-3, x, k % 3, zero)
            assert np.float64(ua).tobytes() == np.float64(ub).tobytes(), (f, k)


# -- joint limits --------------------------------------------------------------------------------
class Push:
    """A constant torque (N·m) towards the upper limit."""

    period_s = 0.001

    def __init__(self, tau: float = 2.0) -> None:
        self.tau = tau

    def reset(self, x0, mode):
        pass

    def step(self, t, x, mode):
        return self.tau


def test_mujoco_limit_constraint_stops_the_arm_and_is_measured(tmp_path):
    _, params = load_setup("example2_tracking", None)
    free = _steps_scenario(tmp_path, "max_velocity_rad_s = 10.0")
    limited = _steps_scenario(tmp_path, "joint_range_rad = [-0.3, 0.3]\nmax_velocity_rad_s = 10.0")
    a = run_episode(free, params, duration_s=5.0, controller=Push(), keep_columns=True)
    b = run_episode(limited, params, duration_s=5.0, controller=Push(), keep_columns=True)
    xa, xb = a.columns["x"][:, 0], b.columns["x"][:, 0]
    assert xa.max() > 0.5  # without a range the push carries the arm past 0.3
    assert xb.max() < 0.3 + 0.02 and xb[-1] > 0.28  # with it MuJoCo holds it at the stop
    assert abs(b.columns["x"][-1, 1]) < 1e-2  # at rest against the limit
    m = b.metrics
    over = np.maximum(xb - 0.3, 0.0)
    assert m["limit_violation_max_rad"] == pytest.approx(over.max(), rel=1e-12)
    entries = int(np.count_nonzero((over[1:] > 0) & (over[:-1] == 0)) + (over[0] > 0))
    assert m["limit_violations"] == entries >= 1
    near = np.count_nonzero(xb >= 0.3 - 1e-3)
    assert m["time_at_limit_s"] == pytest.approx(near * 1e-3, rel=1e-12) and near > 1000
    assert a.metrics["limit_violations"] == 0  # only a velocity limit posed: 10 rad/s not hit


def test_stop_on_violation_stops_the_episode(tmp_path):
    _, params = load_setup("example2_tracking", None)
    sc = _steps_scenario(tmp_path, "joint_range_rad = [-0.3, 0.3]\nstop_on_violation = true")
    res = run_episode(sc, params, duration_s=5.0, controller=Push(), keep_columns=True)
    assert res.stop_reason == "limit_violation"
    assert res.columns["x"][-1, 0] <= 0.3 < 0.3 + 0.02
    sc = _steps_scenario(tmp_path, "max_velocity_rad_s = 0.05\nstop_on_violation = true")
    res = run_episode(sc, params, duration_s=5.0, controller=Push(), keep_columns=True)
    assert res.stop_reason == "limit_violation" and np.all(np.abs(res.columns["x"][:, 1]) <= 0.05)


# -- logs ----------------------------------------------------------------------------------------
def test_x_ref_is_logged_read_back_and_verified(tmp_path, capsys):
    from tests.test_telemetry import rrd_rows

    assert main(["run", "--scenario", "example2_tracking", "--duration", "2", "--out",
                 str(tmp_path), "--name", "trk", "--json"]) == 0
    run = json.loads(capsys.readouterr().out)
    assert (tmp_path / "trk.png").stat().st_size > 0  # the figure draws r, ṙ beside the state
    rows = rrd_rows(tmp_path / "trk.rrd")  # Rerun: the reference in the state's panels
    assert rows["/signals/x/x1/ref"] == rows["/signals/x/x2/ref"] == rows["/signals/x/x1"] == 2000
    log = read_log(tmp_path / "trk.mcap")
    assert "/reference" in log.topic_counts
    sc = scenario.load("example2_tracking")
    want = sc.reference.samples(0, 2000, 0.001)[:, :2]
    assert np.array_equal(log.columns["x_ref"], want)
    assert main(["replay", str(tmp_path / "trk.mcap"), "--verify", "--json", "--rrd",
                 str(tmp_path / "replayed.rrd")]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["verify"]["identical"] is True and rep["metrics_match_run"] is True
    for key in ("track_err_rms", "track_err_peak", "settle_times_s", "limit_violations"):
        assert rep[key] == run[key], key
    assert rrd_rows(tmp_path / "replayed.rrd")["/signals/x/x1/ref"] == 2000
    # a regulation run's log has no /reference topic (its bits are as before)
    assert main(["run", "--duration", "0.2", "--out", str(tmp_path), "--name", "reg",
                 "--no-figure"]) == 0
    assert "/reference" not in read_log(tmp_path / "reg.mcap").topic_counts
    assert "/signals/x/x1/ref" not in rrd_rows(tmp_path / "reg.rrd")


def test_sweep_track_err_rms_on_both_engines_equals_the_run(tmp_path, capsys):
    """Per-episode track_err_rms of a tracking sweep: the batched and the one-at-a-time engine
    sum the same rows in the same order through the one accumulator (sim/episode_stats.py), and
    so does `run`'s metrics stream: all three agree exactly."""
    from arm_testbed.sim.montecarlo import sweep

    kw = dict(episodes=2, seed=5, duration_s=2.0)
    a = sweep("example2_tracking", None, {}, engine="batched", **kw)
    b = sweep("example2_tracking", None, {}, engine="episodes", workers=1, **kw)
    assert a.track_err_rms is not None and len(a.track_err_rms) == 2
    np.testing.assert_array_equal(a.track_err_rms, b.track_err_rms)
    assert np.all(np.isfinite(a.track_err_rms)) and np.all(a.track_err_rms > 0)
    assert main(["sweep", "--scenario", "example2_tracking", "--episodes", "2", "--seed", "5",
                 "--duration", "2", "--out", str(tmp_path / "s"), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    per = [e["track_err_rms"] for e in d["per_episode"]]
    assert per == a.track_err_rms.tolist()
    assert (d["track_err_rms_mean"], d["track_err_rms_min"], d["track_err_rms_max"]) == (
        float(np.mean(per)), min(per), max(per))
    for e in d["per_episode"]:
        assert main(["run", "--scenario", "example2_tracking", "--seed", str(e["seed"]),
                     "--duration", "2", "--out", str(tmp_path / "r"), "--no-rrd", "--no-mcap",
                     "--no-figure", "--json"]) == 0
        run = json.loads(capsys.readouterr().out)
        assert run["track_err_rms"] == e["track_err_rms"]


def test_a_regulation_sweep_has_no_track_err_rms(tmp_path, capsys):
    assert main(["sweep", "--scenario", "example2", "--episodes", "2", "--seed", "5",
                 "--duration", "1", "--out", str(tmp_path), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert not [k for k in d if k.startswith("track_err")]
    assert all("track_err_rms" not in e for e in d["per_episode"])
    assert not [k for k in d if k.startswith(("limit_violation", "time_at_limit"))]
    assert not [k for e in d["per_episode"] for k in e if "limit" in k]


LIMIT_KEYS = ("limit_violations", "limit_violation_max_rad", "time_at_limit_s")


def _tight_limits(tmp_path, extra: str = "", x1: float = 0.8) -> str:
    """example2_tracking started at ``x1`` (0.8 rad: beyond a range end at 0.75 rad, MuJoCo
    pushes it back in), with a velocity limit the regulation exceeds."""
    text = TRACK.replace("x = [0.0, 0.0]", f"x = [{x1!r}, 0.0]", 1)
    text = _table(text, "limits", "joint_range_rad = [-1.2, 0.75]\nmax_velocity_rad_s = 0.05"
                  + extra)
    return str(write(tmp_path, "tight.toml", text))


def test_sweep_limit_metrics_on_both_engines_and_a_cluster_equal_the_run(tmp_path, capsys):
    """Per-episode limit metrics of a sweep: both engines and `--cluster local:2` count the
    same rows through the one accumulator (sim/episode_stats.py), and `run` of each episode's
    seed gives the same numbers bit for bit; the summary has their mean/std/min/max."""
    from arm_testbed.sim.montecarlo import sweep

    path = _tight_limits(tmp_path)
    kw = dict(episodes=3, seed=5, duration_s=1.5)
    a = sweep(path, None, {}, engine="batched", **kw)
    b = sweep(path, None, {}, engine="episodes", workers=1, **kw)
    assert a.limits is not None and set(a.limits) == set(LIMIT_KEYS)
    for k in LIMIT_KEYS:
        np.testing.assert_array_equal(a.limits[k], b.limits[k], err_msg=k)
    assert np.all(a.limits["limit_violations"] >= 1)  # it starts beyond the range end
    assert np.all(a.limits["limit_violation_max_rad"] > 0.04)
    assert np.all(a.limits["time_at_limit_s"] > 0)
    sa, sb = a.summary(), b.summary()
    lim = [k for k in sa if k.startswith(LIMIT_KEYS)]
    assert len(lim) == 12 and {k: sa[k] for k in lim} == {k: sb[k] for k in lim}
    cli = ["sweep", "--scenario", path, "--episodes", "3", "--seed", "5", "--duration", "1.5",
           "--json"]
    assert main([*cli, "--out", str(tmp_path / "s")]) == 0
    d = json.loads(capsys.readouterr().out)
    assert main([*cli, "--out", str(tmp_path / "c"), "--cluster", "local:2"]) == 0
    dc = json.loads(capsys.readouterr().out)
    for k in LIMIT_KEYS:
        per = [e[k] for e in d["per_episode"]]
        assert per == a.limits[k].tolist() == [e[k] for e in dc["per_episode"]], k
        want = (float(np.mean(per)), float(np.std(per)), min(per), max(per))
        assert tuple(d[f"{k}_{s}"] for s in ("mean", "std", "min", "max")) == want, k
        assert tuple(dc[f"{k}_{s}"] for s in ("mean", "std", "min", "max")) == want, k
    assert all(isinstance(e["limit_violations"], int) for e in d["per_episode"])
    for e in d["per_episode"]:
        assert main(["run", "--scenario", path, "--seed", str(e["seed"]), "--duration", "1.5",
                     "--out", str(tmp_path / "r"), "--no-rrd", "--no-mcap", "--no-figure",
                     "--json"]) == 0
        run = json.loads(capsys.readouterr().out)
        for k in LIMIT_KEYS:
            assert run[k] == e[k], k
    assert main([*cli[:-1], "--out", str(tmp_path / "t")]) == 0
    assert "joint limits: violations per episode mean" in capsys.readouterr().out


def test_a_sweep_stopped_on_violation_counts_the_failed_episodes(tmp_path, capsys):
    """stop_on_violation: every episode fails (reason limit_violation) and its limit metrics,
    counted over the rows before the stop (the violating tick is not a row: no violation is
    counted), are still reported, as `run` reports them."""
    path = _tight_limits(tmp_path, "\nstop_on_violation = true", x1=0.7495)
    assert main(["sweep", "--scenario", path, "--episodes", "2", "--seed", "5", "--duration",
                 "1", "--out", str(tmp_path / "s"), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["failures"] == 2 and {f["reason"] for f in d["failure_list"]} == {"limit_violation"}
    for e in d["per_episode"]:
        assert e["failed"] and e["limit_violations"] == 0 and e["time_at_limit_s"] > 0
        rc = main(["run", "--scenario", path, "--seed", str(e["seed"]), "--duration", "1",
                   "--out", str(tmp_path / "r"), "--no-rrd", "--no-mcap", "--no-figure", "--json"])
        run = json.loads(capsys.readouterr().out)
        assert rc == 3 and run["status"] == "limit_violation"  # a failed run's exit code
        assert [run[k] for k in LIMIT_KEYS] == [e[k] for k in LIMIT_KEYS]


def test_mpc_takes_its_angle_bounds_from_the_scenarios_limits(tmp_path):
    """MPC's x1 bounds: the scenario's joint_range_rad when posed (given before reset, in a real
    run), else its file's x1_min/x1_max; a range that equals the file's keeps the run's bits."""
    from arm_testbed.control.mpc import LinearMPC
    from arm_testbed.control.plugin import read_params

    kw = read_params(ROOT / "controllers" / "mpc.toml")[0]
    _, params = load_setup("example2_tracking", None)
    tight = _steps_scenario(tmp_path, "joint_range_rad = [-0.5, 0.25]")
    ctrl = LinearMPC(**kw)
    assert ctrl.limits is None and ctrl.x1_bounds == (-1.2, 1.2)
    res = run_episode(tight, params, duration_s=1.0, controller=ctrl, keep_columns=True)
    assert ctrl.limits is tight.limits and ctrl.x1_bounds == (-0.5, 0.25)
    N = ctrl.horizon
    assert np.all(ctrl._l[-N:] <= -0.5 + 1e-12) and np.all(ctrl._u[-N:] <= 0.25 + 1e-12)
    assert np.all(res.columns["x"][:, 0] <= 0.25)  # the step to 0.3 is held below the bound
    free = _steps_scenario(tmp_path, "max_velocity_rad_s = 10.0")  # no range: the file's
    run_episode(free, params, duration_s=0.1, controller=ctrl)
    assert ctrl.x1_bounds == (-1.2, 1.2)
    sc = scenario.load("example2_tracking")  # range ±1.2 = the file's: the same bits
    a = run_episode(sc, params, duration_s=1.0, controller=LinearMPC(**kw), keep_columns=True)
    plain = LinearMPC(**kw)
    plain.__dict__.pop("limits")  # a controller that does not declare limits
    b = run_episode(sc, params, duration_s=1.0, controller=plain, keep_columns=True)
    assert a.columns["u"].tobytes() == b.columns["u"].tobytes()


def test_ablate_and_robustness_tables_list_the_limit_metrics(tmp_path, capsys):
    """On a scenario with [limits] the ablation rows and the robustness cells carry the
    joint-limit metrics (statistics and per episode, equal to each episode's run) and their
    tables a column for them; the regulation scenario's have none (test_experiments.py's
    digests of their keys unchanged)."""
    from arm_testbed.experiments import ablation, robustness

    path = _tight_limits(tmp_path)
    import shlex

    rows = ablation.ablate(path, None, episodes=2, seed=5, duration_s=0.5, workers=1,
                           row_set="network")
    want = []
    for e in rows[0]["per_episode"]:  # each episode's `run` line, run
        argv = shlex.split(e["run"])
        assert argv[:2] == ["arm-testbed", "run"]
        assert main([*argv[1:], "--out", str(tmp_path / "r"), "--no-rrd", "--no-mcap",
                     "--no-figure", "--json"]) == 0
        want.append(json.loads(capsys.readouterr().out))
    for k in LIMIT_KEYS:
        assert [e[k] for e in rows[0]["per_episode"]] == [m[k] for m in want], k
        assert rows[0][f"{k}_min"] <= rows[0][k] <= rows[0][f"{k}_max"]
    assert rows[0]["limit_violations"] >= 1
    assert "limit violations" in ablation.markdown(rows)
    res = robustness.study(path, None, episodes=2, seed=5, duration_s=0.5, workers=1,
                           imperfections=(robustness.BY_NAME["coulomb_friction_Nm"],),
                           labels=["composite"])
    ideal = next(c for c in res["cells"] if c["imperfection"] == "ideal")
    _, params = load_setup(path, None)
    runs = [run_episode(scenario.load(path), params, seed=e["seed"], duration_s=0.5).metrics
            for e in ideal["per_episode"]]
    for k in LIMIT_KEYS:
        assert [e[k] for e in ideal["per_episode"]] == [m[k] for m in runs], k
    assert ideal["limit_violation_max_rad"]["max"] == max(m["limit_violation_max_rad"]
                                                          for m in runs)
    assert "limit violations composite" in robustness.markdown(res)
    plain = ablation.ablate("example2", None, episodes=1, seed=5, duration_s=0.2, workers=1,
                            row_set="network")
    assert not [k for r in plain for k in r if "limit" in k]
    assert "limit violations" not in ablation.markdown(plain)
