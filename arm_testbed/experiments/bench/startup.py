"""Rows of start-up, each `arm-testbed` in a fresh process: ``cli_help_s`` (the help texts),
``startup_s`` (a 0.01 s run without files) and ``main_job_vs_episode`` (the main job's process
time against its episode's)."""

from __future__ import annotations

import os
import statistics
import time
from pathlib import Path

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


#: The numba floor's kernel: one cached function, in a module of its own (``cache=True`` needs
#: a file).
_FLOOR_MODULE = "from numba import njit\n\n\n@njit(cache=True)\ndef f(x):\n    return x + 1.0\n"
#: What the floor runs: ``import numba`` and one call of the cached function, then the exit the
#: CLI takes (``os._exit`` after the flush, cli._exit_done: no module teardown). ``{defer}``: the
#: CLI's deferral of scipy (arm_testbed/numba_scipy.py) first, or also its cache load without
#: numba's registries (arm_testbed/numba_cache_load.py), or nothing.
_FLOOR_CODE = ("import os, sys\n{defer}sys.path.insert(0, {folder!r})\nimport numba_floor\n"
               "numba_floor.f(1.0)\nsys.stdout.flush()\nos._exit(0)\n")
_DEFER = "import arm_testbed.numba_scipy as d\nd.install()\n"
_FAST_LOAD = "import arm_testbed.numba_cache_load as c\nc.install()\n" + _DEFER
#: The floor the CLI stands on (both of its deferrals).
CLI_FLOOR = "numba_floor_cli_s"


def _floor_commands(tmp: Path) -> tuple[dict[str, str], dict]:
    """The floor's scripts (import numba; numba plus one cached call, stock and with scipy
    deferred) and their environment (a compile cache of their own under ``tmp``)."""
    folder = tmp / "numba_floor"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "numba_floor.py").write_text(_FLOOR_MODULE)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(folder / "cache"), NUMBA_DISABLE_INTEL_SVML="1")
    scripts = {
        "numba_import_s": "import os, sys\nimport numba\nsys.stdout.flush()\nos._exit(0)\n",
        "numba_floor_s": _FLOOR_CODE.format(defer="", folder=str(folder)),
        "numba_floor_no_scipy_s": _FLOOR_CODE.format(defer=_DEFER, folder=str(folder)),
        CLI_FLOOR: _FLOOR_CODE.format(defer=_FAST_LOAD, folder=str(folder)),
    }
    return scripts, env


def startup_s(ctx: Context) -> BenchRow:
    """A 0.01 s run without files in a fresh process (warm compile cache): the process time
    and the start-up, process time minus the episode's wall time; beside it, measured in turn
    with it, numba's floor: a fresh ``python`` that imports numba and calls one cached
    function (``numba_floor_s``, stock: numba's BLAS check imports scipy.linalg;
    ``numba_floor_no_scipy_s``, with the CLI's deferral of that import; ``numba_floor_cli_s``,
    also with the CLI's cache load without numba's registries), and ``import numba`` alone. What
    the run spends beyond ``numba_floor_cli_s`` is ours (and MuJoCo's): ``beyond_numba_floor_s``,
    the median over the turns of process − episode − that floor."""
    argv = ["run", "--scenario", SCENARIO, "--duration", "0.01", "--no-rrd", "--no-mcap",
            "--no-figure", "--json", "--out", str(ctx.tmp)]
    scripts, env = _floor_commands(ctx.tmp)
    fresh_process(argv)  # warms the compile cache and the page cache
    for code in scripts.values():
        timed_python(code, env)  # the floor's compile cache and page cache
    n = 2 if ctx.quick else 5
    samples, floors = [], {k: [] for k in scripts}
    for _ in range(n):  # interleaved: the same load for each
        samples.append(fresh_process(argv))
        for k, code in scripts.items():
            floors[k].append(timed_python(code, env))
    wall, js = min(samples, key=lambda w: w[0])
    startup = wall - float(js["wall_s"])
    med = statistics.median(w for w, _ in samples)
    floor = {k: min(v) for k, v in floors.items()}
    floor_med = {k: statistics.median(v) for k, v in floors.items()}
    # per turn (the same moment's load), then the median: the run's start-up beyond the floor
    episodes = [float(j["wall_s"]) for _, j in samples]
    ours = statistics.median(w - e - f for (w, _), e, f in
                             zip(samples, episodes, floors[CLI_FLOOR], strict=True))
    log(f"startup_s: process {wall:.2f} s (median {med:.2f}), numba floor "
        f"{floor['numba_floor_s']:.2f} s stock, {floor['numba_floor_no_scipy_s']:.2f} s without "
        f"scipy, {floor[CLI_FLOOR]:.2f} s as the CLI loads, import numba "
        f"{floor['numba_import_s']:.2f} s")
    return BenchRow(
        "startup_s", value=ratio(wall, 1.0), target=1.0, met=wall <= 1.0,
        measured=f"process {wall:.2f} s (start-up {startup:.2f} s)",
        baseline=(f"episode {js['wall_s']:.3f} s; numba floor {floor['numba_floor_s']:.2f} s "
                  f"({floor['numba_floor_no_scipy_s']:.2f} s with scipy deferred, "
                  f"{floor[CLI_FLOOR]:.2f} s as the CLI loads its cache)"),
        target_text="process <= 1.0 s with a warm compile cache (ratio: process / 1 s)",
        details={"process_s": wall, "process_median_s": med, "episode_wall_s": js["wall_s"],
                 "startup_s": startup, "samples_s": [w for w, _ in samples], "target_s": 1.0,
                 "episode_samples_s": episodes,
                 **floor, **{k.removesuffix("_s") + "_median_s": v for k, v in floor_med.items()},
                 "floor_samples_s": floors, "beyond_numba_floor_s": ours})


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
