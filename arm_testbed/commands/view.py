"""`arm-testbed view FILE.rrd`: open a recording in the Rerun viewer shipped with rerun-sdk;
`--screenshot OUT.png`: a picture of it on a machine without a screen (Xvfb + Mesa's software
Vulkan, or `--headless`); `--connect [URL]`: send it to a viewer running elsewhere. Without a
display (Linux: DISPLAY and WAYLAND_DISPLAY unset) it says so in one line and exits 2; a viewer
that crashes gives our line and a short excerpt of its error, not its log.

An MCAP log opens too (Rerun imports MCAP), but Rerun draws neither the arm nor plots from it:
`arm-testbed replay LOG.mcap --rrd OUT.rrd` makes the recording with the 3D arm and the panels."""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import subprocess
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path

from arm_testbed.errors import InputError

VIEWABLE = (".rrd", ".rbl", ".mcap")


def viewer_command(path: Path) -> list[str]:
    from arm_testbed.telemetry.rerun_log import rerun_binary

    return [*rerun_binary(), str(path)]


def main(args) -> int:
    path: Path = args.file
    if not path.exists():
        raise InputError(str(path), None, "file not found")
    if not path.is_file():
        raise InputError(str(path), None, "not a file")
    suffix = path.suffix if path.suffix != ".part" else Path(path.stem).suffix
    if suffix not in VIEWABLE:
        raise InputError(str(path), None, f"not a recording Rerun opens ({', '.join(VIEWABLE)})")
    if args.screenshot is not None:
        if args.connect is not None:
            raise InputError("--connect", None, "--connect and --screenshot exclude each other")
        return _screenshot(args)
    if args.headless or args.window_size or args.json:
        raise InputError("--screenshot", None, "--headless, --window-size and --json need --screenshot")
    if args.connect is not None:
        return _send(path, args.connect, dry_run=args.dry_run)
    if not args.dry_run and not has_display():  # one line, before anything of Rerun's
        raise InputError(str(path), None, NO_DISPLAY)
    if suffix == ".mcap":
        print("arm-testbed view: note: Rerun draws neither the arm nor plots from an MCAP (raw fields "
              f"and a log table); `arm-testbed replay {path} --rrd OUT.rrd` makes the recording",
              file=sys.stderr)
    cmd = viewer_command(path)
    if args.dry_run:
        print(shlex.join(cmd))
        return 0
    return _open(cmd)


#: What `view` says where no viewer window can open.
NO_DISPLAY = ("no display found (DISPLAY and WAYLAND_DISPLAY are unset); use --screenshot "
              "OUT.png for a picture, or --connect [URL] to send the recording to a Rerun viewer "
              "elsewhere")
#: Lines of a crashed viewer's error shown after our line.
EXCERPT_LINES = 3
_ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")
#: " at /path/on/the/machine/that/built/rerun/src/x.rs:788" in a Rust error: not ours to show.
_BUILD_PATH = re.compile(r"\s+at\s+/\S+\.rs:\d+")


def has_display() -> bool:
    """Whether a window can open: always on macOS and Windows; elsewhere an X or Wayland
    display must be named."""
    if sys.platform == "darwin" or sys.platform.startswith("win"):
        return True
    return any(os.environ.get(k) for k in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"))


def error_excerpt(log: str, lines: int = EXCERPT_LINES, width: int = 240) -> str:
    """The few lines of a viewer's log that say why it stopped: ANSI colours stripped, its
    ERROR lines (else its last lines), each cut to ``width`` characters."""
    log = _BUILD_PATH.sub("", _ANSI.sub("", log))
    text = [ln.strip() for ln in log.splitlines() if ln.strip()]
    errors = [ln for ln in text if re.search(r"\b(ERROR|error|panicked|Error)\b", ln)]
    picked = (errors or text)[-lines:]
    return "\n".join(ln if len(ln) <= width else ln[:width - 1] + "…" for ln in picked)


def _open(cmd: list[str]) -> int:
    """Run the viewer with its log in a temporary file: on a crash, our line and a short
    excerpt of its error, not its whole log."""
    env = dict(os.environ)
    env.setdefault("RUST_LOG", "warn")
    with tempfile.TemporaryFile(mode="w+b") as log:
        try:
            code = subprocess.call(cmd, stdout=log, stderr=log, env=env)
        except OSError as exc:
            raise InputError(cmd[0], None, f"cannot start the Rerun viewer ({exc})") from None
        except KeyboardInterrupt:
            return 130
        if code == 0 or code < 0:  # closed by the user, or by a signal
            return 0 if code == 0 else 128 - code
        log.seek(0)
        excerpt = error_excerpt(log.read().decode("utf-8", "replace"))
    print(f"arm-testbed view: the Rerun viewer stopped with exit code {code}"
          + (":" if excerpt else ""), file=sys.stderr)
    if excerpt:
        print(excerpt, file=sys.stderr)
    return 1


def _send(path: Path, url: str, *, dry_run: bool) -> int:
    """Send the recording to a Rerun viewer already running (anywhere its gRPC port can be
    reached) instead of starting one."""
    import socket
    from urllib.parse import urlsplit

    parts = urlsplit(url if "://" in url else f"rerun+http://127.0.0.1:{url}/proxy")
    if parts.scheme not in ("rerun", "rerun+http", "rerun+https") or not parts.hostname:
        raise InputError("--connect", None, f"{url!r} is not a Rerun URL "
                         "(rerun+http://HOST:PORT/proxy, or a port)")
    target = parts.geturl()
    if dry_run:
        print(f"would send {path} to the Rerun viewer at {target}")
        return 0
    port = parts.port or 9876
    try:
        socket.create_connection((parts.hostname, port), timeout=3.0).close()
    except OSError as exc:
        raise InputError("--connect", None, f"no Rerun viewer answers at {target} "
                         f"({exc.strerror or exc}); start `rerun` on a machine with a display "
                         "and forward its port (ssh -L 9876:localhost:9876 HOST)") from None
    from arm_testbed.telemetry.rerun_log import APP_ID, import_rerun_quietly

    import_rerun_quietly()
    import rerun as rr

    rec = rr.RecordingStream(APP_ID, recording_id=path.stem)
    rec.connect_grpc(target)
    rec.log_file_from_path(path)
    rec.flush(timeout_sec=60.0)
    rec.disconnect()
    print(f"arm-testbed view: sent {path} to {target}")
    return 0


class _Interrupted(KeyboardInterrupt):
    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


@contextmanager
def _signals_raise():
    """SIGINT/SIGTERM raise ``_Interrupted`` in the waiting loops (they sleep 0.2 s at most), so
    the viewer and Xvfb processes are stopped by the ``finally`` blocks within a second."""
    def handler(signum, _frame):
        raise _Interrupted(signum)

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _screenshot(args) -> int:
    from arm_testbed.telemetry import rerun_viewer as rv

    out: Path = args.screenshot
    if out.suffix.lower() != ".png":
        raise InputError(str(out), None, "--screenshot must name a .png file")
    if not out.parent.exists():
        raise InputError(str(out), None, f"folder {out.parent} does not exist")
    from arm_testbed import paths

    paths.check_new(out, args.force)
    missing = rv.missing_packages(windowed=not args.headless)
    if missing:
        raise InputError("--screenshot", None, rv.install_hint(missing))
    if args.dry_run:
        print(f"would load {args.file} in a {'headless' if args.headless else 'Xvfb'} Rerun viewer "
              f"and write {out}")
        return 0
    try:
        with _signals_raise():
            seen = rv.screenshot_recording(args.file, out, headless=args.headless,
                                           window=args.window_size or rv.DEFAULT_WINDOW)
    except rv.ViewerUnavailable as exc:
        raise InputError(str(args.file), None, f"screenshot failed: {exc}") from None
    except _Interrupted as exc:  # the viewer and Xvfb were stopped on the way out
        print(f"arm-testbed view: interrupted (signal {exc.signum}); no screenshot written", file=sys.stderr)
        return 128 + exc.signum
    problems = [f"view {v['name']!r}: {sev}: {summary}" for v in seen["views"]
                for sev, summary, _ in v["reports"] if sev == "error"]
    problems += [f"viewer: {e}" for e in seen["errors"]]
    if args.json:
        print(json.dumps({"png": str(out), **seen, "ok": not problems}))
    else:
        print(f"arm-testbed view: {out} ({len(seen['views'])} views, {seen['route']})")
    for p in problems:
        print(f"arm-testbed view: {p}", file=sys.stderr)
    return 1 if problems else 0
