"""Rows of memory against the horizon: ``memory_long_run`` (a 24 h `run --no-rrd`) and
``memory_replay`` (`replay` and `replay --verify` of a long log against a short one)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from arm_testbed.experiments.bench.common import SCENARIO, Context, log, measured_child, ratio
from arm_testbed.experiments.bench.row import BenchRow


def _long_run_child(ctx: Context, tag: str, dur: float) -> dict:
    """`run --duration DUR --no-rrd` in a measured child; its MCAP checked and deleted."""
    out = ctx.tmp / f"long_{tag}"
    out.mkdir(parents=True, exist_ok=True)
    argv = ["run", "--scenario", SCENARIO, "--duration", f"{dur:g}", "--no-rrd",
            "--json", "--force", "--out", str(out), "--name", tag]
    log(f"memory_long_run: `run --duration {dur:g} --no-rrd` in a child process")
    child, _, rc = measured_child(out / "child.json", argv)
    if child.get("rc") != 0:
        raise RuntimeError(f"run --duration {dur:g} exited with {child.get('rc', rc)}")
    mcap = (child.get("summary") or {}).get("mcap")
    valid = False
    if mcap:  # O(1) memory: read_log would hold the 24 h log's columns (≈ 40 GB)
        from arm_testbed.telemetry.mcap_read import check_complete

        valid = check_complete(Path(mcap))
        Path(mcap).unlink(missing_ok=True)
    return {"duration_s": dur, "peak_mb": child["tree_peak_kb"] / 1024,
            "wall_s": child["wall_total_s"], "mcap_valid": valid}


def memory_long_run(ctx: Context) -> BenchRow:
    """Peak RSS of `run --duration long_run_s --no-rrd` (MCAP on) in a child process, beside a
    10 s run: memory must not grow with the horizon."""
    z = ctx.sizes
    rows = {tag: _long_run_child(ctx, tag, dur)
            for tag, dur in (("short", 10.0), ("long", z.long_run_s))}
    peak = rows["long"]["peak_mb"]
    return BenchRow(
        "memory_long_run", value=ratio(peak, 500.0), target=1.0,
        met=peak <= 500.0 and rows["long"]["mcap_valid"],
        measured=f"{z.long_run_s:g} s run: {peak:.0f} MB peak RSS"
                 f"{'' if rows['long']['mcap_valid'] else ' (MCAP not valid)'}",
        baseline=f"10 s run: {rows['short']['peak_mb']:.0f} MB",
        target_text="<= 500 MB peak RSS and a valid MCAP (ratio: peak / 500 MB)",
        note="the episode holds one block of rows; metrics and the figure's envelope are "
             "streamed; the MCAP's CRCs and summary are checked (streamed) and it is deleted",
        details={"short": rows["short"], "long": rows["long"], "peak_rss_mb": peak,
                 "growth": ratio(peak, rows["short"]["peak_mb"]), "target_mb": 500.0})


def _replay_children(ctx: Context, tag: str, dur: float) -> dict:
    """Write a DUR s log, then `replay --json` and `replay --json --verify` it in measured
    children: their peak RSS (MB) and wall time (s)."""
    out = ctx.tmp / f"replay_{tag}"
    out.mkdir(parents=True, exist_ok=True)
    log(f"memory_replay: writing a {dur:g} s log")
    subprocess.run([sys.executable, "-m", "arm_testbed.cli", "run", "--scenario", SCENARIO,
                    "--duration", f"{dur:g}", "--no-rrd", "--no-figure", "--force",
                    "--out", str(out), "--name", tag], stdout=subprocess.DEVNULL, check=True)
    mcap = out / f"{tag}.mcap"
    row = {"duration_s": dur, "mcap_mb": mcap.stat().st_size / 2**20}
    for mode, extra in (("replay", []), ("verify", ["--verify"])):
        log(f"memory_replay: `replay --json {' '.join(extra)}` of the {dur:g} s log")
        child, _, _ = measured_child(out / f"{mode}.json", ["replay", str(mcap), "--json", *extra])
        if child.get("rc") != 0:
            raise RuntimeError(f"replay {' '.join(extra)} of the {dur:g} s log exited "
                               f"with {child.get('rc')}")
        summary = child["summary"] or {}
        if mode == "verify" and (summary.get("verify") or {}).get("outcome") != "identical":
            raise RuntimeError(f"replay --verify of the {dur:g} s log: not identical")
        row[f"{mode}_peak_mb"] = child["tree_peak_kb"] / 1024
        row[f"{mode}_wall_s"] = child["wall_total_s"]
    mcap.unlink(missing_ok=True)
    return row


def memory_replay(ctx: Context) -> BenchRow:
    """Peak RSS of `replay LOG --json` and `replay LOG --json --verify` (child processes) of a
    replay_long_s log against a replay_short_s one: reading, metrics and the re-simulation are
    streamed, so memory must not grow with the log's length."""
    z = ctx.sizes
    s = _replay_children(ctx, "short", z.replay_short_s)
    g = _replay_children(ctx, "long", z.replay_long_s)
    growth = {m: ratio(g[f"{m}_peak_mb"], s[f"{m}_peak_mb"]) for m in ("replay", "verify")}
    r = max(growth.values())
    return BenchRow(
        "memory_replay", value=r, target=1.3, met=r <= 1.3,
        measured=f"{g['duration_s']:g} s log: replay {g['replay_peak_mb']:.0f} MB, "
                 f"--verify {g['verify_peak_mb']:.0f} MB",
        baseline=f"{s['duration_s']:g} s log: replay {s['replay_peak_mb']:.0f} MB, "
                 f"--verify {s['verify_peak_mb']:.0f} MB",
        target_text="<= 1.3 (peak RSS long / short, the larger of replay and --verify)",
        note="peak RSS of each replay child process (ru_maxrss or the sampled RSS, the "
             "larger); the log is read one chunk at a time, metrics streamed, the "
             "re-simulation compared block by block",
        details={"short": s, "long": g, "growth": growth})
