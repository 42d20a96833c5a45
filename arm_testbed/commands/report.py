"""`arm-testbed report`: regenerate docs/reproduction.md (paper claims vs this testbed)."""

from __future__ import annotations

import sys
from pathlib import Path

from arm_testbed import interrupt, paths
from arm_testbed.commands import runner


def register(sub) -> None:
    p = sub.add_parser(
        "report", help="regenerate docs/reproduction.md: the paper's claims vs this testbed",
        description="Run every design of both examples, the checker, a sweep and the ablation, "
        "and write the reproduction report with its figures.",
    )
    p.add_argument("--out", type=Path, default=paths.ROOT / "docs" / "reproduction.md")
    p.add_argument("--quick", action="store_true", help="short horizons (a smoke test)")
    p.add_argument("--episodes", type=runner.positive_int, default=20,
                   help="Monte Carlo episodes (default 20)")
    p.add_argument("--workers", type=runner.positive_int, default=None)
    p.set_defaults(func=main)


def main(args) -> int:
    from arm_testbed.experiments.report import generate  # runs everything; imported only when asked

    with interrupt.phase("report"):
        out = generate(args.out, quick=args.quick, episodes=args.episodes, workers=args.workers,
                       log=lambda m: print(m, file=sys.stderr))
    print(f"report: {out}")
    return 0
