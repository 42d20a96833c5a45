"""`arm-testbed run`: one closed-loop episode, headless, with a summary and (optionally) JSON."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from arm_testbed import runner
from arm_testbed.episode import run_episode
from arm_testbed.metrics import episode_metrics
from arm_testbed.telemetry.outputs import RunOutputs, Telemetry

EXIT_NUMERICAL_FAULT = 3


def register(sub) -> None:
    p = sub.add_parser(
        "run", help="run one closed-loop episode (default: the paper's Example 2 on the MuJoCo arm)",
        description="Run one episode of a scenario with a controller file; write logs into "
        "--out (MCAP + Rerun) and print a summary.",
    )
    runner.add_scenario_args(p)
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="folder for the run's files (default: logs/)")
    p.add_argument("--name", default=None, help="base name of the run's files")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--no-mcap", action="store_true", help="do not write <name>.mcap")
    p.add_argument("--no-rrd", action="store_true", help="do not write <name>.rrd")
    p.add_argument("--spawn", action="store_true",
                   help="stream live to a spawned Rerun viewer (besides the .rrd unless --no-rrd)")
    p.add_argument("--force", action="store_true", help="overwrite existing log files of that name")
    p.set_defaults(func=main)


def main(args) -> int:
    overrides = runner.overrides_from_args(args)
    sc, params = runner.load_setup(args.scenario, args.controller, overrides)
    seed = sc.seed if args.seed is None else args.seed
    duration = sc.duration_s if args.duration is None else args.duration
    outputs = RunOutputs(runner.out_dir(args.out), runner.run_name(sc, params, seed, args.name),
                         mcap=not args.no_mcap, rrd=not args.no_rrd, force=args.force)
    outputs.check()  # an existing target: one-line InputError, nothing written
    info = {
        "scenario": sc.name,
        "controller": str(params.path),
        "kind": params.kind,
        "seed": seed,
        "duration_s": duration,
        "physics_dt": sc.physics_dt_s,
        "control_dt": params.period_s,
        "backend": sc.backend,
        "torque_limit": sc.system.torque_limit,
    }
    telemetry = Telemetry(outputs, sc=sc, params=params, seed=seed, duration_s=duration,
                          overrides=overrides, run_info=info, spawn=args.spawn)
    try:
        result = run_episode(sc, params, seed=seed, duration_s=duration, on_tick=telemetry.on_tick)
        metrics = episode_metrics(result.columns, sc.system.torque_limit)
        simulated = result.recorder.rows * params.period_s
        summary = {
            **info,
            **metrics,
            "status": result.stop_reason or "ok",
            "stop_time_s": result.stop_time_s,
            "wall_s": result.wall_s,
            "realtime_factor": simulated / result.wall_s if result.wall_s > 0 else None,
        }
        summary.update(telemetry.close(result, summary))
    finally:
        telemetry.abort()  # no-op after close; otherwise keeps readable .part files
    if args.json:
        print(json.dumps(summary))
    else:
        _print_summary(summary, result)
    return EXIT_NUMERICAL_FAULT if result.stop_reason not in (None,) else 0


def _print_summary(s: dict, result) -> None:
    out = sys.stdout
    print(f"arm-testbed run: {s['scenario']} ({s['backend']}), controller {s['controller']} "
          f"[{s['kind']}], seed {s['seed']}, {s['duration_s']:g} s", file=out)
    if result.stop_reason:
        print(f"  STOPPED at t = {result.stop_time_s:.3f} s: {result.stop_reason} "
              f"({result.stop_detail})", file=out)
    print(f"  x_rms {s['x_rms']:.4g}   x_final {s['x_final']:.4g}   "
          f"dob_err_rms {s['dob_err_rms']:.4g}   nn_err_rms {s['nn_err_rms']:.4g}", file=out)
    print(f"  saturation {100 * s['saturation_fraction']:.1f} % of ticks (rho = "
          f"{s['torque_limit']:g} N·m), u_max {s['u_max']:.3g}, applied_max "
          f"{s['applied_max']:.3g}, max |theta| {s['theta_norm_max']:.3g}", file=out)
    print(f"  {s['mode_switches']} mode switches; wall {s['wall_s']:.2f} s "
          f"({s['realtime_factor']:.0f}x real time)", file=out)
    for key in ("mcap", "rrd"):
        if s.get(key):
            print(f"  {key}: {s[key]}", file=out)
