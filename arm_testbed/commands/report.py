"""`arm-testbed report`: regenerate docs/reproduction.md (paper claims vs this testbed)."""

from __future__ import annotations

import sys

from arm_testbed import interrupt, paths


def main(args) -> int:

    paths.check_new(args.out, args.force, "pass --force to regenerate it, or --out FILE.md")
    from arm_testbed.experiments.report import generate  # runs everything; imported only when asked

    with interrupt.phase("report"):
        out = generate(args.out, quick=args.quick, episodes=args.episodes, workers=args.workers,
                       log=lambda m: print(m, file=sys.stderr))
    print(f"report: {out}")
    return 0
