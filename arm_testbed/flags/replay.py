"""Flags of `arm-testbed replay` (the body: arm_testbed.commands.replay)."""

from __future__ import annotations

from pathlib import Path

from arm_testbed.flags import common


def register(sub) -> None:
    p = common.add_parser(
        sub, "replay",
        help="read an MCAP log: metrics, a Rerun recording, bit-identical re-simulation",
        description="Read a run's MCAP log (also a crashed run's .part file), block by block, "
        "recompute its metrics from the logged signals and print a summary. Exit 1 when the log "
        "is damaged or incomplete (its readable prefix is still summarised) or --verify finds a "
        "difference, 2 when it is not MCAP or --verify could not compare (not verified).",
    )
    p.add_argument("log", type=Path, metavar="LOG.mcap", help="the run's MCAP log (or its .part)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object (the metric keys of `run --json`)")
    p.add_argument("--rrd", type=Path, default=None, metavar="OUT",
                   help="write a Rerun recording of the log (same blueprint as `run`; default: "
                   "none)")
    p.add_argument("--verify", action="store_true",
                   help="re-simulate from the recorded scenario, controller and seed and compare "
                   "every logged value bit for bit")
    p.add_argument("--force", action="store_true", help="overwrite an existing --rrd file")
    p.add_argument("--controller", default=None, metavar="SPEC",
                   help="with --verify of a plug-in run: the plug-in again (file.py:ClassName, "
                   "package.module:ClassName or its plug-in TOML); a log never makes replay import "
                   "code. Its file's SHA-256 must match the logged one (default: none)")
    p.add_argument("--controller-params", type=Path, default=None, metavar="FILE",
                   help="with --verify of a plug-in run: constructor arguments ([params]) instead "
                   "of the logged ones (default: the logged ones)")
    p.add_argument("--disturbance", default=None, metavar="SPEC",
                   help="with --verify of a run with a disturbance plug-in: the plug-in again "
                   "(file.py:ClassName or package.module:ClassName); its file's SHA-256 must "
                   "match the logged one (default: none)")
    p.add_argument("--disturbance-params", type=Path, default=None, metavar="FILE",
                   help="with --verify and --disturbance: constructor arguments ([params]) "
                   "instead of the logged ones (default: the logged ones)")
