"""Flags of `arm-testbed ablate` (the body: arm_testbed.commands.ablate)."""

from __future__ import annotations

from pathlib import Path

from arm_testbed.flags import common

#: The row sets of the ablation (experiments.ablation.ROW_SETS; a test checks they agree).
ROW_SETS = ("components", "adaptive-law", "network", "network-layout")


def register(sub) -> None:
    p = common.add_parser(
        sub, "ablate", help="ablation table: composite vs DOBC vs NN vs state feedback vs paper "
        "gains vs ADRC and sliding mode (and a plug-in)",
        description="Run every ablation row on the same seeds and print a markdown table. Each "
        "episode's seed is printed (and in --json, episode_seeds): `arm-testbed run --seed S` "
        "reruns it.",
    )
    p.add_argument("--scenario", default="example2", metavar="NAME|PATH",
                   help=common.scenario_help())
    p.add_argument("--controller", type=common.controller_arg, default=None,
                   metavar="FILE|SPEC",
                   help="the composite design to ablate (default: the scenario's), or a plug-in "
                   "(file.py:ClassName, package.module:ClassName, plug-in TOML): then a row of "
                   "its own beside the scenario's composite law, its parts and the baselines")
    p.add_argument("--controller-params", type=Path, default=None, metavar="FILE",
                   help="TOML whose [params] table gives the plug-in's constructor arguments "
                   "(default: none)")
    p.add_argument("--episodes", type=common.positive_int, default=4, metavar="N",
                   help="seeds per row (default 4)")
    p.add_argument("--duration", type=common.positive_float, default=None, metavar="S",
                   help="horizon per episode, s (default: the scenario's)")
    p.add_argument("--seed", type=common.seed, default=None, metavar="N",
                   help="seed the episode seeds are drawn from (default: the scenario's)")
    common.add_randomize_arg(p)
    common.add_disturbance_args(p)
    p.add_argument("--workers", type=common.positive_int, default=None, metavar="N",
                   help="threads running the episodes (default: all cores)")
    p.add_argument("--settled-from", type=common.positive_float, default=common.SETTLED_FROM_S,
                   metavar="S", help="start of the settled window, s (default %(default)g)")
    p.add_argument("--rows", choices=ROW_SETS, default="components",
                   help="components: the design vs its parts and the printed gains (default); "
                   "adaptive-law: the designed gains with the law without leakage and the "
                   "sigma-law over mu and Q (the measurement in controllers/README.md); network: the "
                   "designed composite vs DOBC alone vs no leakage; network-layout: the scenario's "
                   "network vs DOBC, the Example-2 network, a cogging-shaped layout and the "
                   "sigma-leakage (scenario example2_cogging, controllers/README.md)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--force", action="store_true",
                   help="run even when the estimate says the work will not fit (memory, disk; "
                   "default: refuse)")
