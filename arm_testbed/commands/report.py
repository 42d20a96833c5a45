"""`arm-testbed report`: regenerate docs/reproduction.md (paper claims vs this testbed)."""

from __future__ import annotations

import sys

from arm_testbed import interrupt, paths


def main(args) -> int:
    paths.check_new(args.out, args.force, "pass --force to regenerate it, or --out FILE.md")
    if args.readme is not None and not args.readme.is_file():
        from arm_testbed.errors import InputError

        raise InputError(str(args.readme), None, "no such file (--readme takes a Markdown file "
                         "with <!-- report:begin NAME --> regions)")
    from arm_testbed.experiments.report import generate  # runs everything; imported only when asked

    with interrupt.phase("report"):
        out = generate(args.out, quick=args.quick, episodes=args.episodes, workers=args.workers,
                       log=lambda m: print(m, file=sys.stderr), readme=args.readme)
    print(f"report: {out}")
    return 0
