"""The Python API: the same episodes, logs and statistics as the CLI, as functions.

    import arm_testbed as at

    sc = at.load_scenario("example2")
    res = at.simulate(sc, "examples/pd_controller.py:PD", seed=1, duration_s=10,
                      controller_params="examples/pd.toml", out="logs/")
    res.metrics["x_rms"], res.columns["x"].shape, res.mcap
    stats = at.sweep(sc, MyController(), episodes=20, seed=1, duration_s=10)

``controller`` everywhere is one of: ``None`` (the scenario's controller file), a controller TOML
path (the built-in composite law, or a plug-in TOML with a ``[plugin]`` table), a plug-in spec
``"path/to/file.py:ClassName"`` / ``"package.module:ClassName"``, or a ready object satisfying
:class:`arm_testbed.Controller` (``period_s``, ``reset(x0, mode)``, ``step(t, x, mode)``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from arm_testbed.commands import runner
from arm_testbed.model import scenario as _scenario
from arm_testbed.model.scenario import Scenario
from arm_testbed.sim.metrics import METRIC_KEYS


@dataclass
class Result:
    """One episode.

    Attributes:
        metrics: the metric keys of ``run --json`` (x_rms rad, x_final rad, dob_err_rms N·m,
            nn_err_rms N·m, saturation_fraction, u_max N·m, applied_max N·m, theta_norm_max,
            mode_switches), computed from the same columns by the same code.
        summary: everything ``run --json`` prints (run keys, metrics, status, wall time, the
            file paths; ``png`` is None: the API draws no figure).
        columns: per-tick arrays, one row per control tick t_k = k·T_c: ``t`` (T,) s, ``mode``
            (T,) 1-based, ``x`` (T, n) rad and rad/s, ``u`` (T,) commanded N·m, ``sat_u`` (T,)
            applied N·m, ``d0`` (T,), ``f`` (T,), ``omega`` (T, r), ``z`` (T, p), ... (the
            recorder's columns, arm_testbed/telemetry/recorder.py), plus ``signals/<key>`` (T,)
            for a plug-in's ``signals()``; empty with ``keep_columns=False``.
        status: ``"ok"`` or the stop reason (diverged, nonfinite, controller_error,
            mujoco_warning, interrupted); ``stop_detail`` says why.
        mcap, rrd: the files written (None where off or ``out`` is None).
        events: mode switches and the stop, as dicts with ``t`` (s) and ``kind``.
    """

    metrics: dict
    summary: dict
    columns: dict[str, np.ndarray]
    status: str
    stop_time_s: float | None
    stop_detail: str
    mcap: Path | None
    rrd: Path | None
    events: list[dict] = field(default_factory=list)


def load_scenario(name_or_path: str | Path = "example2") -> Scenario:
    """A shipped scenario by name (``example2``: the arm in MuJoCo; ``example1``) or a scenario
    TOML path. Raises :class:`arm_testbed.errors.InputError` naming the file and key on bad input."""
    return _scenario.load(name_or_path)


def load_controller(scenario: Scenario | str | Path, controller=None, *,
                    controller_params: str | Path | None = None):
    """The controller as the episode takes it: ``ControllerParams`` for the built-in law, a
    :class:`~arm_testbed.control.plugin.PluginSpec` for a plug-in (checked: importable, has the
    class, builds with the ``[params]`` arguments, ``period_s`` a multiple of the physics step)."""
    sc = _as_scenario(scenario)
    return runner.resolve_controller(sc, controller, None, _path(controller_params))


def simulate(scenario: Scenario | str | Path = "example2", controller=None, *,
             seed: int | None = None, duration_s: float | None = None,
             controller_params: str | Path | None = None, out: str | Path | None = None,
             name: str | None = None, mcap: bool = True, rrd: bool = True, force: bool = False,
             allow_unverified: bool = False, should_stop=None, keep_columns: bool = True,
             disturbance=None, disturbance_params: str | Path | None = None) -> Result:
    """Run one episode, as ``arm-testbed run`` does (same seed → the same mode path and the same
    numbers). ``seed`` and ``duration_s`` (s) default to the scenario's. With ``out`` a folder,
    ``<name>.mcap`` / ``<name>.rrd`` are written there (``mcap``/``rrd`` switch each off);
    ``should_stop()`` returning True stops at the next block (status "interrupted").
    ``keep_columns=False`` keeps memory bounded for long horizons (``Result.columns`` is then
    empty; the metrics and the files are complete). ``disturbance``: a disturbance plug-in
    (``"file.py:Class"`` / ``"module:Class"`` with ``disturbance_params``, or an object with
    ``reset(seed, x0, mode)`` and ``torque(t, x, mode)``; plant/disturbance_plugin.py)."""
    from arm_testbed.commands.run import episode_summary, run_info
    from arm_testbed.sim.episode import run_episode
    from arm_testbed.synthesis import gainguard
    from arm_testbed.telemetry.outputs import RunOutputs, Telemetry

    sc = _as_scenario(scenario)
    params = load_controller(sc, controller, controller_params=controller_params)
    seed = sc.seed if seed is None else int(seed)
    duration = sc.duration_s if duration_s is None else float(duration_s)
    verdict = gainguard.require_verified(sc, params, allow_unverified)
    info = run_info(sc, params, seed, duration, verdict)
    if disturbance is not None:
        from arm_testbed.plant import disturbance_plugin as dp

        disturbance = (dp.load_disturbance(disturbance, disturbance_params)
                       if isinstance(disturbance, str) else dp.from_instance(disturbance))
        info["disturbance"] = disturbance.record()
    telemetry = outputs = None
    writes = out is not None and (mcap or rrd)
    estimate = _estimate(sc, params, seed, duration, mcap=writes and mcap, rrd=writes and rrd,
                         out_dir=Path(out) if out is not None else None, force=force,
                         keep_columns=keep_columns)  # InputError when it cannot fit
    if writes:
        outputs = RunOutputs(Path(out), runner.run_name(sc, params, seed, name), mcap=mcap,
                             rrd=rrd, force=force)
        outputs.check()
        outputs.claim()  # the name is this call's until it returns (RunOutputs.claim)
    try:
        if outputs is not None:
            telemetry = Telemetry(outputs, sc=sc, params=params, seed=seed, duration_s=duration,
                                  run_info=info)
        result = run_episode(sc, params, seed=seed, duration_s=duration,
                             on_block=telemetry.on_block if telemetry else None,
                             should_stop=should_stop, keep_columns=keep_columns,
                             disturbance=disturbance)
        summary = episode_summary(info, result, sc)
        summary["estimate"] = estimate.as_dict()
        files = telemetry.close(result, summary) if telemetry else {"mcap": None, "rrd": None}
        summary.update(files)
    finally:
        if telemetry is not None:
            telemetry.abort()
        if outputs is not None:
            outputs.release()
    summary["png"] = None
    return Result(
        metrics={k: summary[k] for k in METRIC_KEYS}, summary=summary,
        columns=dict(result.kept) if result.kept is not None else {},
        status=summary["status"], stop_time_s=result.stop_time_s, stop_detail=result.stop_detail,
        mcap=Path(files["mcap"]) if files.get("mcap") else None,
        rrd=Path(files["rrd"]) if files.get("rrd") else None,
        events=list(result.recorder.events))


def sweep(scenario: Scenario | str | Path = "example2", controller=None, *, episodes: int = 100,
          seed: int | None = None, duration_s: float | None = None,
          controller_params: str | Path | None = None, sample_rates: bool = False,
          workers: int | None = None, allow_unverified: bool = False) -> dict:
    """Monte Carlo over ``episodes`` independent mode paths, as ``arm-testbed sweep --json``
    prints it (without the figure): ``ms_bound`` (sup_t E‖x(t)‖², rad²), ``x_final_p95`` (rad),
    ``x_final_quantiles``, ``saturation_fraction_mean``, ``l2_gain_p95`` (an estimate),
    ``failures``, ``failure_list``, ... plus ``t_grid`` (s), ``ms_mean``, ``ms_lo``, ``ms_hi``
    (lists: E‖x‖² and its 95 % band on the decimated grid). Episode seeds:
    ``numpy.random.SeedSequence(seed).spawn(episodes)``. The built-in law runs batched; a plug-in
    runs episode by episode (``workers`` processes; a ready object in this process only)."""
    from arm_testbed.sim import montecarlo
    from arm_testbed.synthesis import gainguard

    sc = _as_scenario(scenario)
    params = load_controller(sc, controller, controller_params=controller_params)
    seed = sc.seed if seed is None else int(seed)
    duration = sc.duration_s if duration_s is None else float(duration_s)
    verdict = gainguard.require_verified(sc, params, allow_unverified)
    ctrl = params if params.kind == "plugin" else (params.path or controller)
    t0 = time.perf_counter()
    res = montecarlo.sweep(str(sc.path), ctrl, {}, episodes=episodes, seed=seed,
                           duration_s=duration, sample_rates=sample_rates, workers=workers)
    out = {"scenario": sc.name, "controller": str(params.path), "seed": seed,
           "episode_seeds_from": "numpy SeedSequence(seed).spawn(episodes)",
           "episodes_requested": episodes, "gain_verdict": verdict["verdict"],
           "duration_s": duration, "sample_rates": sample_rates, **res.summary(),
           # each finished episode's seed, as `arm-testbed run --seed` takes it
           "episode_seeds": montecarlo.episode_seeds(seed, episodes)[: res.episodes],
           "wall_s": time.perf_counter() - t0}
    if params.kind == "plugin":
        out["plugin"] = {"spec": params.spec, "sha256": params.sha256}
    out.update({"t_grid": res.t_grid.tolist(), "ms_mean": res.ms_mean.tolist(),
                "ms_lo": res.ms_lo.tolist(), "ms_hi": res.ms_hi.tolist()})
    return out


def _estimate(sc, params, seed: int, duration: float, *, mcap: bool, rrd: bool, out_dir,
              force: bool, keep_columns: bool):
    """`run`'s size estimate (disk, memory; arm_testbed/sim/budget.py), refused as `run` does."""
    from arm_testbed.model import markov
    from arm_testbed.sim import budget

    sized = params
    if params.kind == "plugin":  # runs under the scenario's controller settings
        from arm_testbed.control.plugin import settings_params

        sized = settings_params(sc, params.period_s)
    system = sc.system
    generator = system.true_rates if system.true_rates is not None else markov.complete(
        system.rates, np.random.default_rng(seed))
    e = budget.estimate(sc, sized, duration, generator, mcap=mcap, rrd=rrd, out_dir=out_dir,
                        keep_columns=keep_columns)
    budget.require_feasible(e, sized.period_s, force=force, source="simulate()",
                            key="duration_s")
    return e


def _as_scenario(sc) -> Scenario:
    return sc if isinstance(sc, Scenario) else _scenario.load(sc)


def _path(p) -> Path | None:
    return None if p is None else Path(p)
