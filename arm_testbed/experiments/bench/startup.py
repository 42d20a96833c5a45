"""Rows of start-up, each `arm-testbed` in a fresh process: ``cli_help_s`` (the help texts),
``startup_s`` (a 0.01 s run without files) and ``main_job_vs_episode`` (the main job's process
time against its episode's)."""

from __future__ import annotations

import time

from arm_testbed.experiments.bench.common import (
    SCENARIO,
    Context,
    fresh_process,
    log,
    ratio,
    timed_python,
)
from arm_testbed.experiments.bench.row import BenchRow


def cli_help_s(ctx: Context) -> BenchRow:
    """`arm-testbed --help` and `arm-testbed run --help`, best of a few fresh processes."""
    n = 3 if ctx.quick else 7

    def best(argv: list[str]) -> float:
        return min(fresh_process(argv)[0] for _ in range(n))

    t0 = time.perf_counter()
    bare = min(timed_python() for _ in range(n))
    log(f"cli_help_s: bare interpreter {bare:.3f} s ({time.perf_counter() - t0:.1f} s)")
    top, run = best(["--help"]), best(["run", "--help"])
    worst = max(top, run)
    return BenchRow(
        "cli_help_s", value=ratio(worst, 0.3), target=1.0, met=worst <= 0.3,
        measured=f"--help {top:.3f} s, run --help {run:.3f} s",
        baseline=f"bare interpreter {bare:.3f} s",
        target_text="<= 0.3 s (ratio: the slower / 0.3 s)",
        details={"help_s": top, "run_help_s": run, "bare_python_s": bare, "target_s": 0.3})


def startup_s(ctx: Context) -> BenchRow:
    """A 0.01 s run without files in a fresh process (warm compile cache): the process time
    and the start-up, process time minus the episode's wall time."""
    argv = ["run", "--scenario", SCENARIO, "--duration", "0.01", "--no-rrd", "--no-mcap",
            "--no-figure", "--json", "--out", str(ctx.tmp)]
    fresh_process(argv)  # warms the compile cache and the page cache
    samples = [fresh_process(argv) for _ in range(2 if ctx.quick else 5)]
    wall, js = min(samples, key=lambda w: w[0])
    startup = wall - float(js["wall_s"])
    return BenchRow(
        "startup_s", value=ratio(wall, 1.0), target=1.0, met=wall <= 1.0,
        measured=f"process {wall:.2f} s (start-up {startup:.2f} s)",
        baseline=f"episode {js['wall_s']:.3f} s",
        target_text="process <= 1.0 s with a warm compile cache (ratio: process / 1 s)",
        details={"process_s": wall, "episode_wall_s": js["wall_s"], "startup_s": startup,
                 "samples_s": [w for w, _ in samples], "target_s": 1.0})


def main_job_vs_episode(ctx: Context) -> BenchRow:
    """The main job as a user runs it (MCAP, RRD and PNG written): its process time against
    its episode's wall time."""
    dur = ctx.sizes.episode_s
    argv = ["run", "--scenario", SCENARIO, "--duration", f"{dur:g}", "--json", "--force",
            "--out", str(ctx.tmp / "main_job"), "--name", "main"]
    samples = [fresh_process(argv) for _ in range(1 if ctx.quick else 2)]
    wall, js = min(samples, key=lambda w: w[0])
    r = ratio(wall, float(js["wall_s"]))
    return BenchRow(
        "main_job_vs_episode", value=r, target=1.5, met=r <= 1.5,
        measured=f"process {wall:.2f} s ({dur:g} s run, MCAP + RRD + PNG)",
        baseline=f"episode wall {js['wall_s']:.2f} s",
        target_text="process <= 1.5x the episode's wall_s",
        details={"process_s": wall, "episode_wall_s": js["wall_s"], "duration_s": dur,
                 "figure_s": js.get("figure_s"),
                 "files": [k for k in ("mcap", "rrd", "png") if js.get(k)]})
