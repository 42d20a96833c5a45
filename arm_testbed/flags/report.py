"""Flags of `arm-testbed report` (the body: arm_testbed.commands.report)."""

from __future__ import annotations

from pathlib import Path

from arm_testbed import paths
from arm_testbed.flags import common


def register(sub) -> None:
    p = common.add_parser(
        sub, "report", help="regenerate docs/reproduction.md: the paper's claims vs this testbed",
        description="Run every design of both examples, the checker, a sweep, the ablation and "
        "the realistic arm against the ideal one under both controllers, and write the "
        "reproduction report with its figures. An existing report is replaced only with "
        "--force. With --readme FILE.md, also rewrite that file's generated regions (the "
        "README's tables and sentences of numbers from runs).",
    )
    p.add_argument("--out", type=Path, default=paths.ROOT / "docs" / "reproduction.md",
                   metavar="FILE.md",
                   help="the report to write; its figures go to figures/ beside it "
                   "(default: docs/reproduction.md)")
    p.add_argument("--force", action="store_true",
                   help="overwrite an existing report (the shipped docs/reproduction.md too)")
    p.add_argument("--readme", type=Path, default=None, metavar="FILE.md",
                   help="also replace the generated regions of FILE.md (between <!-- report:begin "
                   "NAME --> and <!-- report:end NAME -->, e.g. README.md) with this run's "
                   "numbers; the rest of the file is kept (default: none)")
    p.add_argument("--quick", action="store_true", help="short horizons (a smoke test)")
    p.add_argument("--episodes", type=common.positive_int, default=20, metavar="N",
                   help="Monte Carlo episodes (default 20)")
    p.add_argument("--workers", type=common.positive_int, default=None, metavar="N",
                   help="threads running the episodes (default: all cores)")
