"""The row of the Python plug-in path: ``plugin_tick_overhead_us``, what a plug-in episode costs
a control tick beyond the plug-in's own ``step``, measured with a plug-in whose ``step`` returns
a constant (:mod:`arm_testbed.experiments.bench.constant_plugin`)."""

from __future__ import annotations

import time

import numpy as np

from arm_testbed.experiments.bench.common import SCENARIO, Context, log, run_cli
from arm_testbed.experiments.bench.constant_plugin import SPEC, Constant
from arm_testbed.experiments.bench.row import BenchRow

#: The target: µs a tick beyond the plug-in's ``step``.
TARGET_US = 10.0


def step_alone_us(ticks: int, period_s: float = 0.001) -> float:
    """µs a call of ``Constant().step(t_k, x, mode, ref)`` costs from a Python loop of
    ``ticks`` calls (the loop included)."""
    step = Constant(period_s).step
    x, ref = np.zeros(2), np.zeros(3)
    t0 = time.perf_counter()
    for k in range(ticks):
        step(k * period_s, x, 0, ref)
    return 1e6 * (time.perf_counter() - t0) / ticks


def _us_per_tick(argv: list[str], ticks: int) -> float:
    js, _ = run_cli(argv)
    if js.get("status") not in (None, "ok"):
        raise RuntimeError(f"the episode stopped: {js.get('status')}")
    return 1e6 * js["wall_s"] / ticks


def plugin_tick_overhead_us(ctx: Context) -> BenchRow:
    """The constant plug-in's `run` episode (the run JSON's ``wall_s``, no log files; and with
    MCAP + RRD) per control tick, minus its ``step`` called alone; beside it the built-in law's
    episode of the same horizon, interleaved ``repeats`` times (best of each)."""
    z = ctx.sizes
    horizon = z.plugin_s
    ticks = int(round(horizon / 0.001))
    out = str(ctx.tmp / "plugin")
    base = ["run", "--scenario", SCENARIO, "--duration", f"{horizon:g}", "--out", out, "--json",
            "--force", "--no-figure"]
    plug = [*base, "--controller", SPEC]
    quiet = ["--no-mcap", "--no-rrd"]
    log("plug-in warm-up episode")
    run_cli([*plug[:4], "0.2", *plug[5:], *quiet, "--name", "warm"])
    s: dict[str, list[float]] = {"plugin": [], "builtin": [], "step": [], "plugin_telemetry": [],
                                 "builtin_telemetry": []}
    for k in range(z.repeats):
        log(f"plug-in episodes {k + 1}/{z.repeats}: {horizon:g} s, constant plug-in and "
            "built-in law, without and with MCAP + RRD")
        s["plugin"].append(_us_per_tick([*plug, *quiet, "--name", f"p{k}"], ticks))
        s["builtin"].append(_us_per_tick([*base, *quiet, "--name", f"b{k}"], ticks))
        s["step"].append(step_alone_us(ticks))
        s["plugin_telemetry"].append(_us_per_tick([*plug, "--name", f"pt{k}"], ticks))
        s["builtin_telemetry"].append(_us_per_tick([*base, "--name", f"bt{k}"], ticks))
    best = {n: min(v) for n, v in s.items()}
    over = best["plugin"] - best["step"]
    over_tel = best["plugin_telemetry"] - best["step"]
    beyond = over - best["builtin"]
    return BenchRow(
        "plugin_tick_overhead_us", value=over, target=TARGET_US, met=over <= TARGET_US,
        measured=f"constant plug-in {best['plugin']:.3g} us a tick without log files "
                 f"({over:.3g} us beyond its step; {best['plugin_telemetry']:.3g} us with "
                 "MCAP + RRD)",
        baseline=f"its step alone {best['step']:.3g} us; built-in law {best['builtin']:.3g} us "
                 f"a tick ({best['builtin_telemetry']:.3g} us with MCAP + RRD)",
        target_text=f"<= {TARGET_US:g} us a tick beyond the plug-in's step",
        unit="us",
        note="value: the constant plug-in's `run --no-mcap --no-rrd` episode (its JSON's "
             "wall_s: physics, the compiled stages, the callback into Python and the metrics "
             "between blocks) per control tick, minus the same step called alone from a Python "
             "loop; beyond_builtin_us: that minus the built-in law's whole tick, what the "
             "plug-in path adds to the compiled episode; with_telemetry_us: the same with MCAP "
             "+ RRD",
        details={
            "episode_s": horizon, "ticks": ticks,
            "plugin_us_per_tick": best["plugin"], "step_alone_us": best["step"],
            "builtin_us_per_tick": best["builtin"], "beyond_builtin_us": beyond,
            "with_telemetry_us": over_tel,
            "plugin_telemetry_us_per_tick": best["plugin_telemetry"],
            "builtin_telemetry_us_per_tick": best["builtin_telemetry"],
            "samples": s,
        })
