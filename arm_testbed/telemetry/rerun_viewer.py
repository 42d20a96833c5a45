"""Driving the Rerun viewer that ships with rerun-sdk from Python, for screenshots and checks on a
machine without a screen or GPU.

Two routes, both on Mesa's software Vulkan driver (lavapipe) when no other Vulkan driver is set:

- **windowed under Xvfb**: the ordinary viewer window (``--renderer vulkan``) on a virtual X
  display that this module starts (``Xvfb -displayfd``, so it picks a free display number), or
  on ``$DISPLAY`` when one is set;
- **headless** (``rerun --headless``): the viewer without an OS window (an offscreen egui
  harness); no X server needed.

Either way the viewer listens on 127.0.0.1 only, on a free port, and is driven with
``rerun.experimental.ViewerClient``: open a file, wait until loading has finished, put the time
cursor at the end, read every view's state (its errors and warnings) and take screenshots of the
whole viewer or of one view. ``Viewer`` is a context manager that stops the viewer and the Xvfb
it started, also on Ctrl-C.

Debian packages: ``xvfb`` (windowed route), ``mesa-vulkan-drivers`` (lavapipe) and
``libvulkan1`` (the Vulkan loader); ``missing_packages`` names those that are absent.
"""

from __future__ import annotations

import ctypes.util
import io
import os
import shutil
import socket
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from arm_testbed.telemetry.rerun_log import RERUN_LOG_FILTER, TIMELINE, rerun_binary

#: Where Debian's mesa-vulkan-drivers puts lavapipe's ICD manifest.
LAVAPIPE_ICDS = (
    Path("/usr/share/vulkan/icd.d/lvp_icd.x86_64.json"),
    Path("/usr/share/vulkan/icd.d/lvp_icd.aarch64.json"),
    Path("/usr/share/vulkan/icd.d/lvp_icd.json"),
)
DEBIAN_PACKAGES = ("xvfb", "mesa-vulkan-drivers", "libvulkan1")
DEFAULT_WINDOW = (1600, 1000)  # logical points
#: How long the viewer's start-up notifications (top right) stay on screen, s.
NOTIFICATION_S = 8.0


class ViewerUnavailable(RuntimeError):
    """The viewer cannot run here (a package is missing, or it did not start)."""


def lavapipe_icd() -> Path | None:
    return next((p for p in LAVAPIPE_ICDS if p.exists()), None)


def _has_vulkan_loader() -> bool:
    if ctypes.util.find_library("vulkan"):
        return True
    return any(Path(d, "libvulkan.so.1").exists()
               for d in ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib", "/lib"))


def missing_packages(*, windowed: bool = True) -> list[str]:
    """The Debian packages of ``DEBIAN_PACKAGES`` this machine lacks for the chosen route (an
    existing ``$DISPLAY`` makes Xvfb unnecessary; ``$VK_ICD_FILENAMES`` names another driver)."""
    missing = []
    if windowed and not os.environ.get("DISPLAY") and shutil.which("Xvfb") is None:
        missing.append("xvfb")
    if not os.environ.get("VK_ICD_FILENAMES") and lavapipe_icd() is None:
        missing.append("mesa-vulkan-drivers")
    if not _has_vulkan_loader():
        missing.append("libvulkan1")
    return missing


def install_hint(missing: list[str]) -> str:
    return f"missing Debian package(s): {', '.join(missing)} (apt-get install -y {' '.join(missing)})"


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _start_xvfb(size: tuple[int, int], started: list) -> str:
    """Xvfb on a display number it picks itself (written to a pipe by ``-displayfd``); the process
    goes into ``started`` at once, so that an interrupt while waiting still stops it."""
    r, w = os.pipe()
    try:
        proc = subprocess.Popen(
            ["Xvfb", "-displayfd", str(w), "-screen", "0", f"{size[0]}x{size[1]}x24", "-nolisten", "tcp"],
            pass_fds=(w,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    finally:
        os.close(w)
    started.append(proc)
    deadline = time.monotonic() + 20.0
    buf = b""
    with os.fdopen(r, "rb", buffering=0) as f:
        os.set_blocking(f.fileno(), False)
        while not buf.endswith(b"\n"):
            if proc.poll() is not None or time.monotonic() > deadline:
                _stop(proc)
                raise ViewerUnavailable("Xvfb did not start")
            try:
                chunk = f.read(64)
            except BlockingIOError:
                chunk = None
            if chunk:
                buf += chunk
            else:
                time.sleep(0.05)
    return f":{int(buf.strip())}"


def _stop(proc: subprocess.Popen | None, timeout_s: float = 5.0) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


@dataclass
class ViewState:
    view_id: str
    view_class: str
    name: str
    origin: str
    visible: bool
    reports: list  # (severity, summary, details)


class Viewer:
    """A Rerun viewer process on 127.0.0.1, driven with ``rerun.experimental.ViewerClient``.

    ``headless=False``: the windowed viewer under Xvfb (or ``$DISPLAY``); ``True``: ``rerun
    --headless``. ``window`` is the window size in logical points."""

    def __init__(self, *, headless: bool = False, window: tuple[int, int] = DEFAULT_WINDOW,
                 start_timeout_s: float = 60.0) -> None:
        self.headless = headless
        self.window = window
        self.start_timeout_s = start_timeout_s
        self._xvfb: subprocess.Popen | None = None
        self._proc: subprocess.Popen | None = None
        self.client = None
        self.log_path: Path | None = None

    # -- lifetime -----------------------------------------------------------------------------
    def __enter__(self) -> Viewer:
        try:
            self.start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def start(self) -> None:
        missing = missing_packages(windowed=not self.headless)
        if missing:
            raise ViewerUnavailable(install_hint(missing))
        env = dict(os.environ)
        icd = lavapipe_icd()
        if not env.get("VK_ICD_FILENAMES") and icd is not None:
            env["VK_ICD_FILENAMES"] = str(icd)
        env.setdefault("XDG_RUNTIME_DIR", _runtime_dir())
        if env.get("RUST_LOG") == RERUN_LOG_FILTER:  # ours, for the SDK's file sink: not the viewer's
            del env["RUST_LOG"]
        cmd = [*rerun_binary(), "--bind", "127.0.0.1", "--port", str(_free_port()), "--hide-welcome-screen",
               "--window-size", f"{self.window[0]}x{self.window[1]}"]
        self.port = int(cmd[cmd.index("--port") + 1])
        if self.headless:
            cmd.append("--headless")
        else:
            cmd += ["--renderer", "vulkan"]
            if not env.get("DISPLAY"):
                started: list = []
                try:
                    env["DISPLAY"] = _start_xvfb(self.window, started)
                finally:
                    self._xvfb = started[0] if started else None
        import tempfile

        log = tempfile.NamedTemporaryFile(prefix="arm_testbed_rerun_", suffix=".log", delete=False)  # noqa: SIM115
        self.log_path = Path(log.name)
        self._proc = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=log, stderr=log,
                                      start_new_session=True)
        log.close()
        self._connect()

    def _connect(self) -> None:
        from arm_testbed.telemetry.rerun_log import import_rerun_quietly

        import_rerun_quietly()
        from rerun.experimental import ViewerClient

        deadline = time.monotonic() + self.start_timeout_s
        last = None
        while time.monotonic() < deadline:
            if self._proc.poll() is not None:
                raise ViewerUnavailable(f"the Rerun viewer exited ({self._proc.returncode}) while starting: "
                                        f"{self.log_tail()}")
            try:
                client = ViewerClient(f"rerun+http://127.0.0.1:{self.port}/proxy")
                client.get_state()
                self.client = client
                return
            except Exception as exc:  # noqa: BLE001 - not up yet
                last = exc
                time.sleep(0.25)
        raise ViewerUnavailable(
            f"the Rerun viewer did not answer within {self.start_timeout_s:.0f} s ({last})")

    def stop(self) -> None:
        """Stop the viewer and the Xvfb this started; remove the viewer's log. Idempotent."""
        self.client = None
        _stop(self._proc)
        _stop(self._xvfb)
        self._proc = self._xvfb = None
        if self.log_path is not None:
            self.log_path.unlink(missing_ok=True)
            self.log_path = None

    def log_tail(self, n: int = 2000) -> str:
        if self.log_path is None or not self.log_path.exists():
            return ""
        return self.log_path.read_text(errors="replace")[-n:]

    def alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    # -- driving ------------------------------------------------------------------------------
    def open(self, path: Path, *, timeout_s: float = 120.0) -> object:
        """Open a recording and wait until the viewer has loaded all of it; returns the recording
        (``rerun.experimental.Recording``) with its timelines."""
        path = Path(path).resolve()
        result = self.client.open(str(path))
        deadline = time.monotonic() + timeout_s
        while True:
            if not self.alive():
                raise ViewerUnavailable(f"the Rerun viewer exited while loading {path}: {self.log_tail()}")
            state = self.client.get_state()
            recs = [r for r in state.recordings if r.store_id in result.store_ids] or state.recordings
            if not state.loading and recs and recs[0].timelines:
                return recs[0]
            if time.monotonic() > deadline:
                raise ViewerUnavailable(f"{path} still loading after {timeout_s:.0f} s")
            time.sleep(0.2)

    def show_time(self, t_ns: int, timeline: str = TIMELINE) -> None:
        """Pause the playback with the time cursor at ``t_ns`` (a duration timeline)."""
        self.client.set_time(timeline, duration=np.timedelta64(int(t_ns), "ns"), play_state="paused")

    def views(self) -> list[ViewState]:
        state = self.client.get_state()
        return [ViewState(v.view_id, v.view_class, v.name, v.origin, v.visible,
                          [(r.severity, r.summary, r.details) for r in v.reports]) for v in state.views]

    def errors(self) -> list[str]:
        """Error lines of the viewer's own log (``ViewerClient.get_logs``)."""
        return [f"{e.target}: {e.message}" for e in self.client.get_logs() if e.level.upper() == "ERROR"]

    def screenshot(self, view_id: str | None = None, attempts: int = 3) -> bytes:
        """A PNG of the whole viewer, or of one view. ViewerClient gives up after 15 s; on a
        loaded machine a software-rendered frame can take that long, so it is asked again."""
        for i in range(attempts):
            try:
                return self.client.take_screenshot(view_id)
            except Exception:
                if i == attempts - 1 or not self.alive():
                    raise
        raise AssertionError("unreachable")


def _runtime_dir() -> str:
    import tempfile

    d = Path(tempfile.gettempdir()) / f"arm_testbed_xdg_{os.getuid()}"
    d.mkdir(mode=0o700, exist_ok=True)
    return str(d)


def png_pixels(png: bytes) -> np.ndarray:
    """An (h, w, 3) uint8 array of a PNG."""
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def coloured_pixels(rgb: np.ndarray, min_chroma: int = 60) -> np.ndarray:
    """Mask of saturated pixels: the plotted series and the mode-coloured payload (the viewer's
    own chrome, grid and text are grey)."""
    a = rgb.astype(np.int16)
    return (a.max(axis=2) - a.min(axis=2)) >= min_chroma


def screenshot_recording(path: Path, out: Path, *, headless: bool = False,
                         window: tuple[int, int] = DEFAULT_WINDOW, at_end: bool = True,
                         settle_s: float = NOTIFICATION_S) -> dict:
    """Open ``path`` in a fresh viewer, wait for it to load, put the time cursor at the end of the
    ``sim_time`` timeline and write a PNG of the whole viewer to ``out``. Returns what was seen:
    the views with their reports and the viewer's error log lines."""
    with Viewer(headless=headless, window=window) as v:
        rec = v.open(path)
        tl = next((t for t in rec.timelines if t.name == TIMELINE), None)
        if at_end and tl is not None and tl.end is not None:
            v.show_time(tl.end)
        time.sleep(settle_s)  # the start-up notifications fade out
        views = v.views()
        png = v.screenshot()
        errors = v.errors()
    tmp = Path(str(out) + ".part")
    tmp.write_bytes(png)
    tmp.replace(out)
    return {"views": [{"name": s.name, "class": s.view_class, "reports": s.reports} for s in views],
            "errors": errors, "route": "headless" if headless else "xvfb"}
