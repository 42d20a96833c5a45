"""`arm-testbed bench`: the performance figures of issue 7, each a ratio against a baseline that
runs right beside it in the same process (the machines are shared and noisy, so absolute times
mean little; the ratios are what is compared with the targets).

Rows (keys of the JSON object):

- ``episode_vs_physics``: one Example-2 episode as ``arm-testbed run`` runs it (2 kHz physics,
  1 kHz control; without telemetry and with full-rate MCAP + RRD) against the bare physics of
  the same number of steps, ``mujoco.mj_step(model, data, nstep)`` in C on the same model;
- ``episode_vs_ode``: the same episode against the scipy ODE reference plant
  (:class:`arm_testbed.plant.ode.OdePlant`) of the same closed loop and controller;
- ``telemetry_overhead``: the same episode with and without recording;
- ``montecarlo_vs_rollout``: ``arm-testbed sweep`` (streamed statistics) against
  ``mujoco.rollout`` of the same number of arm-steps on all cores;
- ``montecarlo_vs_serial``: the same sweep against the single-episode path, extrapolated per
  arm-step from a few timed episodes;
- ``synth_scaling``: Theorem 4 end to end (build + solve + numpy check), Clarabel against SCS,
  on the arm and on random stabilisable systems (s modes × n states);
- ``sweep_thread_scaling``: the same episodes through the sweep's engine on 1 and 2 threads;
- ``memory``: peak RSS of the large sweep against that of a 10-episode sweep;
- ``memory_long_run``: peak RSS of ``run --duration 86400 --no-rrd`` (24 h simulated, MCAP
  read back) beside a 10 s run;
- ``memory_replay``: peak RSS of ``replay LOG --json`` and of ``replay LOG --json --verify``
  of a 900 s log against those of a 60 s log (the log is streamed block by block);
- ``replay_vs_run``: ``replay LOG --json`` against the ``run --no-rrd --no-figure`` that wrote
  LOG (an episode_s log), whole processes side by side (target 1.0);
- ``cli_help_s``: ``arm-testbed --help`` and ``arm-testbed run --help`` in a fresh process,
  against a bare interpreter start (target 0.3 s);
- ``startup_s``: ``run --duration 0.01 --no-rrd --no-mcap --no-figure`` in a fresh process with a
  warm compile cache: its process time, and that minus the episode's wall time (target: the
  process in 1.0 s);
- ``main_job_vs_episode``: the main job, ``arm-testbed run`` with its MCAP, RRD and PNG written,
  its process time against its episode's ``wall_s`` (target 1.5);
- ``cluster_vs_local``: the large sweep on ``--cluster local:2`` (a Dask LocalCluster of two
  single-thread worker processes, started and closed by the command) against the same sweep on
  local threads; their statistics must be equal bit for bit.

Timings of repeated measurements are the best of the repeats (the least disturbed by other
load); every sample is kept in the JSON. Nothing here asserts a time: the targets are reported
as met or not.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import math
import os
import platform
import resource
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from arm_testbed.flags.bench import KEYS  # noqa: E402  (the rows, in the table's order)

SCENARIO = "example2"
#: Seed of the sweeps and of the serial episodes (the sweep's episode seeds are spawned from it).
SEED = 1
#: Random Theorem-4 problems: prescribed γ, open-loop spectral abscissa (see random_system).
SYNTH_GAMMA = 2.0
SYNTH_ABSCISSA = -0.1


@dataclass(frozen=True)
class Sizes:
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


FULL = Sizes(episode_s=70.0, ode_s=70.0, repeats=3, sweep_episodes=1000, sweep_s=70.0,
             memory_small=10, serial_episodes=20, serial_budget_s=110.0, rollout_budget_s=150.0,
             synth_modes=tuple(range(2, 11)), synth_states=tuple(range(2, 7)),
             scaling_episodes=16, scaling_s=10.0, long_run_s=86400.0)
QUICK = Sizes(episode_s=2.0, ode_s=2.0, repeats=1, sweep_episodes=8, sweep_s=2.0,
              memory_small=2, serial_episodes=2, serial_budget_s=10.0, rollout_budget_s=10.0,
              synth_modes=(2, 3), synth_states=(2,), scaling_episodes=4, scaling_s=2.0,
              long_run_s=30.0, replay_short_s=3.0, replay_long_s=12.0)


def _log(msg: str) -> None:
    print(f"bench: {msg}", file=sys.stderr, flush=True)


# -- machine --------------------------------------------------------------------------------
def machine_info() -> dict:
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
    model = _arm_models()[0]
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


def _arm_models():
    from arm_testbed.model import scenario
    from arm_testbed.plant.mujoco_arm import MujocoArm

    sc = scenario.load(SCENARIO)
    return MujocoArm(sc.model_path, sc.system, sc.physics_dt_s).models


# -- helpers ----------------------------------------------------------------------------------
def _run_cli(argv: list[str]) -> tuple[dict, float]:
    """``arm-testbed ARGV --json`` in this process: (its JSON object, wall around main())."""
    from arm_testbed import cli

    buf = io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(buf):
        rc = cli.main(argv)
    total = time.perf_counter() - t0
    if rc != 0:
        raise RuntimeError(f"arm-testbed {' '.join(argv)} exited with {rc}")
    return json.loads(buf.getvalue().strip().splitlines()[-1]), total


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 else math.inf


def bare_physics_s(nstep: int, repeats: int) -> tuple[float, list[float]]:
    """Best time of ``mj_step(model, data, nstep)`` on the arm's model (mode 1) from x0."""
    import mujoco

    from arm_testbed.model import scenario

    sc = scenario.load(SCENARIO)
    model = _arm_models()[0]
    samples = []
    for _ in range(repeats):
        data = mujoco.MjData(model)
        data.qpos[0], data.qvel[0] = sc.system.x0
        mujoco.mj_forward(model, data)
        t0 = time.perf_counter()
        mujoco.mj_step(model, data, nstep)
        samples.append(time.perf_counter() - t0)
    return min(samples), samples


# -- the benchmark ------------------------------------------------------------------------------
class Bench:
    """Runs the rows; measurements shared by several rows are made once and cached."""

    def __init__(self, sizes: Sizes, quick: bool, tmp: Path) -> None:
        self.z = sizes
        self.quick = quick
        self.tmp = tmp
        self._cache: dict[str, Any] = {}

    def _cached(self, key: str, fn: Callable[[], Any]) -> Any:
        if key not in self._cache:
            self._cache[key] = fn()
        return self._cache[key]

    # single episodes ------------------------------------------------------------------------
    def episodes(self) -> dict:
        return self._cached("episodes", self._episodes)

    def _episodes(self) -> dict:
        z = self.z
        from arm_testbed.model import scenario

        sc = scenario.load(SCENARIO)
        nstep = int(round(z.episode_s / sc.physics_dt_s))
        base = ["run", "--scenario", SCENARIO, "--duration", f"{z.episode_s:g}", "--out",
                str(self.tmp / "episodes"), "--json", "--force", "--no-figure"]
        _log("warm-up episode (imports and first calls are not timed)")
        _run_cli(["run", "--scenario", SCENARIO, "--duration", "0.2", "--out",
                  str(self.tmp / "episodes"), "--json", "--force", "--no-figure", "--name", "warm"])
        tel, bare, plain, sync = [], [], [], []
        for k in range(z.repeats):  # interleaved, so that slow phases of the machine hit all
            _log(f"episode {k + 1}/{z.repeats}: {z.episode_s:g} s with MCAP + RRD")
            js, total = _run_cli([*base, "--name", f"tel{k}"])
            tel.append({"wall_s": js["wall_s"], "total_s": total,
                        "realtime_factor": js["realtime_factor"],
                        "mcap_bytes": _size(js.get("mcap")), "rrd_bytes": _size(js.get("rrd"))})
            _log(f"episode {k + 1}/{z.repeats}: {z.episode_s:g} s with MCAP + RRD written in "
                 "the episode's thread (no overlap)")
            os.environ["ARM_TESTBED_WRITER_THREADS"] = "0"  # the Telemetry's overlap option
            try:
                js, total = _run_cli([*base, "--name", f"sync{k}"])
            finally:
                os.environ.pop("ARM_TESTBED_WRITER_THREADS")
            sync.append({"wall_s": js["wall_s"], "total_s": total})
            _log(f"episode {k + 1}/{z.repeats}: {z.episode_s:g} s without recording")
            js, total = _run_cli([*base, "--name", f"plain{k}", "--no-mcap", "--no-rrd"])
            plain.append({"wall_s": js["wall_s"], "total_s": total})
            bare.append(bare_physics_s(nstep, 1)[0])
        return {"nstep": nstep, "telemetry": tel, "plain": plain, "bare": bare, "sync": sync}

    def episode_vs_physics(self) -> dict:
        e = self.episodes()
        wall = min(s["wall_s"] for s in e["telemetry"])
        total = min(s["total_s"] for s in e["telemetry"])
        bare = min(e["bare"])
        rtf = self.z.episode_s / wall
        ratio = _ratio(wall, bare)
        plain = min(s["wall_s"] for s in e["plain"])
        ratio_plain = _ratio(plain, bare)
        rtf_plain = self.z.episode_s / plain
        sync = min(s["wall_s"] for s in e["sync"])
        return {
            "episode_s": self.z.episode_s, "physics_steps": e["nstep"],
            "episode_wall_s": wall, "episode_total_s": total,
            "bare_physics_s": bare, "bare_us_per_step": 1e6 * bare / e["nstep"],
            "episode_us_per_step": 1e6 * wall / e["nstep"],
            "realtime_factor": rtf, "realtime_factor_target": 100.0,
            "realtime_factor_met": rtf >= 100.0,
            "ratio": ratio, "ratio_total": _ratio(total, bare), "target": 3.0,
            "ratio_no_telemetry": ratio_plain, "target_no_telemetry": 1.5,
            "episode_no_telemetry_wall_s": plain,
            "realtime_factor_no_telemetry": rtf_plain,
            "episode_telemetry_no_overlap_wall_s": sync,
            "ratio_telemetry_no_overlap": _ratio(sync, bare),
            "met": ratio <= 3.0 and ratio_plain <= 1.5,
            "samples": {"episode_wall_s": [s["wall_s"] for s in e["telemetry"]],
                        "episode_total_s": [s["total_s"] for s in e["telemetry"]],
                        "episode_no_telemetry_wall_s": [s["wall_s"] for s in e["plain"]],
                        "episode_telemetry_no_overlap_wall_s": [s["wall_s"] for s in e["sync"]],
                        "bare_physics_s": e["bare"]},
            "measured": f"episode {plain:.3g} s without telemetry ({rtf_plain:.0f}x real time, "
                        f"ratio {ratio_plain:.3g}), {wall:.3g} s with MCAP + RRD ({rtf:.0f}x; "
                        f"{sync:.3g} s with the writers in the episode's thread)",
            "baseline": f"mj_step x {e['nstep']} {bare:.3g} s ({1e6 * bare / e['nstep']:.2f} us/step)",
            "target_text": "<= 1.5 without telemetry, <= 3 with MCAP + RRD (ratio)",
            "note": "episode_wall_s is run_episode with telemetry streaming (the `run` JSON's "
                    "wall_s); episode_total_s is all of `arm-testbed run --no-figure` in process "
                    "(setup, gain verdict, closing the logs); the no-telemetry episode is `run "
                    "--no-mcap --no-rrd` (metrics and the figure's envelope still streamed); "
                    "the no-overlap episode writes MCAP + RRD from the episode's thread "
                    "(ARM_TESTBED_WRITER_THREADS=0), for the gain of the writer threads",
        }

    def telemetry_overhead(self) -> dict:
        e = self.episodes()
        with_w = min(s["wall_s"] for s in e["telemetry"])
        without_w = min(s["wall_s"] for s in e["plain"])
        with_t = min(s["total_s"] for s in e["telemetry"])
        without_t = min(s["total_s"] for s in e["plain"])
        ratio = _ratio(with_t, without_t)
        over = ratio - 1.0
        return {
            "episode_s": self.z.episode_s,
            "with_total_s": with_t, "without_total_s": without_t,
            "with_wall_s": with_w, "without_wall_s": without_w,
            "overhead": over, "overhead_loop": _ratio(with_w, without_w) - 1.0,
            "ratio": ratio, "target": 1.15, "met": over <= 0.15,
            "mcap_bytes": e["telemetry"][0]["mcap_bytes"],
            "rrd_bytes": e["telemetry"][0]["rrd_bytes"],
            "samples": {"with_total_s": [s["total_s"] for s in e["telemetry"]],
                        "without_total_s": [s["total_s"] for s in e["plain"]]},
            "measured": f"with MCAP + RRD {with_t:.3g} s (+{100 * over:.1f} %)",
            "baseline": f"no recording {without_t:.3g} s",
            "target_text": "overhead <= 15 % (ratio <= 1.15)",
            "note": "end to end (`run` in process, logs closed); overhead_loop compares the "
                    "episode loops only",
        }

    def episode_vs_ode(self) -> dict:
        from arm_testbed.harness import setup as runner
        from arm_testbed.plant.ode import OdePlant
        from arm_testbed.sim.episode import run_episode

        z = self.z
        sc, params = runner.load_setup(SCENARIO, None)
        _log(f"ODE reference episode: {z.ode_s:g} s (scipy DOP853)")
        ode = run_episode(sc, params, duration_s=z.ode_s, plant=OdePlant(sc))
        _log(f"MuJoCo episode without recording: {z.ode_s:g} s")
        mj = run_episode(sc, params, duration_s=z.ode_s)
        e = self.episodes()
        tel = min(s["wall_s"] for s in e["telemetry"]) * z.ode_s / z.episode_s
        ratio = _ratio(tel, ode.wall_s)
        return {
            "episode_s": z.ode_s, "ode_wall_s": ode.wall_s, "ode_status": ode.stop_reason or "ok",
            "mujoco_wall_s": mj.wall_s, "mujoco_telemetry_wall_s": tel,
            "ratio": ratio, "ratio_no_telemetry": _ratio(mj.wall_s, ode.wall_s),
            "target": 1.0, "met": ratio <= 1.0,
            "measured": f"MuJoCo + telemetry {tel:.3g} s (no telemetry {mj.wall_s:.3g} s)",
            "baseline": f"scipy ODE {ode.wall_s:.3g} s",
            "target_text": "<= 1",
            "note": "ratio: the episode with full telemetry (scaled to the ODE horizon when they "
                    "differ) over the ODE episode; ratio_no_telemetry: run_episode alone",
        }

    # sweeps -----------------------------------------------------------------------------------
    def sweeps(self) -> dict:
        return self._cached("sweeps", self._sweeps)

    def _sweep_child(self, episodes: int, duration: float, tag: str) -> dict:
        out = self.tmp / f"sweep_{tag}"
        out.mkdir(parents=True, exist_ok=True)
        res = out / "child.json"
        argv = ["sweep", "--scenario", SCENARIO, "--episodes", str(episodes), "--duration",
                f"{duration:g}", "--seed", str(SEED), "--json", "--out", str(out)]
        _log(f"sweep of {episodes} episodes x {duration:g} s in a child process")
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "arm_testbed.experiments.bench", "--child", str(res),
                               "--", *argv], stdout=subprocess.DEVNULL, check=False)
        wall = time.perf_counter() - t0
        if proc.returncode != 0 or not res.exists():
            raise RuntimeError(f"sweep child ({episodes} episodes) exited with {proc.returncode}")
        child = json.loads(res.read_text())
        if child["rc"] != 0:
            raise RuntimeError(f"arm-testbed sweep exited with {child['rc']}")
        child["process_wall_s"] = wall
        return child

    def _sweeps(self) -> dict:
        small = self._sweep_child(self.z.memory_small, self.z.sweep_s, "small")
        big = self._sweep_child(self.z.sweep_episodes, self.z.sweep_s, "big")
        return {"small": small, "big": big}

    def _arm_steps(self, summary: dict, episodes: int, duration: float) -> tuple[int, str]:
        from arm_testbed.model import scenario

        per = int(round(duration / scenario.load(SCENARIO).physics_dt_s))
        if summary.get("arm_steps") is not None:
            return int(summary["arm_steps"]), "sweep summary arm_steps"
        if summary.get("l2_episodes") is not None:
            return (episodes + int(summary["l2_episodes"])) * per, "episodes + l2_episodes"
        return 2 * episodes * per, "assumed: every episode plus its zero-initial-state L2 twin"

    def sweep_work(self) -> dict:
        big = self.sweeps()["big"]
        s = big["summary"]
        eps = int(s.get("episodes", self.z.sweep_episodes))
        steps, source = self._arm_steps(s, eps, self.z.sweep_s)
        return {"episodes": eps, "arm_steps": steps, "arm_steps_source": source,
                "engine": s.get("engine"),
                "wall_s": float(s["wall_s"]), "process_wall_s": big["process_wall_s"]}

    def montecarlo_vs_rollout(self) -> dict:
        w = self.sweep_work()
        rb = self._cached("rollout", lambda: rollout_baseline(w["arm_steps"],
                                                              self.z.rollout_budget_s))
        ratio = _ratio(w["wall_s"], rb["seconds"])
        return {
            "episodes": w["episodes"], "episode_s": self.z.sweep_s, "arm_steps": w["arm_steps"],
            "arm_steps_source": w["arm_steps_source"], "engine": w["engine"],
            "sweep_wall_s": w["wall_s"],
            "sweep_process_wall_s": w["process_wall_s"],
            "sweep_us_per_arm_step": 1e6 * w["wall_s"] / w["arm_steps"],
            "rollout_s": rb["seconds"], "rollout_us_per_arm_step": rb["us_per_step"],
            "rollout_threads": rb["threads"], "rollout_extrapolated": rb["extrapolated"],
            "rollout_steps_run": rb["steps_run"],
            "ratio": ratio, "target": 1.0, "met": ratio <= 1.0,
            "measured": f"sweep {w['episodes']} x {self.z.sweep_s:g} s: {w['wall_s']:.3g} s",
            "baseline": f"mujoco.rollout {w['arm_steps']:.3g} arm-steps on {rb['threads']} "
                        f"threads: {rb['seconds']:.3g} s"
                        + (" (extrapolated)" if rb["extrapolated"] else ""),
            "target_text": "<= 1.0",
            "note": "sweep_wall_s is the sweep command's wall_s (the sweep alone, without "
                    "interpreter start and figure)",
        }

    def montecarlo_vs_serial(self) -> dict:
        w = self.sweep_work()
        sb = self._cached("serial", lambda: serial_baseline(self.z.serial_episodes,
                                                            self.z.sweep_s,
                                                            self.z.serial_budget_s))
        serial = sb["s_per_arm_step"] * w["arm_steps"]
        speedup = _ratio(serial, w["wall_s"])
        per_episode = sb["s_per_arm_step"] * self.z.sweep_s / sb["dt"]
        return {
            "episodes": w["episodes"], "sweep_wall_s": w["wall_s"], "arm_steps": w["arm_steps"],
            "serial_equivalent_s": serial,
            "serial_episodes_timed": sb["episodes"], "serial_episode_s": sb["durations_s"][-1],
            "serial_durations_s": sb["durations_s"],
            "serial_timed_s": sb["seconds"], "serial_per_episode_s": per_episode,
            "serial_episodes_only_s": per_episode * w["episodes"],
            "speedup": speedup, "ratio": speedup, "target": 10.0, "met": speedup >= 10.0,
            "measured": f"sweep {w['wall_s']:.3g} s",
            "baseline": f"serial run_episode, {sb['episodes']} episodes ({_durations(sb)}) timed, "
                        f"extrapolated to the sweep's arm-steps: {serial:.3g} s",
            "target_text": ">= 10x faster (ratio = serial / sweep)",
            "note": "serial_equivalent_s = serial time per arm-step x the sweep's arm-steps "
                    "(its L2-gain episodes included); serial_episodes_only_s counts the "
                    "episodes alone",
        }

    def memory(self) -> dict:
        sw = self.sweeps()
        small, big = sw["small"], sw["big"]
        ratio = _ratio(big["tree_peak_kb"], small["tree_peak_kb"])
        mb = 1.0 / 1024
        return {
            "episodes_small": self.z.memory_small, "episodes_big": self.z.sweep_episodes,
            "episode_s": self.z.sweep_s,
            "peak_rss_small_mb": small["tree_peak_kb"] * mb,
            "peak_rss_big_mb": big["tree_peak_kb"] * mb,
            "rss_at_start_mb": {"small": small["rss_start_kb"] * mb,
                                "big": big["rss_start_kb"] * mb},
            "sampled_peak_mb": {"small": small["sampled_peak_kb"] * mb,
                                "big": big["sampled_peak_kb"] * mb},
            "ru_maxrss_small_mb": {"self": small["ru_self_kb"] * mb,
                                   "children": small["ru_children_kb"] * mb},
            "ru_maxrss_big_mb": {"self": big["ru_self_kb"] * mb,
                                 "children": big["ru_children_kb"] * mb},
            "ratio": ratio, "target": 1.5, "met": ratio <= 1.5,
            "measured": f"{self.z.sweep_episodes} episodes: {big['tree_peak_kb'] * mb:.0f} MB",
            "baseline": f"{self.z.memory_small} episodes: {small['tree_peak_kb'] * mb:.0f} MB",
            "target_text": "<= 1.5",
            "note": "peak RSS: the larger of the sweep process's ru_maxrss and the summed RSS "
                    "of it and its workers sampled every 20 ms (sampled_peak_mb); rss_at_start_mb: "
                    "the child interpreter before the sweep command is imported; ru_maxrss "
                    "values are per process (children: the largest)",
        }

    def sweep_thread_scaling(self) -> dict:
        """The same episodes through run_batch (the episode kernel on a thread pool) on 1 and
        on 2 threads, in process, interleaved; results must be identical."""
        from arm_testbed.harness import setup as runner
        from arm_testbed.sim.batch_episodes import run_batch
        from arm_testbed.sim.episode import draw_exogenous
        from arm_testbed.sim.montecarlo import GRID_TICKS, episode_seeds

        z = self.z
        sc, params = runner.load_setup(SCENARIO, None)
        exos = [draw_exogenous(sc, s, z.scaling_s)
                for s in episode_seeds(SEED, z.scaling_episodes)]
        n_ticks = int(math.floor(z.scaling_s / params.period_s + 1e-9))
        n_grid = (n_ticks + GRID_TICKS - 1) // GRID_TICKS
        run_batch(sc, params, exos[:1], 0.1, 10, GRID_TICKS, nthread=2)  # compile / load
        times: dict[int, list[float]] = {1: [], 2: []}
        sums = {}
        for _ in range(z.repeats):
            for nthread in (1, 2):
                _log(f"sweep_thread_scaling: {z.scaling_episodes} episodes x {z.scaling_s:g} s "
                     f"on {nthread} thread(s)")
                t0 = time.perf_counter()
                b = run_batch(sc, params, exos, z.scaling_s, n_grid, GRID_TICKS, nthread=nthread)
                times[nthread].append(time.perf_counter() - t0)
                sums[nthread] = b.sum_x2.tobytes() + b.l2_num.tobytes()
        t1, t2 = min(times[1]), min(times[2])
        ratio = _ratio(t1, t2)
        return {
            "episodes": z.scaling_episodes, "episode_s": z.scaling_s,
            "one_thread_s": t1, "two_threads_s": t2, "cores_usable": len(os.sched_getaffinity(0)),
            "identical_results": sums[1] == sums[2],
            "samples": {"one_thread_s": times[1], "two_threads_s": times[2]},
            "ratio": ratio, "target": 1.7, "met": ratio >= 1.7,
            "measured": f"2 threads {t2:.3g} s", "baseline": f"1 thread {t1:.3g} s",
            "target_text": ">= 1.7 (ratio = 1 thread / 2 threads)",
            "note": "the sweep's engine (arm_testbed.sim.batch_episodes.run_batch): one MjData "
                    "and one nogil kernel call per running episode; on a shared machine the "
                    "second core may be busy with other work",
        }

    def memory_long_run(self) -> dict:
        """Peak RSS of `run --duration long_run_s --no-rrd` (MCAP on) in a child process,
        beside a 10 s run: memory must not grow with the horizon."""
        z = self.z
        rows = {}
        for tag, dur in (("short", 10.0), ("long", z.long_run_s)):
            out = self.tmp / f"long_{tag}"
            out.mkdir(parents=True, exist_ok=True)
            res = out / "child.json"
            argv = ["run", "--scenario", SCENARIO, "--duration", f"{dur:g}", "--no-rrd",
                    "--json", "--force", "--out", str(out), "--name", tag]
            _log(f"memory_long_run: `run --duration {dur:g} --no-rrd` in a child process")
            proc = subprocess.run([sys.executable, "-m", "arm_testbed.experiments.bench",
                                   "--child", str(res), "--", *argv],
                                  stdout=subprocess.DEVNULL, check=False)
            child = json.loads(res.read_text()) if res.exists() else {"rc": proc.returncode}
            if child.get("rc") not in (0,):
                raise RuntimeError(f"run --duration {dur:g} exited with {child.get('rc')}")
            mcap = (child.get("summary") or {}).get("mcap")
            valid = False
            if mcap:  # O(1) memory: read_log would hold the 24 h log's columns (≈ 40 GB)
                from arm_testbed.telemetry.mcap_read import check_complete

                valid = check_complete(Path(mcap))
                Path(mcap).unlink(missing_ok=True)
            rows[tag] = {"duration_s": dur, "peak_mb": child["tree_peak_kb"] / 1024,
                         "wall_s": child["wall_total_s"], "mcap_valid": valid}
        peak = rows["long"]["peak_mb"]
        return {
            "short": rows["short"], "long": rows["long"], "peak_rss_mb": peak,
            "growth": _ratio(peak, rows["short"]["peak_mb"]), "target_mb": 500.0,
            "ratio": _ratio(peak, 500.0), "target": 1.0,
            "met": peak <= 500.0 and rows["long"]["mcap_valid"],
            "measured": f"{z.long_run_s:g} s run: {peak:.0f} MB peak RSS"
                        f"{'' if rows['long']['mcap_valid'] else ' (MCAP not valid)'}",
            "baseline": f"10 s run: {rows['short']['peak_mb']:.0f} MB",
            "target_text": "<= 500 MB peak RSS and a valid MCAP (ratio: peak / 500 MB)",
            "note": "the episode holds one block of rows; metrics and the figure's envelope are "
                    "streamed; the MCAP's CRCs and summary are checked (streamed) and it is "
                    "deleted",
        }

    def memory_replay(self) -> dict:
        """Peak RSS of `replay LOG --json` and `replay LOG --json --verify` (child processes)
        of a replay_long_s log against a replay_short_s one: reading, metrics and the
        re-simulation are streamed, so memory must not grow with the log's length."""
        z = self.z
        rows: dict[str, dict] = {}
        for tag, dur in (("short", z.replay_short_s), ("long", z.replay_long_s)):
            out = self.tmp / f"replay_{tag}"
            out.mkdir(parents=True, exist_ok=True)
            _log(f"memory_replay: writing a {dur:g} s log")
            subprocess.run([sys.executable, "-m", "arm_testbed.cli", "run", "--scenario", SCENARIO,
                            "--duration", f"{dur:g}", "--no-rrd", "--no-figure", "--force",
                            "--out", str(out), "--name", tag], stdout=subprocess.DEVNULL, check=True)
            mcap = out / f"{tag}.mcap"
            row = {"duration_s": dur, "mcap_mb": mcap.stat().st_size / 2**20}
            for mode, extra in (("replay", []), ("verify", ["--verify"])):
                res = out / f"{mode}.json"
                _log(f"memory_replay: `replay --json {' '.join(extra)}` of the {dur:g} s log")
                subprocess.run([sys.executable, "-m", "arm_testbed.experiments.bench", "--child",
                                str(res), "--", "replay", str(mcap), "--json", *extra],
                               stdout=subprocess.DEVNULL, check=False)
                child = json.loads(res.read_text()) if res.exists() else {"rc": None}
                if child.get("rc") != 0:
                    raise RuntimeError(f"replay {' '.join(extra)} of the {dur:g} s log exited "
                                       f"with {child.get('rc')}")
                summary = child["summary"] or {}
                if mode == "verify" and (summary.get("verify") or {}).get("outcome") != "identical":
                    raise RuntimeError(f"replay --verify of the {dur:g} s log: not identical")
                row[f"{mode}_peak_mb"] = child["tree_peak_kb"] / 1024
                row[f"{mode}_wall_s"] = child["wall_total_s"]
            mcap.unlink(missing_ok=True)
            rows[tag] = row
        s, g = rows["short"], rows["long"]
        growth = {m: _ratio(g[f"{m}_peak_mb"], s[f"{m}_peak_mb"]) for m in ("replay", "verify")}
        ratio = max(growth.values())
        return {
            "short": s, "long": g, "growth": growth, "ratio": ratio, "target": 1.3,
            "met": ratio <= 1.3,
            "measured": f"{g['duration_s']:g} s log: replay {g['replay_peak_mb']:.0f} MB, "
                        f"--verify {g['verify_peak_mb']:.0f} MB",
            "baseline": f"{s['duration_s']:g} s log: replay {s['replay_peak_mb']:.0f} MB, "
                        f"--verify {s['verify_peak_mb']:.0f} MB",
            "target_text": "<= 1.3 (peak RSS long / short, the larger of replay and --verify)",
            "note": "peak RSS of each replay child process (ru_maxrss or the sampled RSS, the "
                    "larger); the log is read one chunk at a time, metrics streamed, the "
                    "re-simulation compared block by block",
        }

    def replay_vs_run(self) -> dict:
        return replay_vs_run(self.z, self.tmp)

    # start-up --------------------------------------------------------------------------------------
    def _process(self, argv: list[str]) -> tuple[float, dict | None]:
        """Wall time of ``arm-testbed ARGV`` in a fresh process, and its --json object."""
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

    def cli_help_s(self) -> dict:
        """`arm-testbed --help` and `arm-testbed run --help`, best of a few fresh processes."""
        n = 3 if self.quick else 7

        def best(argv: list[str]) -> float:
            return min(self._process(argv)[0] for _ in range(n))

        t0 = time.perf_counter()
        bare = min(_timed_python() for _ in range(n))
        _log(f"cli_help_s: bare interpreter {bare:.3f} s ({time.perf_counter() - t0:.1f} s)")
        top, run = best(["--help"]), best(["run", "--help"])
        worst = max(top, run)
        return {
            "help_s": top, "run_help_s": run, "bare_python_s": bare, "target_s": 0.3,
            "ratio": _ratio(worst, 0.3), "target": 1.0, "met": worst <= 0.3,
            "measured": f"--help {top:.3f} s, run --help {run:.3f} s",
            "baseline": f"bare interpreter {bare:.3f} s",
            "target_text": "<= 0.3 s (ratio: the slower / 0.3 s)",
        }

    def startup_s(self) -> dict:
        """A 0.01 s run without files in a fresh process (warm compile cache): the process time
        and the start-up, process time minus the episode's wall time."""
        argv = ["run", "--scenario", SCENARIO, "--duration", "0.01", "--no-rrd", "--no-mcap",
                "--no-figure", "--json", "--out", str(self.tmp)]
        self._process(argv)  # warms the compile cache and the page cache
        samples = [self._process(argv) for _ in range(2 if self.quick else 5)]
        wall, js = min(samples, key=lambda w: w[0])
        startup = wall - float(js["wall_s"])
        return {
            "process_s": wall, "episode_wall_s": js["wall_s"], "startup_s": startup,
            "samples_s": [w for w, _ in samples], "target_s": 1.0,
            "ratio": _ratio(wall, 1.0), "target": 1.0, "met": wall <= 1.0,
            "measured": f"process {wall:.2f} s (start-up {startup:.2f} s)",
            "baseline": f"episode {js['wall_s']:.3f} s",
            "target_text": "process <= 1.0 s with a warm compile cache (ratio: process / 1 s)",
        }

    def main_job_vs_episode(self) -> dict:
        """The main job as a user runs it (MCAP, RRD and PNG written): its process time against
        its episode's wall time."""
        dur = self.z.episode_s
        out = self.tmp / "main_job"
        argv = ["run", "--scenario", SCENARIO, "--duration", f"{dur:g}", "--json", "--force",
                "--out", str(out), "--name", "main"]
        samples = [self._process(argv) for _ in range(1 if self.quick else 2)]
        wall, js = min(samples, key=lambda w: w[0])
        ratio = _ratio(wall, float(js["wall_s"]))
        return {
            "process_s": wall, "episode_wall_s": js["wall_s"], "duration_s": dur,
            "files": [k for k in ("mcap", "rrd", "png") if js.get(k)],
            "ratio": ratio, "target": 1.5, "met": ratio <= 1.5,
            "measured": f"process {wall:.2f} s ({dur:g} s run, MCAP + RRD + PNG)",
            "baseline": f"episode wall {js['wall_s']:.2f} s",
            "target_text": "process <= 1.5x the episode's wall_s",
        }

    # sweeps on a cluster ---------------------------------------------------------------------------
    def cluster_vs_local(self) -> dict:
        """The large sweep on ``--cluster local:2`` against the local threaded one (the "big"
        sweep of the rows above: same episodes, same seed, same work units)."""
        local = self.sweeps()["big"]
        out = self.tmp / "sweep_cluster"
        out.mkdir(parents=True, exist_ok=True)
        res = out / "child.json"
        argv = ["sweep", "--scenario", SCENARIO, "--episodes", str(self.z.sweep_episodes),
                "--duration", f"{self.z.sweep_s:g}", "--seed", str(SEED), "--json", "--out",
                str(out), "--cluster", "local:2"]
        _log(f"sweep of {self.z.sweep_episodes} episodes x {self.z.sweep_s:g} s on "
             "--cluster local:2 in a child process")
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "arm_testbed.experiments.bench", "--child",
                               str(res), "--", *argv], stdout=subprocess.DEVNULL, check=False)
        process_wall = time.perf_counter() - t0
        child = json.loads(res.read_text()) if res.exists() else {"rc": proc.returncode}
        if proc.returncode != 0 or child["rc"] != 0:
            raise RuntimeError(f"sweep --cluster local:2 exited with {child['rc']}")
        a, b = local["summary"], child["summary"]
        skip = {"wall_s", "png", "cluster", "estimate"}  # estimate: free memory and disk now
        differ = sorted(k for k in set(a) | set(b) if k not in skip and a.get(k) != b.get(k))
        ratio = _ratio(b["wall_s"], a["wall_s"])
        return {
            "episodes": self.z.sweep_episodes, "episode_s": self.z.sweep_s,
            "work_units": b.get("work_units"), "unit_episodes": b.get("unit_episodes"),
            "cluster_wall_s": b["wall_s"], "local_wall_s": a["wall_s"],
            "cluster_process_wall_s": process_wall,
            "local_process_wall_s": local["process_wall_s"],
            "cluster_peak_rss_mb": child["tree_peak_kb"] / 1024,
            "statistics_equal": not differ, "statistics_differ": differ,
            "overhead": ratio - 1.0, "ratio": ratio, "target": 1.10,
            "met": ratio <= 1.10 and not differ,
            "measured": f"local:2 {b['wall_s']:.3g} s"
                        + ("" if not differ else f" (statistics differ: {', '.join(differ)})"),
            "baseline": f"local threads {a['wall_s']:.3g} s",
            "target_text": "overhead <= 10 % (ratio <= 1.10), statistics bit for bit",
            "note": "wall_s of each sweep command: the cluster's includes starting the "
                    "LocalCluster, checking the workers' code and closing it; both sweeps cut "
                    "the episodes into the same work units",
        }

    # synthesis ----------------------------------------------------------------------------------
    def synth_scaling(self) -> dict:
        return synth_scaling(self.z.synth_modes, self.z.synth_states)


# -- baselines -----------------------------------------------------------------------------------
def rollout_baseline(arm_steps: int, budget_s: float, nstep_block: int = 1000,
                     batch: int = 1000) -> dict:
    """``mujoco.rollout`` of ``arm_steps`` arm-steps on all cores, in blocks of
    ``batch`` arms × ``nstep_block`` steps (bounded memory), each block continuing from the
    last; past ``budget_s`` the remaining blocks are extrapolated per arm-step."""
    import mujoco
    from mujoco import rollout

    from arm_testbed.model import scenario

    sc = scenario.load(SCENARIO)
    models = _arm_models()
    threads = os.cpu_count() or 1
    batch = max(1, min(batch, arm_steps // nstep_block or 1))
    nstep = min(nstep_block, max(1, arm_steps // batch))
    mlist = [models[i % len(models)] for i in range(batch)]  # all modes, same size signature
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    cspec = mujoco.mjtState.mjSTATE_CTRL | mujoco.mjtState.mjSTATE_QFRC_APPLIED
    m0 = models[0]
    nstate, nctrl = mujoco.mj_stateSize(m0, spec), mujoco.mj_stateSize(m0, cspec)
    d = mujoco.MjData(m0)
    d.qpos[0], d.qvel[0] = sc.system.x0
    s0 = np.empty(nstate)
    mujoco.mj_getState(m0, d, s0, spec)
    state0 = np.tile(s0, (batch, 1))
    rng = np.random.default_rng(0)
    rho = sc.system.torque_limit
    control = np.empty((batch, nstep, nctrl))
    control[..., 0] = rng.uniform(-1.2 * rho, 1.2 * rho, (batch, 1))  # held, saturating sometimes
    control[..., 1] = 0.1 * np.sin(np.linspace(0, 2 * np.pi, nstep))[None, :]
    out = np.empty((batch, nstep, nstate))
    sens = np.empty((batch, nstep, m0.nsensordata))
    blocks = max(1, math.ceil(arm_steps / (batch * nstep)))
    datas = [mujoco.MjData(m0) for _ in range(threads)]
    _log(f"rollout baseline: {blocks} block(s) of {batch} arms x {nstep} steps on "
         f"{threads} threads")
    done = 0
    elapsed = 0.0
    with rollout.Rollout(nthread=threads) as r:
        for _ in range(blocks):
            t0 = time.perf_counter()
            r.rollout(mlist, datas, state0, control, control_spec=cspec, skip_checks=True,
                      nstep=nstep, state=out, sensordata=sens)
            elapsed += time.perf_counter() - t0
            done += batch * nstep
            state0 = np.ascontiguousarray(out[:, -1, :])
            if elapsed > budget_s:
                break
    per = elapsed / done
    return {"seconds": per * arm_steps, "us_per_step": 1e6 * per, "threads": threads,
            "steps_run": done, "extrapolated": done < arm_steps}


def serial_baseline(episodes: int, duration_s: float, budget_s: float) -> dict:
    """Time ``episodes`` single episodes through ``run_episode`` (the sweep's seeds); when the
    first shows that all of them would overrun ``budget_s``, the others run a shorter horizon
    (the time per arm-step is what is extrapolated)."""
    from arm_testbed.harness import setup as runner
    from arm_testbed.sim.episode import run_episode
    from arm_testbed.sim.montecarlo import episode_seeds

    sc, params = runner.load_setup(SCENARIO, None)
    seeds = episode_seeds(SEED, episodes)
    dt = sc.physics_dt_s
    durations, times = [], []
    dur = duration_s
    _log(f"serial baseline: {episodes} episodes through run_episode (budget {budget_s:g} s)")
    for k, seed in enumerate(seeds):
        t0 = time.perf_counter()
        run_episode(sc, params, seed=seed, duration_s=dur)
        times.append(time.perf_counter() - t0)
        durations.append(dur)
        if k == 0 and episodes > 1:
            left = budget_s - times[0]
            per_s = times[0] / dur
            if per_s * dur * (episodes - 1) > left:
                dur = max(params.period_s * 10, left / (episodes - 1) / per_s)
                dur = math.floor(dur / params.period_s) * params.period_s
    steps = sum(round(d / dt) for d in durations)
    total = sum(times)
    return {"episodes": episodes, "durations_s": durations, "seconds": total,
            "s_per_arm_step": total / steps, "dt": dt}


def _durations(sb: dict) -> str:
    d = sb["durations_s"]
    if len(set(d)) == 1:
        return f"{d[0]:g} s each"
    return f"{d[0]:g} s, then {len(d) - 1} x {d[-1]:g} s"


# -- random Theorem-4 problems -------------------------------------------------------------------
def random_rates(s: int, rng: np.random.Generator):
    """A partially known TRM like eq. (48): per row, all known, or λii known with some
    off-diagonal rates unknown, or λii unknown with some off-diagonal rates unknown.

    Rows with λii unknown imply X1i ⪯ X1j for their unknown j (eqs. 44 + 45 with the margin ε);
    a cycle of such rows would force equalities and leave no strictly feasible point, so among
    them unknown entries point only to higher-numbered rows.
    """
    from arm_testbed.model.markov import validate_generator

    full = rng.uniform(0.05, 0.5, (s, s))
    np.fill_diagonal(full, 0.0)
    np.fill_diagonal(full, -full.sum(axis=1))
    known = full.copy()
    kinds = rng.integers(3, size=s)  # 0 known row, 1 λii known, 2 λii unknown
    if s == 2:
        kinds[kinds == 1] = 0  # one unknown off-diagonal would be fixed by the row sum anyway
    kmax = max(1, s // 3)
    for i in range(s):
        if kinds[i] == 0:
            continue
        if kinds[i] == 2:
            known[i, i] = np.nan
        cand = [j for j in range(s) if j != i and (kinds[i] == 1 or kinds[j] != 2 or j > i)]
        if cand:
            k = min(int(rng.integers(1, kmax + 1)), len(cand))
            known[i, rng.choice(cand, k, replace=False)] = np.nan
    return validate_generator(known, "bench", "rates"), full


def random_system(s: int, n: int, rng: np.random.Generator, r: int = 2):
    """A random MJS of the arm's shape: n states, scalar input, r = 2 exosystem states.

    A_i = A0 + small mode perturbation, with A0's spectral abscissa set to SYNTH_ABSCISSA
    (harder open-loop-unstable draws are infeasible or borderline at γ = 2 for many modes, which
    measures the solvers' failure handling, not their speed); B_i a scaled common direction
    (controllable generically); W a common rotation with V_i near a common V0 (a common
    observer gain L exists); M, N, E, G small; z = x.
    """
    from arm_testbed.model.system import MJSystem, Mode

    a0 = rng.normal(0.0, 0.5 / np.sqrt(n), (n, n))
    a0 -= (np.linalg.eigvals(a0).real.max() - SYNTH_ABSCISSA) * np.eye(n)
    b0 = rng.normal(0.0, 1.0, (n, 1))
    b0 /= np.linalg.norm(b0)
    v0 = rng.normal(0.0, 1.0, (1, r))
    v0 /= np.linalg.norm(v0)
    w = np.array([[0.0, 0.5], [-0.5, 0.0]])
    modes = []
    for _ in range(s):
        modes.append(Mode(
            A=a0 + 0.1 * rng.normal(0.0, 1.0 / np.sqrt(n), (n, n)),
            B=b0 * rng.uniform(0.5, 1.5),
            E=0.05 * rng.normal(0.0, 1.0, (n, 1)),
            M=0.1 * rng.normal(0.0, 1.0, (n, 1)) / np.sqrt(n),
            N=0.1 * rng.normal(0.0, 1.0, (1, n)) / np.sqrt(n),
            W=w, G=0.1 * rng.normal(0.0, 1.0, (r, 1)),
            V=v0 + 0.1 * rng.normal(0.0, 1.0, (1, r)),
            C1=np.eye(n), C2=np.zeros((n, r)),
        ))
    rates, full = random_rates(s, rng)
    return MJSystem(modes=tuple(modes), rates=rates, true_rates=full, torque_limit=1.0,
                    x0=np.zeros(n), omega0=np.zeros(r), initial_mode=0,
                    source=f"bench random system s={s} n={n}")


def _solve_cell(system, solver: str, **kw) -> dict:
    from arm_testbed.synthesis import theorem4

    t0 = time.perf_counter()
    res = theorem4.synthesize(system, solver=solver, **kw)
    wall = time.perf_counter() - t0
    return {"seconds": wall, "solve_s": res.solve_s, "status": res.status, "certified": res.ok,
            "worst_margin": res.min_margin, "failing": res.failing[:3]}


def _arm_synthesis_kw() -> tuple[Any, dict]:
    """The arm (example2) with its scenario's [synthesis] settings, as `arm-testbed synth`."""
    import argparse

    from arm_testbed.commands import synth
    from arm_testbed.model import scenario

    sc = scenario.load(SCENARIO)
    args = argparse.Namespace(theorem=None, gamma=None, minimize_gamma=False, mu=None, lam=None,
                              q=None, epsilon=None, max_gain=None, max_observer_gain=None,
                              solver=None)
    st = synth.settings(args, sc)
    return sc.system, dict(gamma=st.gamma, mu_i=st.mu_i, eps=st.eps, max_gain=st.max_gain,
                           max_observer_gain=st.max_observer_gain)


def synth_scaling(modes: tuple[int, ...], states: tuple[int, ...]) -> dict:
    import cvxpy  # noqa: F401  (import cost kept out of the timings)

    solvers = ("clarabel", "scs")
    arm, arm_kw = _arm_synthesis_kw()
    _log("synthesis: warm-up solve (cvxpy's first compile is not timed)")
    _solve_cell(random_system(2, 2, np.random.default_rng([7, 0, 0])), "clarabel",
                gamma=SYNTH_GAMMA)
    arm_row = {sv: _solve_cell(arm, sv, **arm_kw) for sv in solvers}
    cells = []
    for s in modes:
        for n in states:
            system = random_system(s, n, np.random.default_rng([7, s, n]))
            row = {"s": s, "n": n}
            for sv in solvers:
                row[sv] = _solve_cell(system, sv, gamma=SYNTH_GAMMA)
            row["time_ratio"] = _ratio(row["clarabel"]["seconds"], row["scs"]["seconds"])
            cells.append(row)
            _log(f"synthesis s={s} n={n}: clarabel {row['clarabel']['seconds']:.2f} s "
                 f"({row['clarabel']['status']}), scs {row['scs']['seconds']:.2f} s "
                 f"({row['scs']['status']})")
    three = [arm_row["clarabel"]["seconds"]] + [c["clarabel"]["seconds"] for c in cells
                                                if c["s"] == 3]
    ratios = [c["time_ratio"] for c in cells] + \
        [_ratio(arm_row["clarabel"]["seconds"], arm_row["scs"]["seconds"])]
    geo = float(np.exp(np.mean(np.log(ratios))))
    worst = {sv: min((c[sv]["worst_margin"] for c in cells if c[sv]["certified"]),
                     default=None) for sv in solvers}
    certified = {sv: sum(c[sv]["certified"] for c in cells) for sv in solvers}
    largest = max(cells, key=lambda c: (c["s"], c["n"])) if cells else None
    return {
        "arm": arm_row, "arm_settings": {k: v for k, v in arm_kw.items() if k != "mu_i"},
        "random_gamma": SYNTH_GAMMA, "random_open_loop_abscissa": SYNTH_ABSCISSA,
        "cells": cells, "three_mode_max_s": max(three),
        "clarabel_total_s": sum(c["clarabel"]["seconds"] for c in cells),
        "scs_total_s": sum(c["scs"]["seconds"] for c in cells),
        "certified": certified, "problems": len(cells),
        "worst_margin": worst,
        "ratio": geo, "target": 0.5, "met": max(three) <= 0.5,
        "measured": f"3 modes (arm + random s=3): max {max(three):.3g} s with Clarabel",
        "baseline": f"SCS; Clarabel/SCS time ratio {geo:.2f} (geometric mean)"
                    + (f"; largest s={largest['s']} n={largest['n']}: "
                       f"{largest['clarabel']['seconds']:.2f} s vs {largest['scs']['seconds']:.2f} s"
                       if largest else ""),
        "target_text": "3 modes <= 0.5 s",
        "note": "seconds: build + solve + numpy re-check (theorem4.synthesize); worst_margin: "
                "the smallest LMI margin over the certified problems (-lambda_max of the "
                "'< 0' blocks, lambda_min of the '> 0' ones; epsilon = 1e-6 imposed); ratio: "
                "geometric mean of the Clarabel/SCS time ratios",
    }


# -- replay against the run that wrote the log ------------------------------------------------------
def replay_vs_run(z: Sizes, tmp: Path) -> dict:
    """Wall time of `replay LOG --json` against that of the `run --no-rrd --no-figure` that
    wrote LOG (an episode_s log), each a fresh process with a warm compile cache, measured side
    by side, best of z.repeats; the replay reads every chunk and recomputes the metrics."""
    out = tmp / "replay_vs_run"
    out.mkdir(parents=True, exist_ok=True)
    mcap = out / "r.mcap"
    run_argv = ["run", "--scenario", SCENARIO, "--duration", f"{z.episode_s:g}", "--no-rrd",
                "--no-figure", "--json", "--force", "--out", str(out), "--name", "r"]
    replay_argv = ["replay", str(mcap), "--json"]

    def timed(argv: list[str]) -> tuple[float, dict]:
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "arm_testbed.cli", *argv],
                              capture_output=True, text=True, check=False)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            raise RuntimeError(f"arm-testbed {' '.join(argv[:2])} exited {proc.returncode}: "
                               f"{proc.stderr.strip()[-300:]}")
        return wall, json.loads(proc.stdout)

    _log(f"replay_vs_run: warming up on a {z.episode_s:g} s log")
    timed(run_argv)
    timed(replay_argv)
    runs, replays = [], []
    for _ in range(z.repeats):
        _log(f"replay_vs_run: `run --duration {z.episode_s:g} --no-rrd`, then `replay` of its log")
        runs.append(timed(run_argv)[0])
        wall, js = timed(replay_argv)
        if not js.get("complete") or js.get("metrics_match_run") is False:
            raise RuntimeError("replay_vs_run: the replayed log is incomplete or its metrics "
                               "differ from the run's")
        replays.append(wall)
    size_mb = mcap.stat().st_size / 2**20
    mcap.unlink(missing_ok=True)
    run_s, replay_s = min(runs), min(replays)
    ratio = _ratio(replay_s, run_s)
    return {
        "episode_s": z.episode_s, "run_s": run_s, "replay_s": replay_s, "mcap_mb": size_mb,
        "samples": {"run_s": runs, "replay_s": replays},
        "ratio": ratio, "target": 1.0, "met": ratio <= 1.0,
        "measured": f"replay {replay_s:.2f} s", "baseline": f"run {run_s:.2f} s",
        "target_text": "<= 1.0 (replay wall / wall of the run that wrote the log, processes)",
        "note": "both are whole processes (start-up included); the replay decodes each chunk's "
                "tick messages in one compiled call (telemetry/mcap_decode.py)",
    }


# -- running and rendering -----------------------------------------------------------------------
def run(keys: list[str] | None = None, quick: bool = False) -> dict:
    """Run the rows in ``keys`` (default: all) and return the JSON object."""
    keys = list(KEYS) if not keys else keys
    sizes = QUICK if quick else FULL
    from arm_testbed.platform_fingerprint import fingerprint

    out: dict[str, Any] = {"machine": machine_info(), "quick": quick,
                           "sizes": dataclasses.asdict(sizes),
                           # CPU, ISA features numpy/numba use, OS, libc, BLAS, versions
                           "platform": fingerprint(),
                           # quick sizes: "met" is computed, but the targets are for full sizes
                           "targets_judged": not quick}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="arm-bench-") as tmp:
        bench = Bench(sizes, quick, Path(tmp))
        for key in KEYS:
            if key not in keys:
                continue
            k0 = time.perf_counter()
            try:
                out[key] = getattr(bench, key)()
            except Exception as exc:  # a failed row is reported, the others still run
                traceback.print_exc(file=sys.stderr)
                out[key] = {"error": f"{type(exc).__name__}: {exc}", "met": False}
            _log(f"{key}: done in {time.perf_counter() - k0:.1f} s")
    out["bench_wall_s"] = time.perf_counter() - t0
    return out


def _timed_python() -> float:
    """Wall time of a bare ``python -c pass`` (the interpreter's own start-up)."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "pass"], check=False)
    return time.perf_counter() - t0


def _fmt_ratio(row: dict) -> str:
    r = row.get("ratio")
    return "n/a" if r is None else f"{r:.3g}"


def markdown(result: dict) -> str:
    m = result["machine"]
    lines = [f"Machine: {m['cpu']}, {m['cores']} cores ({m['cores_usable']} usable), Python "
             f"{m['python']}, MuJoCo {m['mujoco']} ({m['integrator']}, dt = "
             f"{m['physics_dt_s']:g} s){' — QUICK sizes' if result.get('quick') else ''}; "
             f"bench wall {result.get('bench_wall_s', 0):.0f} s", ""]
    quick = bool(result.get("quick"))
    if quick:
        lines += ["QUICK sizes: a smoke test. The targets are for the full sizes, so the quick "
                  "rows are not judged (met: —); tiny runs are noise-bound (e.g. telemetry can "
                  "look cheaper than none).", ""]
    lines += ["| key | measured | baseline | ratio | target | met |",
              "|---|---|---|---|---|---|"]

    def met(row: dict) -> str:
        if quick:
            return "—"
        return "yes" if row["met"] else "**no**"

    for key in KEYS:
        row = result.get(key)
        if row is None:
            continue
        if "error" in row:
            lines.append(f"| `{key}` | error: {row['error']} | | | | no |")
            continue
        lines.append(f"| `{key}` | {row['measured']} | {row['baseline']} | {_fmt_ratio(row)} | "
                     f"{row['target_text']} | {met(row)} |")
    syn = result.get("synth_scaling")
    if syn and "cells" in syn:
        lines += ["", "Theorem 4 end to end (build + solve + check), seconds; worst LMI margin "
                  "(> 0: satisfied, ε = 1e-6)", "",
                  "| s | n | Clarabel s | SCS s | Clarabel/SCS | Clarabel margin | SCS margin |",
                  "|---|---|---|---|---|---|---|"]

        def cell(c: dict) -> tuple[str, str]:
            if not c["certified"]:
                return f"{c['seconds']:.3f} ({c['status']})", "—"
            return f"{c['seconds']:.3f}", f"{c['worst_margin']:.2g}"

        arm = syn["arm"]
        rows = [("arm", "2", arm["clarabel"], arm["scs"])]
        rows += [(str(c["s"]), str(c["n"]), c["clarabel"], c["scs"]) for c in syn["cells"]]
        for s, n, a, b in rows:
            (ta, ma), (tb, mb) = cell(a), cell(b)
            lines.append(f"| {s} | {n} | {ta} | {tb} | {_ratio(a['seconds'], b['seconds']):.2f} "
                         f"| {ma} | {mb} |")
    return "\n".join(lines)


# -- profile -------------------------------------------------------------------------------------
def profile(duration_s: float = 10.0, top: int = 30) -> str:
    """Profile one `arm-testbed run` episode with full telemetry (pyinstrument if installed,
    else cProfile) and return the top of the profile as text."""
    import importlib.util

    with tempfile.TemporaryDirectory(prefix="arm-bench-prof-") as tmp:
        argv = ["run", "--scenario", SCENARIO, "--duration", f"{duration_s:g}", "--out", tmp,
                "--name", "prof", "--json", "--force", "--no-figure"]
        _run_cli(["run", "--scenario", SCENARIO, "--duration", "0.1", "--out", tmp, "--name",
                  "warm", "--json", "--force", "--no-figure"])  # imports, first calls: not profiled
        if importlib.util.find_spec("pyinstrument") is not None:
            from pyinstrument import Profiler

            prof = Profiler(interval=0.0005)
            prof.start()
            js, _ = _run_cli(argv)
            prof.stop()
            text = prof.output_text(unicode=True, color=False)
            head = f"pyinstrument, one {duration_s:g} s episode (wall {js['wall_s']:.2f} s)\n"
            return head + text
        import cProfile
        import pstats

        prof = cProfile.Profile()
        prof.enable()
        js, total = _run_cli(argv)
        prof.disable()
        buf = io.StringIO()
        st = pstats.Stats(prof, stream=buf)
        buf.write(f"cProfile (pyinstrument not installed), one {duration_s:g} s episode with "
                  f"MCAP + RRD: run_episode {js['wall_s']:.2f} s, `run` {total:.2f} s "
                  f"(profiler overhead included)\n\n== by own time ==\n")
        st.sort_stats("tottime").print_stats(top)
        buf.write("\n== by cumulative time ==\n")
        st.sort_stats("cumulative").print_stats(top)
        return buf.getvalue()


# -- the sweep child process ---------------------------------------------------------------------
def _tree_rss_kb(root: int) -> int:
    """Summed VmRSS (kB) of ``root`` and all its descendants (Linux /proc)."""
    children: dict[int, list[int]] = {}
    rss: dict[int, int] = {}
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        pid = int(entry.name)
        try:
            with open(f"/proc/{pid}/stat") as f:
                stat = f.read()
            ppid = int(stat[stat.rindex(")") + 2 :].split()[1])
            children.setdefault(ppid, []).append(pid)
            with open(f"/proc/{pid}/statm") as f:
                rss[pid] = int(f.read().split()[1]) * (os.sysconf("SC_PAGE_SIZE") // 1024)
        except (OSError, ValueError, IndexError):
            continue
    total, stack = 0, [root]
    while stack:
        p = stack.pop()
        total += rss.get(p, 0)
        stack.extend(children.get(p, []))
    return total


class _RssSampler(threading.Thread):
    def __init__(self, interval: float = 0.02) -> None:
        super().__init__(daemon=True)
        self.interval = interval
        self.peak = 0
        self.samples = 0
        self._stop_event = threading.Event()
        self.ok = Path("/proc").is_dir()

    def run(self) -> None:
        while self.ok and not self._stop_event.is_set():
            self.peak = max(self.peak, _tree_rss_kb(os.getpid()))
            self.samples += 1
            self._stop_event.wait(self.interval)

    def stop(self) -> None:
        self._stop_event.set()
        self.join()


def _child(out: str, argv: list[str]) -> int:
    """``python -m arm_testbed.experiments.bench --child OUT -- ARGV``: run ``arm-testbed ARGV`` (a sweep
    or a run, with --json) and write its JSON, wall and peak RSS to OUT."""
    from arm_testbed import cli

    start = _tree_rss_kb(os.getpid()) if Path("/proc").is_dir() else 0
    sampler = _RssSampler()
    sampler.start()
    buf = io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(buf):
        rc = cli.main(argv)
    wall = time.perf_counter() - t0
    sampler.stop()
    ru_self = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    ru_children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    text = buf.getvalue().strip()
    summary = json.loads(text.splitlines()[-1]) if rc in (0, 3) and text else None
    peak = max(sampler.peak, ru_self)  # the sampler may miss a short peak of the parent
    Path(out).write_text(json.dumps({
        "rc": rc, "summary": summary, "wall_total_s": wall, "ru_self_kb": ru_self,
        "ru_children_kb": ru_children, "tree_peak_kb": peak, "sampled_peak_kb": sampler.peak,
        "rss_start_kb": start, "rss_samples": sampler.samples,
    }))
    return 0


def _size(path: str | None) -> int | None:
    return Path(path).stat().st_size if path and Path(path).exists() else None


if __name__ == "__main__":
    if len(sys.argv) >= 4 and sys.argv[1] == "--child" and sys.argv[3] == "--":
        sys.exit(_child(sys.argv[2], sys.argv[4:]))
    sys.exit("usage: python -m arm_testbed.experiments.bench --child OUT.json -- SWEEP-ARGS")
