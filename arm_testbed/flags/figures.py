"""Flags of `arm-testbed figures` (the body: arm_testbed.commands.figures)."""

from __future__ import annotations

from pathlib import Path

from arm_testbed.flags import common


def register(sub) -> None:
    p = common.add_parser(
        sub, "figures", help="PNG panels reproducing Fig. 8 of the paper from an MCAP log",
        description="Read a run's MCAP log and draw (a) mode r(t), (b) f − θ̂ᵀξ, (c) d0 − d̂0, "
        "(d) x1, x2 and (e) u vs sat(u) with ±ρ; and <name>_phase.png, the x1-x2 phase plane "
        "with the certified ellipsoids of the run's controller file (P1i = X1i^-1, K_i).",
    )
    p.add_argument("log", type=Path, metavar="RUN.mcap", help="the run's MCAP log (or its .part)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="folder for the PNGs (default: next to the log)")
    p.add_argument("--force", action="store_true",
                   help="overwrite existing PNGs of that name (e.g. the one `run` drew)")
    p.add_argument("--decode", action="store_true",
                   help="draw from the log's tick messages even where the log carries the "
                   "figure's series (a finished log of >= 32768 logged ticks: the same PNGs, "
                   "without decoding the log; default: use them)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
