"""`arm-testbed view` where no window can open: one line saying what to do instead (exit 2,
nothing of Rerun's); a viewer that crashes: our line, then a short excerpt of its error;
`--connect`: the recording sent to a viewer that is already running."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import pytest

from arm_testbed.telemetry.rerun_log import rerun_binary
from tests.conftest import ROOT, cli


@pytest.fixture(scope="module")
def rrd(tmp_path_factory):
    out = tmp_path_factory.mktemp("view")
    r = cli("run", "--duration", "0.3", "--out", str(out), "--name", "v", "--no-figure",
            "--no-mcap")
    assert r.returncode == 0, r.stderr
    return out / "v.rrd"


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items()
           if k not in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET", "RUST_LOG")}
    return {**env, **extra}


def _view(*args, env) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "arm_testbed.cli", "view", *args],
                          capture_output=True, text=True, cwd=ROOT, env=env, timeout=120)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="DISPLAY is an X11/Wayland thing")
def test_no_display_is_one_line_naming_screenshot_and_connect(rrd):
    r = _view(str(rrd), env=_env())
    assert r.returncode == 2
    assert r.stdout == "" and r.stderr.count("\n") == 1, r.stderr
    assert "no display found" in r.stderr and "--screenshot OUT.png" in r.stderr
    assert "--connect" in r.stderr and str(rrd) in r.stderr
    assert "\x1b[" not in r.stderr and "gRPC" not in r.stderr


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="an X display that is not there")
def test_a_crashing_viewer_gives_our_line_then_a_short_excerpt(rrd):
    r = _view(str(rrd), env=_env(DISPLAY=":987"))  # no X server there: the viewer exits
    assert r.returncode == 1, (r.returncode, r.stderr)
    lines = r.stderr.splitlines()
    assert lines[0].startswith("arm-testbed view: the Rerun viewer stopped with exit code")
    assert 2 <= len(lines) <= 4, r.stderr
    assert "\x1b[" not in r.stderr and "Listening for gRPC" not in r.stderr
    assert ".rs:" not in r.stderr  # not a path on the machine that built Rerun


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_connect_sends_the_recording_to_a_running_viewer(rrd, tmp_path):
    """A `rerun --serve-grpc` on a loopback port stands in for a viewer elsewhere: it saves
    what it receives to an .rrd."""
    port = _free_port()
    got = tmp_path / "received.rrd"
    server = subprocess.Popen([*rerun_binary(), "--serve-grpc", "--port", str(port), "--save",
                               str(got)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                break
            except OSError:
                time.sleep(0.2)
        r = _view(str(rrd), "--connect", f"rerun+http://127.0.0.1:{port}/proxy", env=_env())
        assert r.returncode == 0, r.stderr
        assert "sent" in r.stdout
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not (got.exists() and got.stat().st_size > 1000):
            time.sleep(0.2)
    finally:
        server.terminate()
        server.wait(timeout=30)
    assert got.exists() and got.stat().st_size > 1000


def test_connect_to_nobody_is_one_line(rrd):
    port = _free_port()
    r = _view(str(rrd), "--connect", str(port), env=_env())
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert f"127.0.0.1:{port}" in r.stderr and "--connect" in r.stderr
