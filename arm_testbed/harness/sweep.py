"""A Monte Carlo sweep of a :class:`~arm_testbed.harness.setup.Setup`: its first episodes
logged as ``run`` logs them (:func:`~arm_testbed.harness.run.run_one`), the rest as work
units (:func:`arm_testbed.sim.montecarlo.run_sweep`), and the summary both the CLI and the
API print (:func:`sweep_summary`)."""

from __future__ import annotations

from pathlib import Path

from arm_testbed.harness.run import RunOptions, run_one
from arm_testbed.harness.run_info import RunInfo
from arm_testbed.harness.setup import Setup
from arm_testbed.sim import montecarlo

#: How the episode seeds are drawn (the summary's ``episode_seeds_from``).
SEEDS_FROM = "numpy SeedSequence(seed).spawn(episodes)"


def sweep(setup: Setup, *, episodes: int, verdict: dict | None = None,
          log: tuple[Path, str, int] | None = None, log_stride: int = 1,
          **kw) -> montecarlo.SweepResult:
    """Run the sweep of ``setup`` (its scenario object as it is, its law, seed and horizon).

    Parameters
    ----------
    setup : Setup
        Scenario, law, seed (the sweep's: episode e's seed is
        ``SeedSequence(seed).spawn(episodes)[e]``), horizon (s), overrides and disturbance
        plug-in (a fresh instance per episode, on the one-at-a-time engine).
    episodes : int
        Mode paths to run.
    verdict : dict, optional
        The gain checker's verdict, recorded in the episode logs.
    log : (folder, prefix, k), optional
        Write the first k episodes' MCAP logs as ``run`` writes them
        (``<folder>/<prefix>_ep<NNNN>.mcap``).
    log_stride : int
        Control ticks per logged tick of those logs (telemetry/log_rate.py; 1: every tick).
    **kw
        :func:`arm_testbed.sim.montecarlo.run_sweep`'s options (sample_rates, workers,
        progress, stop, l2_episodes, engine, cluster, client, connect_timeout_s, jobs,
        unit_episodes).

    Returns
    -------
    SweepResult
    """
    log_episode = None
    if log is not None:
        folder, prefix, _ = log

        def log_episode(e: int, seed: int, exo, stop) -> None:
            from arm_testbed.telemetry.outputs import RunOutputs

            name = montecarlo.episode_log_name(prefix, e)
            one = Setup(setup.scenario, setup.law, seed, setup.duration_s, setup.overrides,
                        setup.disturbance)
            info = RunInfo.of(one, verdict or {"verdict": None}, sweep_log=name)
            run_one(one, RunOutputs(folder, name, mcap=True, rrd=False),
                    RunOptions(should_stop=stop, exogenous=exo, log_stride=log_stride), info)

    return montecarlo.run_sweep(setup.scenario, setup.params, setup.overrides, episodes=episodes,
                                seed=setup.seed, duration_s=setup.duration_s,
                                log_episodes=log[2] if log is not None else 0,
                                log_episode=log_episode, disturbance=setup.disturbance, **kw)


def sweep_summary(setup: Setup, res: montecarlo.SweepResult, *, verdict: dict,
                  episodes_requested: int, sample_rates: bool, extra: dict) -> dict:
    """The sweep's JSON object: the setup's keys, the statistics
    (:meth:`~arm_testbed.sim.montecarlo.SweepResult.summary`), ``extra`` (the front end's
    keys) and, for a plug-in, which code ran (``plugin``: spec, sha256).

    Parameters
    ----------
    setup : Setup
    res : SweepResult
    verdict : dict
        The gain checker's verdict.
    episodes_requested : int
    sample_rates : bool
        Each episode drew its own completion of the unknown rates.
    extra : dict
        Added after the statistics.
    """
    out = {"scenario": setup.scenario.name, "controller": str(setup.params.path),
           "seed": setup.seed, "episode_seeds_from": SEEDS_FROM,
           "episodes_requested": episodes_requested, "gain_verdict": verdict["verdict"],
           "duration_s": setup.duration_s, "sample_rates": sample_rates, **res.summary(),
           **extra}
    identity = setup.law.identity()
    if identity is not None:  # additive: which code ran
        out["plugin"] = identity
    if setup.disturbance is not None:  # additive: the disturbance plug-in's code
        out["disturbance"] = setup.disturbance.record()
    if setup.scenario.randomize is not None:  # additive: the drawn plants' spread
        from arm_testbed.model.randomize import summary

        out["randomize"] = setup.scenario.randomize.as_dict()
        out["randomized_summary"] = summary(randomized_tables(setup, res.episodes))
    return out


def randomized_tables(setup: Setup, episodes: int) -> list[dict]:
    """The design and drawn values (model/randomize.py ``table``) of the sweep's first
    ``episodes`` episodes, redrawn from their seeds (the draws are a function of the seed
    alone, so local and cluster sweeps agree); empty without randomisation."""
    sc = setup.scenario
    if sc.randomize is None:
        return []
    from arm_testbed.model.randomize import true_plant

    return [true_plant(sc.randomize, sc, montecarlo.episode_seed(setup.seed, e))[1]
            for e in range(episodes)]
