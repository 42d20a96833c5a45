"""Flags of `arm-testbed check-gains` (the body: arm_testbed.commands.check_gains)."""

from __future__ import annotations

from pathlib import Path

from arm_testbed.flags import common
from arm_testbed.flags.synth import HELP_EPSILON, HELP_LAMBDA, HELP_Q, SOLVER_NAMES


def register(sub) -> None:
    p = common.add_parser(
        sub, "check-gains", help="check a controller file's gains (Hurwitz, Theorem 4/2 LMIs)",
        description="Report the eigenvalues of A_i + B_i K_i and W_i + L B_i V_i per mode, "
        "whether the LMIs of Theorem 4 and Theorem 2 can be met with the file's gains fixed, "
        "and the smallest certified gamma. Exit 0: the file's claim is certified; 1: it is "
        "not; 2: bad input.",
    )
    p.add_argument("file", type=Path, metavar="FILE",
                   help=f"controller file (TOML; shipped: {common.shipped_controllers()})")
    p.add_argument("--scenario", default=None, metavar="NAME|PATH",
                   help="system to check against (default: the file's [controller] scenario, "
                   f"else example2; shipped: {common.shipped_scenarios()})")
    p.add_argument("--mu", type=float, nargs="+", default=None, metavar="MU",
                   help="mu_i (default: the scenario's [synthesis] mu, else 1)")
    p.add_argument("--lambda", dest="lam", type=float, default=None, metavar="LAM",
                   help=f"Theorem 2: lambda (default {HELP_LAMBDA:g})")
    p.add_argument("--q", type=float, default=None, metavar="Q",
                   help=f"Theorem 2: decay rate q, 1/s (default {HELP_Q:g})")
    p.add_argument("--epsilon", type=float, default=None, metavar="EPS",
                   help=f"strictness margin (default {HELP_EPSILON:g})")
    p.add_argument("--solver", choices=SOLVER_NAMES, default="clarabel",
                   help="conic solver of the analysis LMIs")
    p.add_argument("--saturation-condition", choices=("polytopic", "sector"),
                   default="polytopic",
                   help="saturation-aware certified set: polytopic (Hu & Lin, free H_i) or the "
                   "generalised sector condition (controllers/README.md; default %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
