"""Row ``log_bytes_per_sim_s``: the bytes each file of a default `run` takes per simulated
second (the MCAP log and the .rrd), with those of the same run at ``--log-rate 100`` beside."""

from __future__ import annotations

from arm_testbed.experiments.bench.common import SCENARIO, Context, file_size, log, run_cli
from arm_testbed.experiments.bench.row import BenchRow

#: Target: bytes per simulated second of each file of a default run (the issue's 150 KB).
TARGET_BYTES_PER_SIM_S = 150e3
#: Horizon (s) of the measured runs: a ratio; the fixed header (record, MJCF, attachments)
#: is a few kB, so 10 s is enough (the sizes' episode horizon where that is shorter).
HORIZON_S = 10.0
#: The decimated rate measured beside the default (Hz).
DECIMATED_HZ = 100


def _bytes_per_s(ctx: Context, duration: float, name: str, *extra: str) -> dict:
    js, _ = run_cli(["run", "--scenario", SCENARIO, "--duration", f"{duration:g}", "--out",
                     str(ctx.tmp / "log_size"), "--json", "--force", "--no-figure", "--name",
                     name, *extra])
    return {k: (file_size(js.get(k)) or 0) / duration for k in ("mcap", "rrd")}


def log_bytes_per_sim_s(ctx: Context) -> BenchRow:
    """Bytes per simulated second of each file, default rate and ``--log-rate 100``."""
    duration = min(ctx.sizes.episode_s, HORIZON_S)
    log(f"log size: {duration:g} s run at the default rate, MCAP + RRD")
    full = _bytes_per_s(ctx, duration, "size_default")
    log(f"log size: {duration:g} s run at --log-rate {DECIMATED_HZ}")
    dec = _bytes_per_s(ctx, duration, "size_dec", "--log-rate", str(DECIMATED_HZ))
    worst = max(full.values())
    return BenchRow(
        "log_bytes_per_sim_s", value=worst / 1e3, target=TARGET_BYTES_PER_SIM_S / 1e3,
        met=worst <= TARGET_BYTES_PER_SIM_S, unit="kB per simulated second",
        measured=f"MCAP {full['mcap'] / 1e3:.0f} kB/s, RRD {full['rrd'] / 1e3:.0f} kB/s "
                 f"(at {DECIMATED_HZ} Hz: {dec['mcap'] / 1e3:.0f}, {dec['rrd'] / 1e3:.0f})",
        baseline=f"{duration:g} s `run` of {SCENARIO}",
        target_text="each file <= 150 kB per simulated second at the default rate",
        note="ratio: the larger file's kB per simulated second at the default --log-rate "
             f"(full); mcap/rrd: bytes per simulated second of each; *_{DECIMATED_HZ}hz: the "
             f"same run at --log-rate {DECIMATED_HZ}",
        details={"episode_s": duration, "mcap": full["mcap"], "rrd": full["rrd"],
                 f"mcap_{DECIMATED_HZ}hz": dec["mcap"], f"rrd_{DECIMATED_HZ}hz": dec["rrd"]})
