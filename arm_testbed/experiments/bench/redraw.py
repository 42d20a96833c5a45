"""The row ``figures_vs_run_figure``: `figures LOG --json` (a whole process: start-up, the log
checked and its stored figure series read (telemetry/figure_store.py: a log of at least 32768
ticks; a shorter one, `--quick`'s, is decoded), Fig. 8 and the phase plane drawn) against the
time the `run` that wrote LOG spent drawing its PNG after the episode (its JSON's
``figure_s``), measured side by side."""

from __future__ import annotations

from arm_testbed.experiments.bench.common import SCENARIO, Context, fresh_process, log, ratio
from arm_testbed.experiments.bench.row import BenchRow

#: The target: `figures` of a log in at most this many times `run`'s drawing of its figure.
TARGET = 2.0


def _timed(argv: list[str]) -> tuple[float, dict]:
    """:func:`fresh_process`, whose --json object this row needs."""
    wall, js = fresh_process(argv)
    if js is None:
        raise RuntimeError(f"arm-testbed {' '.join(argv[:2])} printed no JSON object")
    return wall, js


def figures_vs_run_figure(ctx: Context) -> BenchRow:
    """Best of ``repeats`` for each, interleaved (warm compile cache): `run --no-rrd` of an
    episode_s log (MCAP and PNG), then `figures` of that log into another folder."""
    z = ctx.sizes
    out = ctx.tmp / "figures_vs_run"
    redrawn = out / "redrawn"
    redrawn.mkdir(parents=True, exist_ok=True)
    run_argv = ["run", "--scenario", SCENARIO, "--duration", f"{z.episode_s:g}", "--no-rrd",
                "--json", "--force", "--out", str(out), "--name", "f"]
    figures_argv = ["figures", str(out / "f.mcap"), "--out", str(redrawn), "--force", "--json"]
    log(f"figures_vs_run_figure: warming up on a {z.episode_s:g} s log")
    _timed(run_argv)
    _timed(figures_argv)
    draws, redraws, runs, sources = [], [], [], set()
    for _ in range(z.repeats):
        wall, js = _timed(run_argv)
        if js.get("figure_s") is None:
            raise RuntimeError("figures_vs_run_figure: the run drew no figure")
        runs.append(wall)
        draws.append(float(js["figure_s"]))
        wall, js = _timed(figures_argv)
        if not js.get("complete"):
            raise RuntimeError("figures_vs_run_figure: `figures` read an incomplete log")
        redraws.append(wall)
        sources.add(str(js.get("series")))
    draw_s, redraw_s = min(draws), min(redraws)
    value = ratio(redraw_s, draw_s)
    return BenchRow(
        "figures_vs_run_figure", value=value, target=TARGET, met=value <= TARGET,
        measured=f"`figures` {redraw_s:.2f} s (process: start-up, the log's "
                 f"{'/'.join(sorted(sources))} series, Fig. 8 + phase plane)",
        baseline=f"`run` drawing its PNG {draw_s:.2f} s (after a {z.episode_s:g} s episode)",
        target_text=f"<= {TARGET:g} (figures process / run's figure_s)",
        details={"episode_s": z.episode_s, "figures_s": redraw_s, "run_figure_s": draw_s,
                 "series": sorted(sources),
                 "samples": {"figures_s": redraws, "run_figure_s": draws, "run_s": runs}})
