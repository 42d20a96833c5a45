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

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from arm_testbed.harness.setup import (
    Setup,
    law_of,
    resolve_controller,
    run_name,
    scenario_disturbance,
)
from arm_testbed.model import scenario as _scenario
from arm_testbed.model.scenario import Scenario
from arm_testbed.sim.metrics import METRIC_KEYS


@dataclass
class Result:
    """One episode.

    Attributes
    ----------
    metrics : dict
        The metric keys of ``run --json`` (x_rms rad, x_final rad, dob_err_rms N·m,
        nn_err_rms N·m, saturation_fraction, u_max N·m, applied_max N·m, theta_norm_max,
        mode_switches), computed from the same columns by the same code.
    summary : dict
        Everything ``run --json`` prints (run keys, metrics, status, wall time, the file
        paths; ``png`` is None: the API draws no figure).
    columns : dict of str to ndarray
        Per-tick arrays, one row per control tick t_k = k·T_c: ``t`` (T,) s, ``mode`` (T,)
        1-based, ``x`` (T, n) rad and rad/s, ``u`` (T,) commanded N·m, ``sat_u`` (T,) applied
        N·m, ``d0`` (T,), ``f`` (T,), ``omega`` (T, r), ``z`` (T, p), ... (the recorder's
        columns, arm_testbed/telemetry/recorder.py), plus ``signals/<key>`` (T,) for a
        plug-in's ``signals()``; empty with ``keep_columns=False``.
    status : str
        ``"ok"`` or the stop reason (diverged, nonfinite, controller_error, mujoco_warning,
        interrupted).
    stop_time_s : float or None
        When the episode stopped (s); None when it ran to its horizon.
    stop_detail : str
        Why it stopped.
    mcap, rrd : Path or None
        The files written (None where off or ``out`` is None).
    events : list of dict
        Mode switches and the stop, as dicts with ``t`` (s) and ``kind``.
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
    """A shipped scenario by name or a scenario TOML path.

    Parameters
    ----------
    name_or_path : str or Path
        ``example2`` (the arm in MuJoCo), ``example1``, another shipped name, or a path.

    Returns
    -------
    Scenario

    Raises
    ------
    arm_testbed.errors.InputError
        Naming the file and key on bad input.
    """
    return _scenario.load(name_or_path)


def load_controller(scenario: Scenario | str | Path, controller=None, *,
                    controller_params: str | Path | None = None):
    """The controller as the episode takes it.

    Parameters
    ----------
    scenario : Scenario, str or Path
        A loaded scenario, a shipped scenario's name or a scenario TOML path.
    controller : None, str, Path or object
        See the module docstring.
    controller_params : str or Path, optional
        A plug-in's ``[params]`` TOML.

    Returns
    -------
    ControllerParams or PluginSpec
        ``ControllerParams`` for the built-in law, a
        :class:`~arm_testbed.control.plugin.PluginSpec` for a plug-in (checked: importable, has
        the class, builds with the ``[params]`` arguments, ``period_s`` a multiple of the
        physics step).
    """
    sc = _as_scenario(scenario)
    return resolve_controller(sc, controller, None, _path(controller_params))


def _setup(scenario, controller, controller_params, seed, duration_s, randomize=None) -> Setup:
    sc = _as_scenario(scenario)
    if randomize is not None:  # the true plant's distributions (model/randomize.py)
        from arm_testbed.model.randomize import from_dict
        from arm_testbed.model.scenario import with_randomize

        sc = with_randomize(sc, from_dict(randomize))
    return Setup(sc, law_of(load_controller(sc, controller, controller_params=controller_params)),
                 sc.seed if seed is None else int(seed),
                 sc.duration_s if duration_s is None else float(duration_s),
                 disturbance=scenario_disturbance(sc))


def simulate(scenario: Scenario | str | Path = "example2", controller=None, *,
             seed: int | None = None, duration_s: float | None = None,
             controller_params: str | Path | None = None, out: str | Path | None = None,
             name: str | None = None, mcap: bool = True, rrd: bool = True, force: bool = False,
             allow_unverified: bool = False, should_stop=None, keep_columns: bool = True,
             disturbance=None, disturbance_params: str | Path | None = None,
             randomize=None, log_rate: str | float = "full") -> Result:
    """Run one episode, as ``arm-testbed run`` does (same seed → the same mode path and the
    same numbers).

    Parameters
    ----------
    scenario : Scenario, str or Path
        A loaded scenario (in-memory changes included), a shipped name or a TOML path.
    controller : None, str, Path or object
        See the module docstring.
    seed : int, optional
        Default the scenario's.
    duration_s : float, optional
        Horizon (s); default the scenario's.
    controller_params : str or Path, optional
        A plug-in's ``[params]`` TOML.
    out : str or Path, optional
        A folder: ``<name>.mcap`` / ``<name>.rrd`` are written there.
    name : str, optional
        The files' name (default ``<scenario>_<controller>_seed<N>_<UTC time>_<4 hex>``).
    mcap, rrd : bool
        Switch each file off.
    force : bool
        Overwrite existing files; run past the size estimate.
    allow_unverified : bool
        Run gains the checker rejects (recorded in the log).
    should_stop : callable, optional
        Returning True stops at the next block (status "interrupted").
    keep_columns : bool
        False keeps memory bounded for long horizons (``Result.columns`` is then empty; the
        metrics and the files are complete).
    disturbance : str or object, optional
        A disturbance plug-in: ``"file.py:Class"`` / ``"module:Class"`` (imported because it is
        named here; with ``disturbance_params``, its ``[params]`` TOML), or an object with
        ``reset(seed, x0, mode)`` and ``torque(t, x, mode) -> float`` (N·m at the joint, unknown
        to the law; :mod:`arm_testbed.plant.disturbance_plugin`).
    randomize : str, Path or dict, optional
        Distributions of the true plant (``--randomize FILE``'s keys; README "Randomised
        plants"), drawn from ``seed``; the law keeps its design model. The summary's
        ``randomized`` gives the design and drawn values.
    disturbance_params : str or Path, optional
        The disturbance plug-in's ``[params]`` TOML.
    log_rate : "full" or float
        The rate (Hz) the MCAP's tick channels are written at, as ``run --log-rate``: every
        channel sampled (not averaged) at every k-th control tick, k = control rate / log_rate
        a whole number; "full": every tick.

    Returns
    -------
    Result
    """
    from arm_testbed.harness.run import RunOptions, check_gains, run_one, size_estimate
    from arm_testbed.harness.run_info import RunInfo
    from arm_testbed.telemetry.log_rate import parse_stride

    setup = _with_disturbance(_setup(scenario, controller, controller_params, seed, duration_s,
                                     randomize), disturbance, disturbance_params)
    stride = parse_stride(log_rate, 1.0 / setup.period_s, "log_rate")
    info = RunInfo.of(setup, check_gains(setup, allow_unverified))
    outputs = None
    writes = out is not None and (mcap or rrd)
    estimate = size_estimate(setup, mcap=writes and mcap, rrd=writes and rrd,
                             out_dir=Path(out) if out is not None else None, force=force,
                             keep_columns=keep_columns)  # InputError when it cannot fit
    if writes:
        outputs = _claimed_outputs(setup, Path(out), name, mcap, rrd, force)
    options = RunOptions(should_stop=should_stop, keep_columns=keep_columns, open_at_start=False,
                         estimate=estimate.as_dict(), log_stride=stride)
    try:
        return _result(run_one(setup, outputs, options, info))
    finally:
        if outputs is not None:
            outputs.release()


def _claimed_outputs(setup: Setup, out: Path, name: str | None, mcap: bool, rrd: bool,
                     force: bool):
    """The run's files in ``out``, checked and claimed: the name is this call's until it
    returns (:meth:`arm_testbed.telemetry.outputs.RunOutputs.claim`)."""
    from arm_testbed.telemetry.outputs import RunOutputs

    outputs = RunOutputs(out, run_name(setup.scenario, setup.params, setup.seed, name),
                         mcap=mcap, rrd=rrd, force=force)
    outputs.check()
    outputs.claim()
    return outputs


def _with_disturbance(setup: Setup, disturbance, params_file) -> Setup:
    """The setup with the disturbance plug-in ``disturbance`` (a spec string, imported because it
    is named here, or an object) loaded; the setup itself without one."""
    if disturbance is None:
        return setup
    from arm_testbed.plant import disturbance_plugin as dp

    return dataclasses.replace(setup, disturbance=(
        dp.load_disturbance(disturbance, params_file) if isinstance(disturbance, str)
        else dp.from_instance(disturbance)))


def _result(report) -> Result:
    """The :class:`Result` of a harness ``RunReport`` (no figure: ``png`` and ``figure_s``
    None, the keys `run --json` has)."""
    result, summary = report.result, report.summary
    summary["png"] = None
    summary["figure_s"] = None
    return Result(
        metrics={k: summary[k] for k in METRIC_KEYS}, summary=summary,
        columns=dict(result.kept) if result.kept is not None else {},
        status=summary["status"], stop_time_s=result.stop_time_s, stop_detail=result.stop_detail,
        mcap=Path(summary["mcap"]) if summary.get("mcap") else None,
        rrd=Path(summary["rrd"]) if summary.get("rrd") else None,
        events=list(result.recorder.events))


def sweep(scenario: Scenario | str | Path = "example2", controller=None, *, episodes: int = 100,
          seed: int | None = None, duration_s: float | None = None,
          controller_params: str | Path | None = None, sample_rates: bool = False,
          workers: int | None = None, allow_unverified: bool = False, randomize=None,
          disturbance=None, disturbance_params: str | Path | None = None) -> dict:
    """Monte Carlo over ``episodes`` independent mode paths, as ``arm-testbed sweep --json``
    prints it (without the figure): ``ms_bound`` (sup_t E‖x(t)‖², rad²), ``x_final_p95`` (rad),
    ``x_final_quantiles``, ``saturation_fraction_mean``, ``l2_gain_p95`` (an estimate),
    ``failures``, ``failure_list``, ... plus ``t_grid`` (s), ``ms_mean``, ``ms_lo``, ``ms_hi``
    (lists: E‖x‖² and its 95 % band on the decimated grid). Episode seeds:
    ``numpy.random.SeedSequence(seed).spawn(episodes)``. The built-in law runs batched; a plug-in
    runs episode by episode (``workers`` processes; a ready object in this process only).

    Parameters
    ----------
    scenario : Scenario, str or Path
        A loaded scenario, a shipped scenario's name or a scenario TOML path.
    controller : None, str, Path or object
        As :func:`load_controller` takes it (None: the scenario's controller file).
    episodes : int
        Episodes (mode paths) to run.
    seed : int, optional
        The sweep's seed (default: the scenario's).
    duration_s : float, optional
        Each episode's horizon (s; default: the scenario's).
    controller_params : str or Path, optional
        A plug-in's ``[params]`` TOML.
    sample_rates : bool
        Draw a completion of the unknown transition rates per episode.
    workers : int, optional
        Threads (batched) or processes (episode by episode); default: the CPUs.
    allow_unverified : bool
        Run gains the checker rejects.
    randomize : str, Path or dict, optional
        Distributions of the true plant (as :func:`simulate` takes them): a plant per episode,
        drawn from its seed (episode by episode); the summary adds ``randomized_summary``.
    disturbance, disturbance_params : optional
        A disturbance plug-in, as :func:`simulate` takes it: a fresh instance per episode
        (``reset`` with the episode's seed), episode by episode; a ready object runs in this
        process only. The summary adds ``disturbance`` (spec, SHA-256).

    Returns
    -------
    dict
        The sweep's summary as ``arm-testbed sweep --json`` prints it, with the grid lists.

    Raises
    ------
    arm_testbed.errors.InputError
        Bad input (the file, the field, what is wrong), or gains the checker rejects.
    """
    from arm_testbed.harness.run import check_gains
    from arm_testbed.harness.sweep import sweep as run_sweep
    from arm_testbed.harness.sweep import sweep_summary
    from arm_testbed.sim import montecarlo

    setup = _setup(scenario, controller, controller_params, seed, duration_s, randomize)
    setup = _with_disturbance(setup, disturbance, disturbance_params)
    verdict = check_gains(setup, allow_unverified)
    t0 = time.perf_counter()
    res = run_sweep(setup, episodes=episodes, sample_rates=sample_rates, workers=workers)
    out = sweep_summary(setup, res, verdict=verdict, episodes_requested=episodes,
                        sample_rates=sample_rates, extra={
                            # each finished episode's seed, as `arm-testbed run --seed` takes it
                            "episode_seeds": montecarlo.episode_seeds(setup.seed,
                                                                      episodes)[: res.episodes],
                            "wall_s": time.perf_counter() - t0})
    out.update({"t_grid": res.t_grid.tolist(), "ms_mean": res.ms_mean.tolist(),
                "ms_lo": res.ms_lo.tolist(), "ms_hi": res.ms_hi.tolist()})
    return out


def _as_scenario(sc) -> Scenario:
    return sc if isinstance(sc, Scenario) else _scenario.load(sc)


def _path(p) -> Path | None:
    return None if p is None else Path(p)
