"""`arm-testbed view FILE.rrd`: open a recording in the Rerun viewer shipped with rerun-sdk;
`--screenshot OUT.png`: a picture of it on a machine without a screen (Xvfb + Mesa's software
Vulkan, or `--headless`).

An MCAP log opens too (Rerun imports MCAP), but Rerun draws neither the arm nor plots from it:
`arm-testbed replay LOG.mcap --rrd OUT.rrd` makes the recording with the 3D arm and the panels."""

from __future__ import annotations

import json
import shlex
import signal
import subprocess
import sys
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
        return _screenshot(args)
    if args.headless or args.window_size or args.json:
        raise InputError("--screenshot", None, "--headless, --window-size and --json need --screenshot")
    if suffix == ".mcap":
        print("arm-testbed view: note: Rerun draws neither the arm nor plots from an MCAP (raw fields "
              f"and a log table); `arm-testbed replay {path} --rrd OUT.rrd` makes the recording",
              file=sys.stderr)
    cmd = viewer_command(path)
    if args.dry_run:
        print(shlex.join(cmd))
        return 0
    try:
        return subprocess.call(cmd)
    except OSError as exc:
        raise InputError(cmd[0], None, f"cannot start the Rerun viewer ({exc})") from None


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
