"""Recordings checked in the real clients: the Rerun 0.41 viewer that ships with rerun-sdk (its
`--test-receive` ingest, `--headless`, and the windowed viewer under Xvfb with Mesa's software
Vulkan driver, driven with `rerun.experimental.ViewerClient`), the MCAP validator of pymcap-cli
(`doctor`), and the shipped Foxglove/Lichtblick layout against the topics and fields the MCAP
really has.

The viewer tests need the Debian packages mesa-vulkan-drivers and libvulkan1, the windowed ones
xvfb too (marked ``system_packages``, tests/conftest.py): without them they are skipped, naming
the apt-get line, unless ARM_TESTBED_REQUIRE_VIEWER=1 (set by `.ci/run`, which installs them),
then they fail. They open the main job's recording too (the newest `logs/*.rrd`, written by the
README quick start's `arm-testbed run`) when there is one."""

from __future__ import annotations

import json
import os
import re
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, cli, env_tool

from arm_testbed import paths
from arm_testbed.cli import main
from arm_testbed.telemetry import mcap_log
from arm_testbed.telemetry import rerun_log as rl
from arm_testbed.telemetry import rerun_viewer as rv
from arm_testbed.telemetry.mcap_read import read_log

DURATION = "3"  # three 1 s chunks; the mode switches at least once with seed 1
LAYOUT = ROOT / "docs" / "foxglove_layout.json"
#: The windowed test's viewer size (logical points): smaller than view --screenshot's 1600x1000,
#: because lavapipe's time per frame grows with the pixels and each panel is a frame.
TEST_WINDOW = (1280, 800)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> dict[str, Path]:
    """What the product writes: `run`'s .mcap and .rrd, and `replay --rrd`'s .rrd from the MCAP."""
    out = tmp_path_factory.mktemp("viewer")
    r = cli("run", "--duration", DURATION, "--out", str(out), "--no-figure", "--name", "short", "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    replayed = out / "replayed.rrd"
    r = cli("replay", s["mcap"], "--rrd", str(replayed))
    assert r.returncode == 0, r.stderr
    return {"mcap": Path(s["mcap"]), "rrd": Path(s["rrd"]), "replayed_rrd": replayed}


def main_job_files(suffix: str) -> list[Path]:
    """The main job's newest complete log of that kind in logs/, if the main job ran here."""
    files = sorted((p for p in paths.LOGS.glob(f"*{suffix}") if p.is_file()), key=lambda p: p.stat().st_mtime)
    return files[-1:]


#: The Debian packages of the viewer tests: the headless viewer (Mesa's lavapipe and the Vulkan
#: loader), the windowed one (and Xvfb; always our own Xvfb, $DISPLAY is not used).
HEADLESS = pytest.mark.system_packages("mesa-vulkan-drivers", "libvulkan1")
WINDOWED = pytest.mark.system_packages("xvfb", "mesa-vulkan-drivers", "libvulkan1")


def test_ci_installs_and_requires_the_packages_the_tests_skip_without():
    """.ci/run installs every Debian package a ``system_packages`` test checks for, and sets
    ARM_TESTBED_REQUIRE_VIEWER=1 so that none of those tests is skipped there."""
    from conftest import REQUIRE_VIEWER_ENV, _debian_packages

    ci = (ROOT / ".ci" / "run").read_text()
    m = re.search(r"^packages=\(([^)]*)\)$", ci, re.M)
    assert m and set(m.group(1).split()) == set(_debian_packages())
    assert re.search(rf"^export {REQUIRE_VIEWER_ENV}=1$", ci, re.M)


# -- names the viewer can draw -------------------------------------------------------------------
def test_every_rerun_name_is_ascii():
    bp = rl.blueprint(2, {"link_length_m": 0.2, "payload_radius_m": [0.05]})
    names = list(rl.VIEW_NAMES.values()) + [n for ns in rl.SERIES_NAMES.values() for n in ns]
    assert all(n.isascii() for n in names), [n for n in names if not n.isascii()]
    assert bp is not None
    # every Rerun-side string literal in the writer is ASCII too (entity paths, events, names)
    src = Path(rl.__file__).read_text()
    code = re.sub(r'"""[\s\S]*?"""', "", src)  # docstrings may keep the paper's notation
    code = "\n".join(line.split("#", 1)[0] for line in code.splitlines())
    literals = re.findall(r'"([^"\n]*)"', code)
    assert all(s.isascii() for s in literals), [s for s in literals if not s.isascii()]


def test_camera_frames_the_whole_reach():
    g = {"link_length_m": 0.2, "payload_radius_m": [0.05, 0.037, 0.042]}
    eye = rl.camera(g)
    assert eye["reach_m"] == pytest.approx(0.25)
    d = float(np.linalg.norm(np.subtract(eye["position"], eye["look_target"])))
    # looking along the hinge axis (y) at the pivot, the reach disc inside a 60 deg field of view
    assert eye["position"][0] == 0.0 and eye["position"][2] == 0.0 and eye["look_target"] == [0.0, 0.0, 0.0]
    assert eye["reach_m"] / (d * np.tan(np.radians(30))) < 0.9


# -- ingest without a display, and the MCAP validator ---------------------------------------------
def rerun_test_receive(path: Path) -> subprocess.CompletedProcess:
    # RUST_LOG=info: the "Successfully ingested" line is an info line (arm_testbed sets a
    # warn-level RUST_LOG for its own process, which subprocesses inherit)
    env = dict(os.environ, RERUN_PANIC_ON_WARN="1", RUST_LOG="info")
    # a port of our own: with the default port taken by someone's viewer, the CLI would hand the
    # file to that viewer and exit 0 without ingesting anything itself
    port = str(rv._free_port())
    return subprocess.run([str(env_tool("rerun")), "--test-receive", "--bind", "127.0.0.1", "--port", port,
                           str(path)], capture_output=True, text=True, timeout=120, env=env)


def test_rerun_ingests_every_recording(recordings):
    files = [*recordings.values(), *main_job_files(".rrd"), *main_job_files(".mcap")]
    for path in files:
        r = rerun_test_receive(path)
        out = r.stdout + r.stderr
        assert r.returncode == 0, (path, out[-2000:])
        m = re.search(r"Successfully ingested (\d+) messages", out)
        assert m and int(m.group(1)) > 0, (path, out[-2000:])


def test_pymcap_doctor_finds_no_errors(recordings):
    # the 3 s log only: doctor takes minutes on the 39 MB main log on 2 cores
    r = subprocess.run([str(env_tool("pymcap-cli")), "doctor", "--format", "jsonl", str(recordings["mcap"])],
                       capture_output=True, text=True, timeout=180, cwd=ROOT)
    lines = [json.loads(line) for line in r.stdout.splitlines() if line.startswith("{")]
    summary = [x for x in lines if x.get("type") == "summary"]
    assert summary, r.stdout[-2000:] + r.stderr[-2000:]
    assert summary[0]["errors"] == 0, [x for x in lines if x.get("severity") == "error"]
    assert summary[0]["complete"] is True
    # no warning: the last chunk (the closing /run/log lines), too small for LZ4 to shrink, is
    # stored uncompressed (doctor's info MIXED_COMPRESSION_TYPES says so)
    warnings = [x for x in lines if x.get("severity") == "warning"]
    assert not warnings, warnings


# -- the viewer, headless and windowed ------------------------------------------------------------
PLOTS = {"x1", "x2", rl.VIEW_NAMES["mode"], rl.VIEW_NAMES["d0"], rl.VIEW_NAMES["f"], rl.VIEW_NAMES["u"]}


def check_views(v: rv.Viewer, *, ours: bool = True) -> dict[str, rv.ViewState]:
    """No view reports an error, the viewer logged none. ``ours``: the recording was written by
    this code (the names are those of ``rerun_log``); the main job's file in logs/ may be older,
    so for it only the eight views are required."""
    views = {s.name: s for s in v.views()}
    if ours:
        assert set(views) == PLOTS | {rl.VIEW_NAMES["arm"], rl.VIEW_NAMES["events"]}
        assert all(name.isascii() for name in views)
    else:
        assert len(views) == len(PLOTS) + 2, sorted(views)
    for s in views.values():
        assert s.visible, s.name
        assert not [r for r in s.reports if r[0] == "error"], (s.name, s.reports)
    assert v.errors() == []
    return views


def check_plot_not_blank(v: rv.Viewer, view: rv.ViewState, settle_s: float = 20.0) -> None:
    # a software-rendered viewer on a loaded machine may not have drawn the whole series at the
    # first frame after the time cursor moved: look again until it has, or settle_s has passed
    deadline = time.monotonic() + settle_s
    while True:
        rgb = rv.png_pixels(v.screenshot(view.view_id))
        h, w, _ = rgb.shape
        if rv.coloured_pixels(rgb).sum() >= w or time.monotonic() > deadline:
            break
        time.sleep(1.0)
    assert rgb.std() > 5.0, view.name  # not a flat rectangle
    # the series are drawn in saturated colours (the grid, axes and text are grey): at least one
    # series crossing the whole width, far more than the legend's dots
    assert rv.coloured_pixels(rgb).sum() >= w, (view.name, int(rv.coloured_pixels(rgb).sum()), w)


def check_arm_inside(v: rv.Viewer, view: rv.ViewState) -> None:
    """The payload (mode-coloured), the link and the pivot (near white) are inside the 3D view."""
    rgb = rv.png_pixels(v.screenshot(view.view_id))
    h, w, _ = rgb.shape
    ys, xs = np.nonzero(rv.coloured_pixels(rgb, 80))
    assert len(xs) > 200, "no payload drawn"
    margin = 4
    assert xs.min() > margin and ys.min() > margin + 20 and xs.max() < w - margin and ys.max() < h - margin, \
        (xs.min(), xs.max(), ys.min(), ys.max(), w, h)
    bright = np.nonzero(rgb.min(axis=2) > 200)
    assert len(bright[0]) > 20, "no pivot drawn"
    # the payload takes a modest part of the view: the framing is not a close-up
    assert (xs.max() - xs.min()) < 0.5 * w and (ys.max() - ys.min()) < 0.5 * h


def mode_times_ns(mcap: Path) -> list[int]:
    """One time inside each mode the run visited (the middle of its first stay)."""
    log = read_log(mcap)
    t, mode = log.columns["t"], log.columns["mode"]
    out = []
    for m in np.unique(mode):
        idx = np.flatnonzero(mode == m)
        run_end = idx[np.flatnonzero(np.diff(idx) > 1)[0]] if np.any(np.diff(idx) > 1) else idx[-1]
        out.append(int(round(0.5 * (t[idx[0]] + t[run_end]) * 1e9)))
    return out


@HEADLESS
def test_headless_viewer_loads_the_recording(recordings):
    """`rerun --headless` (it panicked on a glyph its font lacks) loads the short run's recording
    (its name, the sim_time timeline, no view error, every plot panel drawn) and the main job's
    (no view error)."""
    with rv.Viewer(headless=True) as v:
        rec = v.open(recordings["rrd"])
        assert rec.location.endswith("recording_id=short")  # the recording's name
        tl = next(t for t in rec.timelines if t.name == rl.TIMELINE)
        assert tl.time_type == "duration" and tl.end == pytest.approx(float(DURATION) * 1e9, abs=2e6)
        v.show_time(tl.end)
        views = check_views(v)
        for name in PLOTS:
            check_plot_not_blank(v, views[name])
        for rrd in main_job_files(".rrd"):  # and the main job's, when it ran here
            v.open(rrd, timeout_s=90)
            check_views(v, ours=False)
        assert v.alive()


def windowed_recording(recordings) -> tuple[Path, Path | None, bool]:
    """The main job's newest recording (and its log) when the main job ran here (CI: the README
    quick start runs it before the suite), else the short run's: one viewer session keeps the
    test within about a minute on two cores."""
    for rrd in main_job_files(".rrd"):
        mcap = rrd.with_suffix(".mcap")
        return rrd, (mcap if mcap.exists() else None), False
    return recordings["rrd"], recordings["mcap"], True


@WINDOWED
def test_windowed_viewer_under_xvfb_shows_every_panel(recordings):
    """The screenshot test: the windowed viewer (Xvfb + lavapipe) loads the main job's recording
    (or the short run's) with no view error; every plot has its series drawn; the arm is framed
    whole in every mode the run visited."""
    env_display = os.environ.pop("DISPLAY", None)  # always on our own Xvfb
    try:
        rrd, mcap, ours = windowed_recording(recordings)
        with rv.Viewer(headless=False, window=TEST_WINDOW) as v:
            rec = v.open(rrd, timeout_s=90)
            tl = next(t for t in rec.timelines if t.name == rl.TIMELINE)
            v.show_time(tl.end)
            views = check_views(v, ours=ours)
            by_class = {"3D": [], "TimeSeries": []}
            for s in views.values():
                by_class.setdefault(s.view_class, []).append(s)
            assert len(by_class["TimeSeries"]) == len(PLOTS) and len(by_class["3D"]) == 1
            for view in by_class["TimeSeries"]:
                check_plot_not_blank(v, view)
            for t_ns in (mode_times_ns(mcap) if mcap is not None else [tl.end]):
                v.show_time(t_ns)
                check_arm_inside(v, by_class["3D"][0])
            assert v.errors() == []
    finally:
        if env_display is not None:
            os.environ["DISPLAY"] = env_display


@WINDOWED
def test_view_screenshot_command(recordings, tmp_path):
    png = tmp_path / "shot.png"
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    r = subprocess.run([*cli_cmd(), "view", str(recordings["rrd"]), "--screenshot", str(png), "--json"],
                       capture_output=True, text=True, timeout=120, cwd=ROOT, env=env)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["ok"] and s["route"] == "xvfb" and s["png"] == str(png) and len(s["views"]) == 8
    rgb = rv.png_pixels(png.read_bytes())
    assert rgb.shape[:2] == (1000, 1600) or rgb.shape[:2] == (2000, 3200)
    assert rgb.std() > 5.0
    assert not list(tmp_path.glob("*.part"))


def cli_cmd() -> list[str]:
    import sys

    return [sys.executable, "-m", "arm_testbed.cli"]


def test_view_screenshot_names_missing_packages(recordings, tmp_path):
    empty = tmp_path / "bin"
    empty.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "VK_ICD_FILENAMES")}
    env["PATH"] = str(empty)  # no Xvfb on the PATH
    png = tmp_path / "shot.png"
    r = subprocess.run([*cli_cmd(), "view", str(recordings["rrd"]), "--screenshot", str(png)],
                       capture_output=True, text=True, timeout=60, cwd=ROOT, env=env)
    assert r.returncode == 2
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "xvfb" in err[0] and "apt-get install" in err[0], r.stderr
    assert not png.exists()
    r = cli("view", str(recordings["rrd"]), "--screenshot", str(tmp_path / "shot.txt"))
    assert r.returncode == 2 and ".png" in r.stderr and len(r.stderr.strip().splitlines()) == 1


# -- the shipped Foxglove / Lichtblick layout -------------------------------------------------------
# Checked against Lichtblick 1.28's sources (LayoutData in CurrentLayoutContext/actions.ts, the 3D
# panel's RendererConfig in ThreeDeeRender/IRenderer.ts and CameraStateSettings.ts, PlotConfig in
# Plot/utils/config.ts, the Log panel's Config in Log/types.ts); not loaded in the app here.
PANEL_TYPES = {"3D", "Plot", "RosOut", "RawMessages", "StateTransitions"}


def layout_leaves(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert set(node) >= {"first", "second", "direction"} and node["direction"] in ("row", "column")
    assert 0 < node.get("splitPercentage", 50) < 100
    return layout_leaves(node["first"]) + layout_leaves(node["second"])


def message_fields() -> dict[str, set[str]]:
    fields = {topic: {f for f, _, _ in fs}
              for topic, _, fs in (*mcap_log.SIGNAL_TOPICS, mcap_log.LOAD_TOPIC,
                                   mcap_log.REF_TOPIC)}
    return fields


def test_foxglove_layout_matches_the_log(recordings, tmp_path):
    doc = json.loads(LAYOUT.read_text())
    assert set(doc) >= {"configById", "layout", "globalVariables", "playbackConfig"}
    assert doc.get("version", 1) <= 1  # Lichtblick's MAX_SUPPORTED_LAYOUT_VERSION
    leaves = layout_leaves(doc["layout"])
    assert sorted(leaves) == sorted(doc["configById"])  # every panel placed, none dangling
    assert {k.split("!", 1)[0] for k in leaves} <= PANEL_TYPES
    log = read_log(recordings["mcap"])
    topics = set(log.topic_counts)
    # the load torque's topic is in the logs of runs that pose a load: one such log's topics too
    assert main(["run", "--scenario", "scenarios/example2_uncertain.toml", "--duration", "0.5",
                 "--out", str(tmp_path), "--name", "load", "--no-rrd", "--no-figure"]) == 0
    topics |= set(read_log(tmp_path / "load.mcap").topic_counts)
    # the reference's topic is in the logs of tracking runs: one such log's topics too
    assert main(["run", "--scenario", "example2_tracking", "--duration", "0.5",
                 "--out", str(tmp_path), "--name", "track", "--no-rrd", "--no-figure"]) == 0
    topics |= set(read_log(tmp_path / "track.mcap").topic_counts)
    fields = message_fields()

    # the Fig. 8 plots (and u vs sat(u)): every series is a topic.field[index] the log has
    plotted = set()
    for pid, cfg in doc["configById"].items():
        if not pid.startswith("Plot!"):
            continue
        assert cfg["xAxisVal"] == "timestamp" and cfg["paths"]
        # a legend on top is sidebarDimension px tall: 240 px left the plots a strip in the app
        assert cfg["legendDisplay"] != "top" or cfg["sidebarDimension"] <= 60, pid
        for p in cfg["paths"]:
            m = re.fullmatch(r"(/[\w/]+)\.(\w+)(\[\d+\])?", p["value"])
            assert m, p["value"]
            assert m.group(1) in topics and m.group(2) in fields[m.group(1)], p["value"]
            assert p["enabled"] and p["timestampMethod"] == "receiveTime"
            plotted.add(p["value"])
    assert {"/arm/state.x[0]", "/arm/state.x[1]", "/arm/state.mode", "/disturbance.d0",
            "/controller/observer.d0_hat", "/disturbance.f_x", "/controller/network.nn",
            "/controller/command.u", "/controller/command.sat_u", "/disturbance/load.d_load",
            "/reference.x_ref[0]", "/reference.x_ref[1]"} <= plotted

    # the Log panel shows /run/log
    logs = [c for k, c in doc["configById"].items() if k.startswith("RosOut!")]
    assert len(logs) == 1 and logs[0]["topicToRender"] == mcap_log.LOG_TOPIC in topics

    # the 3D panel: /arm/scene on, in the world frame, camera framed on the arm
    (three,) = [c for k, c in doc["configById"].items() if k.startswith("3D!")]
    assert three["topics"][mcap_log.SCENE_TOPIC]["visible"] is True and mcap_log.SCENE_TOPIC in topics
    assert three["followTf"] == mcap_log.WORLD_FRAME
    cam = three["cameraState"]
    assert set(cam) == {"distance", "perspective", "phi", "target", "targetOffset", "targetOrientation",
                        "thetaOffset", "fovy", "near", "far"}
    reach = float(log.geometry["link_length_m"]) + max(log.geometry["payload_radius_m"])
    # CameraStateSettings: position = spherical(distance, phi, -thetaOffset) turned +90 deg about x,
    # i.e. (d sin(phi) sin(theta), -d sin(phi) cos(theta), d cos(phi)): thetaOffset 0 looks along +y,
    # the hinge axis, so the swing plane x-z faces the camera
    assert cam["perspective"] and cam["thetaOffset"] == 0 and 60 <= cam["phi"] <= 90
    assert cam["target"] == [0, 0, 0] and cam["targetOffset"] == [0, 0, 0]
    half_height = cam["distance"] * np.tan(np.radians(cam["fovy"] / 2))
    assert 0.5 < reach / half_height < 0.9  # the whole reach disc fits, and fills most of the height
    assert cam["near"] < cam["distance"] - reach and cam["far"] > cam["distance"] + reach
    tf = three["scene"]["transforms"]
    # readable frame labels: a label is labelSize x labelScaleFactor metres tall; checked in
    # Lichtblick 1.28 (docs/lichtblick_check.py): 0.01 m (the first layout) was a few unreadable
    # pixels, 0.025 m reads well, and one tenth of the reach does not cover the arm
    label_m = tf["labelSize"] * three["scene"].get("labelScaleFactor", 1.0)
    assert 0.06 * reach <= label_m <= 0.1 * reach and tf["axisScale"] * 0.2 <= 0.5 * reach
    assert tf["enablePreloading"] is True and tf["maxPreloadMessages"] >= 70_000  # the 70 s run's poses


@WINDOWED
def test_view_screenshot_stops_on_sigint(recordings, tmp_path):
    """Ctrl-C while the viewer loads: exit 130 within a second or two, the viewer and Xvfb gone,
    no PNG."""
    import signal
    import time

    import psutil

    png = tmp_path / "shot.png"
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    proc = subprocess.Popen([*cli_cmd(), "view", str(recordings["rrd"]), "--screenshot", str(png)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env)
    children: list = []
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(children) < 2:  # Xvfb and the viewer
        time.sleep(0.2)
        children = psutil.Process(proc.pid).children(recursive=True)
    assert len(children) >= 2, [c.name() for c in children]
    proc.send_signal(signal.SIGINT)
    t0 = time.monotonic()
    out, err = proc.communicate(timeout=30)
    assert time.monotonic() - t0 < 8.0  # stopping the viewer (SIGTERM, then SIGKILL after 5 s)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    gone, alive = psutil.wait_procs(children, timeout=5)
    assert not alive, [c.name() for c in alive]
    assert not png.exists() and not list(tmp_path.glob("*.part"))
