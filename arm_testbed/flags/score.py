"""Flags of `arm-testbed score` (the body: arm_testbed.commands.score)."""

from __future__ import annotations

from pathlib import Path

from arm_testbed.flags import common


def register(sub) -> None:
    p = common.add_parser(
        sub, "score",
        help="scorecard: a versioned suite of tasks x conditions, a controller ranked against "
        "the shipped ones on the same seeds",
        description="Run every cell of a suite (suites/NAME.toml: tasks x conditions, its "
        "version, its seeds) for --controller and for the suite's shipped controllers, and "
        "print per cell each metric's mean ± std (min–max) over the seeds and the rank "
        "(higher is worse). --all scores every shipped controller and writes docs/scorecard.md.",
    )
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--controller", default=None, metavar="NAME|FILE|SPEC",
                     help="the controller scored: a shipped one's name in the suite (composite, "
                     "DOBC, adrc, smc, lqr, pid, ...), a controller or plug-in TOML, or "
                     "file.py:ClassName / package.module:ClassName (no default: this or --all)")
    who.add_argument("--all", action="store_true",
                     help="score every shipped controller and write the Markdown to --doc")
    p.add_argument("--suite", default="v1", metavar="NAME|PATH",
                   help="shipped suite name (suites/NAME.toml) or a suite TOML path")
    p.add_argument("--episodes", type=common.positive_int, default=None, metavar="N",
                   help="seeds per cell, the same for every controller (default: the suite's, 8 "
                   "in v1)")
    p.add_argument("--workers", type=common.positive_int, default=None, metavar="N",
                   help="threads (built-in law) or worker processes (plug-ins) per cell's sweep "
                   "(default: all cores)")
    p.add_argument("--cluster", nargs="?", const="", default=None, metavar="ADDR",
                   help="run each sweep's work units on Dask, as `sweep --cluster` (local:N, "
                   "tcp://HOST:PORT, slurm, pbs; default: local)")
    p.add_argument("--jobs", type=common.positive_int, default=None, metavar="N",
                   help="with --cluster slurm/pbs: batch jobs to request (default 1)")
    p.add_argument("--connect-timeout", type=common.positive_float, default=10.0, metavar="S",
                   help="seconds to reach the scheduler before giving up (default 10)")
    p.add_argument("--resume", type=Path, default=None, metavar="DIR",
                   help="keep each finished (cell, controller) in DIR as it completes and skip "
                   "those already there (refused, exit 2, when the suite version, seeds or a "
                   "controller or scenario file changed; default: keep nothing)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="folder for the JSON, Markdown and figure (default: logs/)")
    p.add_argument("--name", default=None,
                   help="base name of those files (default: score_SUITE_CONTROLLER_nN)")
    p.add_argument("--doc", type=Path, default=None, metavar="FILE",
                   help="with --all: the Markdown written (default: docs/scorecard.md, its "
                   "figure beside it as .png)")
    p.add_argument("--note", default="",
                   help="a line put under the Markdown's title (e.g. why fewer seeds; default: "
                   "none)")
    p.add_argument("--force", action="store_true",
                   help="overwrite existing output files of that name")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
