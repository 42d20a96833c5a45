"""The plug-in of the ``plugin_tick_overhead_us`` row: a controller whose ``step`` returns a
constant, so that what a plug-in episode costs beyond its ``step`` can be measured. Named
``arm_testbed.experiments.bench.constant_plugin:Constant`` (a module, so the bench needs no
checkout)."""

from __future__ import annotations

#: The spec ``--controller`` is given.
SPEC = "arm_testbed.experiments.bench.constant_plugin:Constant"


class Constant:
    """u = 0 N·m at every tick, whatever the state (the four-argument ``step``)."""

    def __init__(self, period_s: float = 0.001) -> None:
        self.period_s = period_s  # control period (s)

    def reset(self, x0, mode: int) -> None:
        pass

    def step(self, t: float, x, mode: int, ref) -> float:
        return 0.0
