"""Run the PD plug-in (examples/pd_controller.py) and the composite law on the same seeds and
print the comparison (mean ± sd over seeds).

    uv run python examples/compare.py [--seeds 4] [--duration 70]
"""

import argparse
from pathlib import Path

import numpy as np

import arm_testbed as at
from arm_testbed.sim.montecarlo import episode_seeds

HERE = Path(__file__).resolve().parent
CONTROLLERS = {
    "composite law (controllers/example2_thm4.toml)": (None, None),
    "PD plug-in (examples/pd_controller.py:PD)": (f"{HERE / 'pd_controller.py'}:PD",
                                                   HERE / "pd.toml"),
}
KEYS = ("x_rms", "x_final", "saturation_fraction")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--duration", type=float, default=70.0, help="horizon (s)")
    p.add_argument("--seed", type=int, default=1, help="episode seeds are spawned from it")
    args = p.parse_args()
    sc = at.load_scenario("example2")
    seeds = episode_seeds(args.seed, args.seeds)  # the same seeds for every controller
    print(f"{sc.name}, {args.duration:g} s, seeds {seeds}\n")
    print("| controller | " + " | ".join(KEYS) + " | failures |")
    print("|---|" + "---|" * (len(KEYS) + 1))
    for label, (controller, params) in CONTROLLERS.items():
        runs = [at.simulate(sc, controller, controller_params=params, seed=s,
                            duration_s=args.duration) for s in seeds]
        cells = []
        for k in KEYS:
            v = np.array([r.metrics[k] for r in runs])
            cells.append(f"{v.mean():.4g} ± {v.std(ddof=1) if len(v) > 1 else 0.0:.2g}")
        fails = sum(r.status != "ok" for r in runs)
        print(f"| {label} | " + " | ".join(cells) + f" | {fails}/{len(runs)} |")


if __name__ == "__main__":
    main()
