"""Flags of `arm-testbed bench` (the body: arm_testbed.commands.bench)."""

from __future__ import annotations

from pathlib import Path

from arm_testbed.flags import common

#: The benchmark rows, in the order of the table (experiments.bench.KEYS is this tuple).
KEYS = ("episode_vs_physics", "episode_vs_ode", "telemetry_overhead", "log_bytes_per_sim_s",
        "montecarlo_vs_rollout", "montecarlo_vs_serial", "sweep_thread_scaling",
        "sweep_physics_floor", "physics_thread_scaling", "synth_scaling", "memory",
        "memory_long_run", "memory_replay", "replay_vs_run", "cluster_vs_local", "cli_help_s",
        "startup_s", "main_job_vs_episode", "figures_vs_run_figure", "plugin_tick_overhead_us",
        "gym_vs_inverted_pendulum", "gym_vector_steps_per_s")


def register(sub) -> None:
    p = common.add_parser(
        sub, "bench", help="benchmarks: episode, Monte Carlo, synthesis, memory and start-up, as "
        "ratios to baselines measured in the same run",
        description="Measure the rows of the benchmark table (" + ", ".join(KEYS) + "), each "
        "against a baseline measured in the same run, and print a markdown table (or, with "
        "--json, one JSON object). The full run takes about 10-15 min on 2 cores; --quick "
        "shrinks every size for a smoke test (its rows are not judged against the targets, "
        "which are for the full sizes).",
    )
    p.add_argument("--quick", action="store_true",
                   help="tiny sizes (2 s episodes, 8-episode sweep, small synthesis grid)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--only", default=None, metavar="KEY[,KEY]",
                   help="run only these rows (" + ", ".join(KEYS) + "; default: all)")
    p.add_argument("--out", type=Path, default=None, metavar="FILE.json",
                   help="also save the JSON object to FILE.json (default: none)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    p.add_argument("--profile", action="store_true",
                   help="instead of the benchmarks, profile one episode with full telemetry "
                   "(pyinstrument if installed, else cProfile) and print the top of it")
    p.add_argument("--profile-duration", type=float, default=10.0, metavar="S",
                   help="horizon of the profiled episode (default 10 s)")
