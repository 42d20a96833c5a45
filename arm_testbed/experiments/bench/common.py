"""What every bench row shares: the sizes, the context that caches shared measurements, and the
ways a row runs `arm-testbed` (in this process, in a fresh process, in a measured child)."""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

SCENARIO = "example2"
#: Seed of the sweeps and of the serial episodes (the sweep's episode seeds are spawned from it).
SEED = 1


@dataclass(frozen=True)
class Sizes:
    """The sizes of the measurements (horizons in simulated seconds)."""

    episode_s: float  # horizon of the single episode (telemetry, physics, ODE comparisons)
    ode_s: float  # horizon of the ODE reference episode
    repeats: int  # repeats of the single-episode measurements (best of)
    sweep_episodes: int
    sweep_s: float
    memory_small: int  # episodes of the small sweep of the memory row
    serial_episodes: int
    serial_budget_s: float  # wall-clock budget of the serial episodes (horizon shrunk to fit)
    rollout_budget_s: float  # beyond it the rollout baseline is extrapolated per arm-step
    synth_modes: tuple[int, ...]
    synth_states: tuple[int, ...]
    scaling_episodes: int = 16  # sweep_thread_scaling: episodes of the 1- and 2-thread sweeps
    scaling_s: float = 10.0
    long_run_s: float = 86400.0  # memory_long_run: `run --no-rrd` horizon (24 h simulated)
    replay_short_s: float = 60.0  # memory_replay: horizons of the two logs replayed
    replay_long_s: float = 900.0
    plugin_s: float = 20.0  # plugin_tick_overhead_us: horizon of the plug-in episodes


FULL = Sizes(episode_s=70.0, ode_s=70.0, repeats=3, sweep_episodes=1000, sweep_s=70.0,
             memory_small=10, serial_episodes=20, serial_budget_s=110.0, rollout_budget_s=150.0,
             synth_modes=tuple(range(2, 11)), synth_states=tuple(range(2, 7)),
             scaling_episodes=16, scaling_s=10.0, long_run_s=86400.0)
QUICK = Sizes(episode_s=2.0, ode_s=2.0, repeats=1, sweep_episodes=8, sweep_s=2.0,
              memory_small=2, serial_episodes=2, serial_budget_s=10.0, rollout_budget_s=10.0,
              synth_modes=(2, 3), synth_states=(2,), scaling_episodes=4, scaling_s=2.0,
              long_run_s=30.0, replay_short_s=3.0, replay_long_s=12.0, plugin_s=2.0)


@dataclass
class Context:
    """What the rows of one bench run share: the sizes, a scratch folder, and measurements used
    by several rows (made once, on first use)."""

    sizes: Sizes
    quick: bool
    tmp: Path
    _cache: dict[str, Any] = field(default_factory=dict)

    def cached(self, key: str, fn: Callable[[], Any]) -> Any:
        """``fn()`` the first time ``key`` is asked for, the same object afterwards."""
        if key not in self._cache:
            self._cache[key] = fn()
        return self._cache[key]


def warm_bytecode() -> int:
    """Write the package's bytecode (``__pycache__``, as a first import would) so that the rows
    that start fresh processes time a warm start also where ``PYTHONDONTWRITEBYTECODE`` is set
    (an editable install is not byte-compiled at install time); the number of modules that had
    no bytecode file (a stale one is rewritten too, but not counted)."""
    import compileall
    import importlib.util

    pkg = Path(__file__).resolve().parents[2]
    stale = sum(1 for f in pkg.rglob("*.py")
                if not Path(importlib.util.cache_from_source(str(f))).exists())
    compileall.compile_dir(str(pkg), quiet=2)
    return stale


def log(msg: str) -> None:
    """Progress on stderr (stdout is the table or the JSON)."""
    print(f"bench: {msg}", file=sys.stderr, flush=True)


def ratio(a: float, b: float) -> float:
    """a / b, or inf when b is not positive."""
    return a / b if b > 0 else math.inf


def file_size(path: str | None) -> int | None:
    """Bytes of ``path``, or None when there is no such file."""
    return Path(path).stat().st_size if path and Path(path).exists() else None


def arm_models():
    """The arm's compiled MuJoCo models, one per mode."""
    from arm_testbed.model import scenario
    from arm_testbed.plant.mujoco_arm import MujocoArm

    sc = scenario.load(SCENARIO)
    return MujocoArm(sc.model_path, sc.system, sc.physics_dt_s).models


def machine_info() -> dict:
    """CPU, cores, versions and MuJoCo's integrator: where the rows were measured."""
    import mujoco
    import scipy

    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        usable = os.cpu_count()
    model = arm_models()[0]
    try:
        import cvxpy

        cvx = cvxpy.__version__
    except ImportError:  # pragma: no cover
        cvx = None
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "cores_usable": usable,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "mujoco": mujoco.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "cvxpy": cvx,
        "integrator": mujoco.mjtIntegrator(int(model.opt.integrator)).name,
        "physics_dt_s": float(model.opt.timestep),
        "load_average_at_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }


def run_cli(argv: list[str]) -> tuple[dict, float]:
    """``arm-testbed ARGV --json`` in this process: (its JSON object, wall s around main())."""
    from arm_testbed import cli

    buf = io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(buf):
        rc = cli.main(argv)
    total = time.perf_counter() - t0
    if rc != 0:
        raise RuntimeError(f"arm-testbed {' '.join(argv)} exited with {rc}")
    return json.loads(buf.getvalue().strip().splitlines()[-1]), total


def fresh_process(argv: list[str]) -> tuple[float, dict | None]:
    """Wall time (s) of ``arm-testbed ARGV`` in a fresh process, and its --json object."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "arm_testbed.cli", *argv],
                          capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"arm-testbed {' '.join(argv)} exited {proc.returncode}: "
                           f"{proc.stderr.strip()[-300:]}")
    try:
        return wall, json.loads(proc.stdout)
    except json.JSONDecodeError:
        return wall, None


def timed_python(code: str = "pass", env: dict | None = None) -> float:
    """Wall time (s) of ``python -c CODE`` in a fresh process (``pass``: the interpreter's own
    start-up); ``env``: its environment (None: this one's)."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], env=env, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def measured_child(result: Path, argv: list[str]) -> tuple[dict, float, int]:
    """``arm-testbed ARGV`` in a child process that records its JSON, wall time and peak RSS
    (:mod:`arm_testbed.experiments.bench.child`): (the child's record, or ``{"rc": None}``
    when it wrote none; the process's wall time in s; the process's exit code)."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "arm_testbed.experiments.bench", "--child",
                           str(result), "--", *argv], stdout=subprocess.DEVNULL, check=False)
    wall = time.perf_counter() - t0
    child = json.loads(result.read_text()) if result.exists() else {"rc": None}
    return child, wall, proc.returncode
