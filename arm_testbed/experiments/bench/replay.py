"""The row ``replay_vs_run``: `replay LOG --json` against the `run --no-rrd --no-figure` that
wrote LOG (an episode_s log), whole processes measured side by side."""

from __future__ import annotations

from arm_testbed.experiments.bench.common import SCENARIO, Context, fresh_process, log, ratio
from arm_testbed.experiments.bench.row import BenchRow


def _timed(argv: list[str]) -> tuple[float, dict]:
    """:func:`fresh_process`, whose --json object this row needs."""
    wall, js = fresh_process(argv)
    if js is None:
        raise RuntimeError(f"arm-testbed {' '.join(argv[:2])} printed no JSON object")
    return wall, js


def replay_vs_run(ctx: Context) -> BenchRow:
    """Best of ``repeats`` for each, interleaved, with a warm compile cache; the replay reads
    every chunk and recomputes the metrics (target ≤ 1.0)."""
    z = ctx.sizes
    out = ctx.tmp / "replay_vs_run"
    out.mkdir(parents=True, exist_ok=True)
    mcap = out / "r.mcap"
    run_argv = ["run", "--scenario", SCENARIO, "--duration", f"{z.episode_s:g}", "--no-rrd",
                "--no-figure", "--json", "--force", "--out", str(out), "--name", "r"]
    replay_argv = ["replay", str(mcap), "--json"]
    log(f"replay_vs_run: warming up on a {z.episode_s:g} s log")
    _timed(run_argv)
    _timed(replay_argv)
    runs, replays = [], []
    for _ in range(z.repeats):
        log(f"replay_vs_run: `run --duration {z.episode_s:g} --no-rrd`, then `replay` of its log")
        runs.append(_timed(run_argv)[0])
        wall, js = _timed(replay_argv)
        if not js.get("complete") or js.get("metrics_match_run") is False:
            raise RuntimeError("replay_vs_run: the replayed log is incomplete or its metrics "
                               "differ from the run's")
        replays.append(wall)
    size_mb = mcap.stat().st_size / 2**20
    mcap.unlink(missing_ok=True)
    run_s, replay_s = min(runs), min(replays)
    value = ratio(replay_s, run_s)
    return BenchRow(
        "replay_vs_run", value=value, target=1.0, met=value <= 1.0,
        measured=f"replay {replay_s:.2f} s", baseline=f"run {run_s:.2f} s",
        target_text="<= 1.0 (replay wall / wall of the run that wrote the log, processes)",
        note="both are whole processes (start-up included); the replay decodes each chunk's "
             "tick messages in one compiled call (telemetry/mcap_decode.py)",
        details={"episode_s": z.episode_s, "run_s": run_s, "replay_s": replay_s,
                 "mcap_mb": size_mb, "samples": {"run_s": runs, "replay_s": replays}})
