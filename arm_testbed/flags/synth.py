"""Flags of `arm-testbed synth` (the body: arm_testbed.commands.synth)."""

from __future__ import annotations

from pathlib import Path

from arm_testbed.flags import common

#: Defaults shown by --help; the synthesis modules hold the same values (a test checks):
#: lmi.EPSILON, theorem2.LAMBDA, theorem2.Q_DECAY, lmi.SOLVERS.
HELP_EPSILON = 1e-6
HELP_LAMBDA = 1.0
HELP_Q = 0.1
SOLVER_NAMES = ("clarabel", "scs")


def register(sub) -> None:
    p = common.add_parser(
        sub, "synth", help="synthesize K_i, L (Theorem 4 H-infinity or Theorem 2) by LMIs",
        description="Solve the LMIs of Theorem 4 (eqs. 44-46) or Theorem 2 (eqs. 33-35) for a "
        "scenario's Markovian jump system with cvxpy + Clarabel, re-check every block in numpy "
        "and write a controller file usable by `arm-testbed run --controller`. Exit code 1 "
        "when no certified solution exists (nothing is written), 2 for bad input. Without --out "
        "the file goes to logs/, never over a shipped controller; an existing file is "
        "overwritten only with --force.",
    )
    p.add_argument("--scenario", default="example2", metavar="NAME|PATH",
                   help=common.scenario_help())
    p.add_argument("--theorem", type=int, choices=(2, 4), default=None,
                   help="4: H-infinity design (default: the scenario's [synthesis], else 4); "
                   "2: stability design, sigma-modified law")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--gamma", type=float, default=None, metavar="G",
                   help="prescribed attenuation level (feasibility problem; default 1)")
    g.add_argument("--minimize-gamma", action="store_true",
                   help="minimise gamma^2 (use with --max-gain: unbounded gains otherwise)")
    p.add_argument("--max-gain", type=float, default=None, metavar="K",
                   help="bound ||K_i||_2 <= K for every mode (convex bound via R1i, X1i; "
                   "default: none, unbounded)")
    p.add_argument("--max-observer-gain", type=float, default=None, metavar="KL",
                   help="bound ||L||_2 <= KL (default: the --max-gain value)")
    p.add_argument("--mu", type=float, nargs="+", default=None, metavar="MU",
                   help="mu_i of Lemma 3: one value for all modes or one per mode (default: the "
                   "scenario's [synthesis] mu, else 1 as in the paper)")
    p.add_argument("--lambda", dest="lam", type=float, default=None, metavar="LAM",
                   help=f"Theorem 2: lambda, bound on ||xi||^2 (paper: 1; default {HELP_LAMBDA:g})")
    p.add_argument("--q", type=float, default=None, metavar="Q",
                   help=f"Theorem 2: decay rate q, 1/s (not in the paper; default {HELP_Q:g})")
    p.add_argument("--epsilon", type=float, default=None, metavar="EPS",
                   help=f"strictness margin: < 0 imposed as <= -EPS*I (default {HELP_EPSILON:g})")
    p.add_argument("--observer-decay", type=float, default=None, metavar="A",
                   help="Theorem 4: every observer pole (W_i + L B_i V_i) left of -A, 1/s "
                   "(half-plane LMI region: + 2A P2 in Upsilon22; default 0)")
    p.add_argument("--closed-loop-decay", type=float, default=None, metavar="A",
                   help="Theorem 4: mean-square decay rate A of x'P1i x, 1/s (+ 2A X1i in "
                   "Upsilon11; default 0)")
    p.add_argument("--maximize-decay", choices=("observer", "closed-loop", "both"),
                   default=None, help="Theorem 4: largest decay rate within the gain bounds "
                   "(bisection); the other rate stays at its flag's value (default: no bisection)")
    p.add_argument("--observer-input", choices=("command", "applied"), default=None,
                   help="written to the controller file: the observer is fed u (command, the "
                   "paper's) or sat(u) (applied); default command")
    p.add_argument("--adaptive-law", choices=("theorem4", "theorem2"), default=None,
                   help="written to the controller file (default: the theorem's own law)")
    p.add_argument("--leakage", type=float, default=None, metavar="MU",
                   help="sigma-modification mu of the theorem2 law written to the file "
                   "(default: Theorem 2's synthesized mu; none with Theorem 4)")
    p.add_argument("--adaptation-gain", type=float, default=None, metavar="Q",
                   help="adaptation gain Q (scalar) written to the file (default: Theorem 2's "
                   "synthesized Q, else 1)")
    p.add_argument("--solver", choices=SOLVER_NAMES, default=None,
                   help="clarabel (default) or scs, for comparison")
    p.add_argument("--out", type=Path, default=None, metavar="PATH",
                   help="controller file to write (default: logs/<scenario>_thm<T>.toml; the "
                   "shipped files in controllers/ are written only when named here, with --force)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    p.add_argument("--contain-x0", action="store_true",
                   help="Theorem 4: design K_i whose saturation-aware certified set contains "
                   "the scenario's x(0) (controllers/README.md, 'Certified sets'; default: off)")
    p.add_argument("--contain", type=Path, default=None, metavar="FILE",
                   help="like --contain-x0 for the initial states x = [[x1, x2], ...] of a "
                   "TOML file (default: none)")
    p.add_argument("--saturation-condition", choices=("polytopic", "sector"), default=None,
                   help="with --contain-x0/--contain: polytopic (free H_i; default) or sector")
    p.add_argument("--contain-observer-decay", type=float, default=None, metavar="A",
                   help="with --contain-x0/--contain: the observer decay region (1/s) the "
                   "containment stage keeps with the first stage's L (default: the first "
                   "stage's, e.g. the --maximize-decay rate)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
