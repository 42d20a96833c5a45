"""Flags of `arm-testbed run` (the body: arm_testbed.commands.run)."""

from __future__ import annotations

from pathlib import Path

from arm_testbed.flags import common


def register(sub) -> None:
    p = common.add_parser(
        sub, "run",
        help="run one closed-loop episode (default: the paper's Example 2 on the MuJoCo arm)",
        description="Run one episode of a scenario with a controller file; write logs into "
        "--out (MCAP + Rerun) and print a summary.",
    )
    common.add_scenario_args(p)
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="folder for the run's files (default: logs/)")
    p.add_argument("--name", default=None,
                   help="base name of the run's files (default: SCENARIO_CONTROLLER_seedN_UTCSTAMP)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--no-mcap", action="store_true", help="do not write <name>.mcap")
    p.add_argument("--no-rrd", action="store_true", help="do not write <name>.rrd")
    p.add_argument("--log-rate", default="full", metavar="full|HZ",
                   help="the rate the log's tick channels are written at: full (every control tick, "
                   "the default) or HZ, every channel sampled (not averaged) at every k-th tick, "
                   "k = control rate / HZ a whole number; events at full rate (default: full)")
    p.add_argument("--spawn", action="store_true",
                   help="stream live to a spawned Rerun viewer (besides the .rrd unless --no-rrd)")
    p.add_argument("--force", action="store_true",
                   help="overwrite existing log files of that name, and run even when the "
                   "estimate says the logs or the record will not fit (disk, memory)")
    p.add_argument("--no-figure", action="store_true", help="do not draw <name>.png (Fig. 8)")
    p.add_argument("--settled-from", type=common.positive_float, default=common.SETTLED_FROM_S,
                   metavar="S", help="start of the settled window of the *_settled metrics, s "
                   "(default %(default)g; replay uses the run's value)")
    common.add_disturbance_args(p)
    p.add_argument("--allow-unverified", action="store_true",
                   help="run even when the gain checker rejects the controller's gains "
                   "(the run's log says so)")
