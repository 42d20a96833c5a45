"""The harness: one way to set up and run an episode, between the core (model, plant, control,
synthesis, sim, telemetry) and the front ends (commands, api, gym_env, experiments).

- :mod:`arm_testbed.harness.setup`: a :class:`~arm_testbed.harness.setup.Setup` resolved once
  from user input (scenario, control law, seed, horizon, overrides);
- :mod:`arm_testbed.harness.run_info`: the typed description of a run that its log and its
  JSON carry (:class:`~arm_testbed.harness.run_info.RunInfo`), and its reader for logs;
- :mod:`arm_testbed.harness.run`: :func:`~arm_testbed.harness.run.run_one`, one episode with
  its telemetry, as ``run``, ``simulate``, a sweep's episode logs and the Gymnasium env's
  recording do it;
- :mod:`arm_testbed.harness.sweep`: :func:`~arm_testbed.harness.sweep.sweep` and its summary.

Nothing in the core imports this package.
"""
