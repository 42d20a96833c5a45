"""Flags of `arm-testbed sweep` (the body: arm_testbed.commands.sweep)."""

from __future__ import annotations

from pathlib import Path

from arm_testbed.flags import common


def register(sub) -> None:
    p = common.add_parser(
        sub, "sweep",
        help="Monte Carlo over mode paths: E‖x(t)‖² band, x_final, saturation, L2 gain",
        description="Run N episodes over independent mode paths (and, with --sample-rates, "
        "random completions of the unknown rates) and report streamed statistics. Each "
        "episode's seed is printed (and in --json, episode_seeds): `arm-testbed run --seed S` "
        "reruns that episode alone.",
    )
    common.add_scenario_args(p)
    common.add_disturbance_args(p)
    p.add_argument("--episodes", type=common.positive_int, default=100, metavar="N",
                   help="number of episodes, one mode path each")
    p.add_argument("--sample-rates", action="store_true",
                   help="draw a fresh completion of the unknown transition rates per episode")
    p.add_argument("--workers", type=common.positive_int, default=None, metavar="N",
                   help="threads running the episodes (MuJoCo backend) or worker processes "
                   "(ODE backend); default: all cores")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="folder for the E‖x‖² figure (default: logs/)")
    p.add_argument("--name", default=None,
                   help="base name of the figure (default: sweep_SCENARIO_CONTROLLER_seedN_nEPISODES)")
    p.add_argument("--force", action="store_true",
                   help="overwrite an existing figure (and episode logs) of that name, and run "
                   "even when the estimate says the work will not fit (memory, disk)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--log-episodes", type=common.positive_int, default=None, metavar="K",
                   help="also write the MCAP log of the first K episodes into --out (default: none)")
    p.add_argument("--log-rate", default="full", metavar="full|HZ",
                   help="the rate the episode logs' tick channels are written at: full (every control tick, "
                   "the default) or HZ, every channel sampled (not averaged) at every k-th tick, "
                   "k = control rate / HZ a whole number; events at full rate (default: full)")
    p.add_argument("--allow-unverified", action="store_true",
                   help="sweep even when the gain checker rejects the controller's gains")
    p.add_argument("--cluster", nargs="?", const="", default=None, metavar="ADDR",
                   help="run the work units on Dask: local:N (N worker processes on "
                   "127.0.0.1), tcp://HOST:PORT (a running scheduler; without ADDR: "
                   "$DASK_SCHEDULER_ADDRESS), slurm or pbs (dask-jobqueue, the 'jobqueue' "
                   "extra); the statistics equal the local sweep's bit for bit (default: local)")
    p.add_argument("--jobs", type=common.positive_int, default=None, metavar="N",
                   help="with --cluster slurm/pbs: batch jobs to request (default 1)")
    p.add_argument("--unit-episodes", type=common.positive_int, default=None, metavar="N",
                   help="episodes per work unit (default 50 on MuJoCo, 4 on the ODE backend); "
                   "the same N gives the same numbers locally and on any cluster")
    p.add_argument("--connect-timeout", type=common.positive_float, default=10.0, metavar="S",
                   help="seconds to reach the scheduler before giving up (default 10)")
