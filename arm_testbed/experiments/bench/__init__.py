"""`arm-testbed bench`: the performance figures, each a ratio against a baseline that runs right
beside it in the same process (the machines are shared and noisy, so absolute times mean little;
the ratios are what is compared with the targets).

The package is computation apart from presentation: each row is a function of a shared
:class:`~arm_testbed.experiments.bench.common.Context` returning a typed
:class:`~arm_testbed.experiments.bench.row.BenchRow` (``runner.ROWS`` lists them), ``runner.run``
collects them into a :class:`~arm_testbed.experiments.bench.row.BenchResult`, and ``render``
turns its JSON object into the Markdown table.

Rows (keys of the JSON object; modules in parentheses):

- ``episode_vs_physics`` (``episodes``): one Example-2 episode as ``arm-testbed run`` runs it
  (2 kHz physics, 1 kHz control; without telemetry and with full-rate MCAP + RRD) against the
  bare physics of the same number of steps, ``mujoco.mj_step(model, data, nstep)`` in C;
- ``episode_vs_ode`` (``episodes``): the same episode against the scipy ODE reference plant
  (:class:`arm_testbed.plant.ode.OdePlant`) of the same closed loop and controller;
- ``telemetry_overhead`` (``episodes``): the same episode with and without recording;
- ``log_bytes_per_sim_s`` (``log_size``): bytes per simulated second of each file;
- ``montecarlo_vs_rollout`` (``sweeps``): ``arm-testbed sweep`` (streamed statistics) against
  ``mujoco.rollout`` of the same number of arm-steps on all cores (``baselines``);
- ``montecarlo_vs_serial`` (``sweeps``): the same sweep against the single-episode path,
  extrapolated per arm-step from a few timed episodes (``baselines``);
- ``synth_scaling`` (``synthesis``): Theorem 4 end to end (build + solve + numpy check),
  Clarabel against SCS, on the arm and on random stabilisable systems (``random_problems``);
- ``sweep_thread_scaling`` (``sweeps``): the sweep's engine on 1 and 2 threads;
- ``sweep_physics_floor`` (``floor``): the sweep's engine and its compiled kernel per control
  tick on one thread against bare ``mj_step`` per tick through the kernel's own ctypes path and
  ``mujoco.rollout`` per tick (CPU time), and what is left that is not physics;
- ``physics_thread_scaling`` (``floor``): bare ``mj_step`` on 1 and 2 threads (the ceiling of
  ``sweep_thread_scaling`` on the machine);
- ``memory`` (``sweeps``): peak RSS of the large sweep against that of a 10-episode sweep;
- ``memory_long_run`` (``memory``): peak RSS of ``run --duration 86400 --no-rrd`` (24 h
  simulated, MCAP read back) beside a 10 s run;
- ``memory_replay`` (``memory``): peak RSS of ``replay LOG --json`` and of ``replay LOG --json
  --verify`` of a 900 s log against those of a 60 s log;
- ``cluster_vs_local`` (``sweeps``): the large sweep on ``--cluster local:2`` against the same
  sweep on local threads; their statistics must be equal bit for bit;
- ``cli_help_s`` (``startup``): ``arm-testbed --help`` and ``arm-testbed run --help`` in a fresh
  process, against a bare interpreter start (target 0.3 s);
- ``startup_s`` (``startup``): ``run --duration 0.01 --no-rrd --no-mcap --no-figure`` in a fresh
  process with a warm compile cache (target: the process in 1.0 s), measured in turn with
  numba's floor (a fresh ``python`` importing numba and calling one cached function: stock,
  ``numba_floor_s``; with scipy deferred, ``numba_floor_no_scipy_s``; and with the cached
  functions loaded without numba's registries too, as the CLI does, ``numba_floor_cli_s``) and
  what the run spends beyond the CLI's floor (``beyond_numba_floor_s``);
- ``main_job_vs_episode`` (``startup``): the main job with its MCAP, RRD and PNG written, its
  process time against its episode's ``wall_s`` (target 1.5);
- ``figures_vs_run_figure`` (``redraw``): ``figures LOG`` in a fresh process against the time
  the ``run`` that wrote LOG spent drawing its PNG (its JSON's ``figure_s``; target 2);
- ``plugin_tick_overhead_us`` (``plugins``): a plug-in episode whose ``step`` returns a constant
  (``constant_plugin``), µs a control tick beyond that ``step`` called alone (target 10), beside
  the built-in law's tick;
- ``gym_vs_inverted_pendulum`` (``gymnasium_envs``): ``MarkovArm-v0`` steps/s against Gymnasium's
  own ``InvertedPendulum-v5`` (both 2 MuJoCo steps a step), same loop, zero action (target ≥ 1);
- ``gym_vector_steps_per_s`` (``gymnasium_envs``): ``MarkovArmVec-v0`` at N = 64, arm-steps/s,
  against Gymnasium's ``SyncVectorEnv`` of 64 ``MarkovArm-v0`` (the same bits).

Timings of repeated measurements are the best of the repeats (the least disturbed by other
load); every sample is kept in the JSON. Nothing here asserts a time: the targets are reported
as met or not. The memory and sweep rows run their command in a measured child process,
``python -m arm_testbed.experiments.bench --child OUT.json -- ARGV`` (``child``).
"""

from arm_testbed.experiments.bench.profile import profile
from arm_testbed.experiments.bench.render import markdown
from arm_testbed.experiments.bench.row import BenchResult, BenchRow, RowFailure
from arm_testbed.experiments.bench.runner import KEYS, ROWS, run

__all__ = ["KEYS", "ROWS", "BenchResult", "BenchRow", "RowFailure", "markdown", "profile", "run"]
