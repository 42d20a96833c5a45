"""Flags of `arm-testbed view` (the body: arm_testbed.commands.view)."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from arm_testbed.flags import common


def register(sub) -> None:
    p = common.add_parser(
        sub, "view", help="open a .rrd recording in the Rerun viewer (an .mcap opens too, "
        "without the arm and plots)",
        description="Open a run's Rerun recording in the Rerun viewer that ships with rerun-sdk. "
        "Needs a display (DISPLAY or WAYLAND_DISPLAY); without one, --screenshot writes a PNG "
        "(Xvfb and Mesa's lavapipe, Debian packages xvfb mesa-vulkan-drivers libvulkan1) and "
        "--connect sends the recording to a viewer running elsewhere; --dry-run prints the "
        "command instead.",
    )
    p.add_argument("file", type=Path, metavar="FILE.rrd",
                   help="a Rerun recording (.rrd, .rbl) or an MCAP log (.mcap)")
    p.add_argument("--dry-run", action="store_true", help="print the viewer command, do not run it")
    p.add_argument("--connect", nargs="?", const="rerun+http://127.0.0.1:9876/proxy", default=None,
                   metavar="URL",
                   help="do not start a viewer: send the recording to a running one (`rerun` "
                   "started on a machine with a display; forward its port, e.g. ssh -L "
                   "9876:localhost:9876); URL without a value: %(const)s (default: start a viewer)")
    p.add_argument("--screenshot", type=Path, metavar="OUT.png",
                   help="do not open a window: load FILE in a viewer on a virtual display (Xvfb; "
                   "$DISPLAY if set), wait until it has loaded, put the time cursor at the end and "
                   "write a PNG of the whole viewer (default: open a window)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --screenshot file")
    p.add_argument("--headless", action="store_true",
                   help="with --screenshot: use `rerun --headless` (no X server needed) instead of Xvfb")
    p.add_argument("--window-size", type=window_size, default=None, metavar="WxH",
                   help="with --screenshot: the viewer's size in logical points (default 1600x1000)")
    p.add_argument("--json", action="store_true",
                   help="with --screenshot: print one JSON object (png, route, views with their "
                   "reports, viewer errors)")


def window_size(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"(\d{2,5})x(\d{2,5})", text.strip())
    if not m:
        raise argparse.ArgumentTypeError(f"{text!r} is not WIDTHxHEIGHT (e.g. 1600x1000)")
    return int(m.group(1)), int(m.group(2))
