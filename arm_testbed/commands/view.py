"""`arm-testbed view FILE.rrd`: open a recording in the Rerun viewer shipped with rerun-sdk
(an MCAP log opens too: Rerun imports MCAP directly)."""

from __future__ import annotations

import shlex
import subprocess
from pathlib import Path

from arm_testbed.errors import InputError

VIEWABLE = (".rrd", ".rbl", ".mcap")


def register(sub) -> None:
    p = sub.add_parser("view", help="open a .rrd recording (or an .mcap log) in the Rerun viewer",
                       description="Open a run's Rerun recording in the Rerun viewer that ships "
                       "with rerun-sdk. Needs a display; --dry-run prints the command instead.")
    p.add_argument("file", type=Path, metavar="FILE.rrd")
    p.add_argument("--dry-run", action="store_true", help="print the viewer command, do not run it")
    p.set_defaults(func=main)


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
    cmd = viewer_command(path)
    if args.dry_run:
        print(shlex.join(cmd))
        return 0
    try:
        return subprocess.call(cmd)
    except OSError as exc:
        raise InputError(cmd[0], None, f"cannot start the Rerun viewer ({exc})") from None
