"""Flags of `arm-testbed robustness` (the body: arm_testbed.commands.robustness)."""

from __future__ import annotations

from pathlib import Path

from arm_testbed.flags import common

#: Default horizon (s) of the study (commands.robustness.DEFAULT_DURATION_S; a test checks).
DEFAULT_DURATION_S = 30.0


def register(sub) -> None:
    p = common.add_parser(
        sub, "robustness",
        help="degradation under sensors, delays, motor lag, friction, mode errors",
        description="Run the composite law, DOBC (the same gains, no network) and, on the MuJoCo "
        "arm, the linear-ADRC, sliding-mode, LQR and PID baselines (controllers/adrc.toml, smc.toml, "
        "lqr.toml, pid.toml) under "
        "each physical imperfection alone "
        "(encoder resolution, sensor noise, measurement delay, computation delay, actuator lag, "
        "Coulomb friction, mode-detection delay, mode-observation error) at three levels from "
        "ideal to harsh, on the same seeds per cell; print a table (or --json) and write a PNG "
        "of the degradation curves. Each episode's seed is printed (and in --json, "
        "episode_seeds): `arm-testbed run --seed S` reruns it.",
    )
    p.add_argument("--scenario", default="example2", metavar="NAME|PATH",
                   help=common.scenario_help(" (the ideal level of every imperfection is this "
                                             "scenario as it is)"))
    p.add_argument("--controller", type=Path, default=None, metavar="FILE",
                   help="the composite design, a controller TOML (default: the scenario's); DOBC "
                   "is its dobc kind")
    p.add_argument("--episodes", type=common.positive_int, default=4, metavar="N",
                   help="seeds per cell (default 4)")
    p.add_argument("--duration", type=common.positive_float, default=None, metavar="S",
                   help=f"horizon per episode (default {DEFAULT_DURATION_S:g} s)")
    p.add_argument("--seed", type=common.seed, default=None, metavar="N",
                   help="seed the episode seeds are drawn from (default: the scenario's)")
    common.add_randomize_arg(p)
    common.add_disturbance_args(p)
    p.add_argument("--only", default=None, metavar="NAME[,NAME...]",
                   help="study only these imperfections (their JSON names), and print each "
                   "cell's spread and certified-set containment; also selects the "
                   "uncertainties, which the default study leaves out: load_std (a colored-noise "
                   "load torque, N·m std) and payload_mismatch (± fraction of the payload mass, "
                   "drawn per episode); README 'Randomised plants'")
    p.add_argument("--controllers", default=None, metavar="LABEL[,LABEL...]",
                   help="run only these of the study's controllers (composite, DOBC, ADRC, SMC, "
                   "LQR, PID, MPC, Hinf; default: all the scenario takes)")
    p.add_argument("--levels", default=None, metavar="V[,V...]",
                   help="the harsh levels (increasing) of the one uncertainty --only names "
                   "(default: load_std 0.1,0.2,0.4; payload_mismatch 0.1,0.3,0.5)")
    p.add_argument("--workers", type=common.positive_int, default=None, metavar="N",
                   help="threads running the episodes (default: all cores)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="folder for the PNG (default logs/)")
    p.add_argument("--name", default=None,
                   help="base name of the PNG (default: robustness_SCENARIO_seedN_nEPISODES)")
    p.add_argument("--force", action="store_true",
                   help="overwrite an existing PNG of that name, and run even when the estimate "
                   "says the work will not fit (memory, disk)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
