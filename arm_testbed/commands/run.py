"""`arm-testbed run`: one closed-loop episode, headless, with a summary and (optionally) JSON."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from arm_testbed import interrupt
from arm_testbed.commands import runner
from arm_testbed.errors import InputError, OutputError
from arm_testbed.harness.run import RunOptions, check_gains, run_one
from arm_testbed.harness.run_info import RunInfo
from arm_testbed.interrupt import stop_on_signals
from arm_testbed.sim import budget
from arm_testbed.sim.metrics import settled_line
from arm_testbed.startup_gc import paused
from arm_testbed.telemetry.outputs import RunOutputs

EXIT_NUMERICAL_FAULT = 3


def main(args) -> int:
    with paused():  # numba's first call (its registries) and the set-up: long-lived objects
        setup, outputs, png, info, estimate, stride = _prepare(args)
    try:
        return _run(args, setup, outputs, png, info, estimate, stride)
    finally:
        outputs.release()


def _prepare(args):
    """Everything before the episode: the set-up, the checks, the gain verdict and the claimed
    name (released by the caller)."""
    setup = runner.setup_from_args(args)  # --disturbance imported there: the user named it
    sc, params, seed, duration = setup.scenario, setup.params, setup.seed, setup.duration_s
    out_dir = runner.out_dir(args.out)
    name = runner.run_name(sc, params, seed, args.name)
    from arm_testbed.telemetry import log_rate

    stride = log_rate.parse_stride(args.log_rate, 1.0 / setup.period_s)
    outputs = RunOutputs(out_dir, name, mcap=not args.no_mcap, rrd=not args.no_rrd,
                         force=args.force)
    outputs.check()  # an existing target: one-line InputError, nothing written
    estimate = budget.for_run(sc, setup.settings(), seed, duration, mcap=not args.no_mcap,
                              rrd=not args.no_rrd, out_dir=out_dir, force=args.force,
                              from_cli=args.duration is not None)  # exit 2 if it cannot fit
    png = None if args.no_figure else out_dir / f"{name}.png"
    if png is not None and png.exists() and not args.force:
        raise InputError(str(png), None, "exists; pass --force to overwrite or --name to rename")
    with interrupt.phase("gain check"):
        verdict = check_gains(setup, args.allow_unverified)
    info = RunInfo.of(setup, verdict)
    if info.gains_unverified:
        print(f"arm-testbed: warning: running with gains the checker rejects "
              f"({params.path}); --allow-unverified given, recorded in the log", file=sys.stderr)
    outputs, png = _claim(args, outputs, sc, params, seed)  # the name is ours until the end
    return setup, outputs, png, info, estimate, stride


def _claim(args, outputs: RunOutputs, sc, params, seed: int) -> tuple[RunOutputs, Path | None]:
    """Claim the run's name in its folder (RunOutputs.claim: exit 2 when another live run
    holds it, or a target appeared meanwhile); a default name that is taken is drawn again."""
    for attempt in range(8):
        png = None if args.no_figure else outputs.dir / f"{outputs.name}.png"
        if not outputs.targets() and png is None:
            return outputs, None  # nothing written: nothing to claim
        try:
            outputs.claim(also=[png] if png is not None else [])
            return outputs, png
        except InputError:
            if args.name is not None or attempt == 7:
                raise
        outputs = RunOutputs(outputs.dir, runner.run_name(sc, params, seed, None),
                             mcap=outputs.mcap is not None, rrd=outputs.rrd is not None,
                             force=outputs.force)
    raise AssertionError("unreachable")


def _run(args, setup, outputs, png, info: RunInfo, estimate, stride: int = 1) -> int:
    if png is not None:  # matplotlib loads on a thread while the episode's kernel (nogil) runs
        from arm_testbed.commands.figures import preload_figures

        preload_figures()
    with stop_on_signals() as stop:
        with interrupt.phase("episode"):
            options = RunOptions(should_stop=stop, settled_from_s=args.settled_from,
                                 spawn=args.spawn, estimate=estimate.as_dict(),
                                 phases=True, log_stride=stride)
            report = run_one(setup, outputs, options, info)
    result, summary = report.result, report.summary
    summary["png"] = None
    summary["figure_s"] = None  # wall time of drawing and writing the PNG after the episode
    if png is not None and result.recorder.rows > 0:
        with interrupt.phase("drawing the figure"):
            from arm_testbed.commands.figures import draw_run  # matplotlib: only when drawing

            t0 = time.perf_counter()
            try:  # from the bounded min/max envelope the episode kept (any horizon)
                summary["png"] = str(draw_run(result.figure_columns(), None, info.as_dict(),
                                              png))
            except OSError as exc:
                raise OutputError(str(png), f"cannot write the figure: {exc}") from None
            summary["figure_s"] = time.perf_counter() - t0
    with interrupt.phase("printing the summary"):
        if args.json:
            print(json.dumps(summary))
        else:
            _print_summary(summary, result)
    if result.stop_reason == "interrupted":
        print(f"arm-testbed: interrupted by signal {stop.signum} at t = {result.stop_time_s:.3f} s;"
              f" files closed: {', '.join(v for k in ('mcap', 'rrd') if (v := summary.get(k)))}",
              file=sys.stderr)
        return stop.exit_code
    return EXIT_NUMERICAL_FAULT if result.stop_reason is not None else 0


def _print_summary(s: dict, result) -> None:
    out = sys.stdout
    print(f"arm-testbed run: {s['scenario']} ({s['backend']}), controller {s['controller']} "
          f"[{s['kind']}], seed {s['seed']}, {s['duration_s']:g} s", file=out)
    if result.stop_reason:
        print(f"  STOPPED at t = {result.stop_time_s:.3f} s: {result.stop_reason} "
              f"({result.stop_detail})", file=out)
    print(f"  x_rms {s['x_rms']:.4g}   x_final {s['x_final']:.4g}   "
          f"dob_err_rms {s['dob_err_rms']:.4g}   nn_err_rms {s['nn_err_rms']:.4g}", file=out)
    print(f"  {settled_line(s)}", file=out)
    if s["duration_s"] <= s["settled_from_s"]:  # why the settled metrics are blank
        print(f"  (— : the {s['duration_s']:g} s horizon ends before the settled window starts at "
              f"t = {s['settled_from_s']:g} s; run longer or lower --settled-from)", file=out)
    print(f"  saturation {100 * s['saturation_fraction']:.1f} % of ticks (rho = "
          f"{s['torque_limit']:g} N·m), u_max {s['u_max']:.3g}, applied_max "
          f"{s['applied_max']:.3g}, max |theta| {s['theta_norm_max']:.3g}", file=out)
    print(f"  {s['mode_switches']} mode switches; wall {s['wall_s']:.2f} s "
          f"({s['realtime_factor']:.0f}x real time)", file=out)
    if s.get("gains_unverified"):
        print("  WARNING: the gain checker rejects these gains (run with --allow-unverified)",
              file=out)
    if s.get("mcap"):
        print(f"  MCAP log:  {s['mcap']}   (arm-testbed replay FILE; Foxglove/Lichtblick with "
              "docs/foxglove_layout.json; for Rerun: arm-testbed replay FILE --rrd OUT.rrd)", file=out)
    if s.get("rrd"):
        print(f"  Rerun:     {s['rrd']}   (arm-testbed view FILE)", file=out)
    if s.get("png"):
        print(f"  figure:    {s['png']}   (Fig. 8 panels; `arm-testbed figures LOG.mcap --force` redraws it)",
              file=out)
