"""`arm-testbed replay LOG.mcap`: read a run's MCAP log, recompute its metrics from the logged
signals, optionally write a Rerun recording from it (``--rrd``) and re-simulate it bit for bit
(``--verify``).

The log is streamed (one chunk at a time, :class:`~arm_testbed.telemetry.mcap_read.LogStream`):
metrics, the recording and the re-simulation's comparison are made block by block, so memory
does not grow with the log's length.

Exit codes: 0 the log is complete (and, with --verify, identical to a re-simulation); 1 the log
is damaged or incomplete (what was readable is still summarised), or --verify found a
difference, or the recomputed metrics differ from those the run printed; 2 the file is missing
or is not MCAP, or --verify could not compare anything ("not verified": a plug-in run without
--controller, another plug-in file, a log without its reproduction record).
"""

from __future__ import annotations

import json
import math
import sys

from arm_testbed.commands.replay_pass import LogPass
from arm_testbed.commands.replay_verify import not_verified, verify
from arm_testbed.errors import InputError
from arm_testbed.harness.run_info import LoggedRun
from arm_testbed.sim.metrics import (
    METRIC_KEYS,
    SETTLED_FROM_S,
    SETTLED_KEYS,
    settled_line,
)
from arm_testbed.telemetry.log_rate import rate_line

#: Keys of `run --json` that come from the run itself rather than from its signals.
RUN_KEYS = ("scenario", "controller", "kind", "seed", "duration_s", "physics_dt", "control_dt",
            "backend", "torque_limit")


def main(args) -> int:
    from arm_testbed import platform_fingerprint as pf
    from arm_testbed.telemetry.mcap_read import LogStream

    if args.rrd is not None and args.rrd.exists() and not args.force:
        raise InputError(str(args.rrd), None, "exists; pass --force to overwrite it")
    log = LogStream(args.log)
    if log.record is None and log.reader == "indexed" and not log.has_tick_topics():
        raise InputError(str(args.log), None, "an MCAP file, but not an arm-testbed log (no "
                         "arm_testbed.run record, no arm topics)")
    record = log.record or {}
    _check_plugin_flags(args, log)
    dist_arg = getattr(args, "disturbance", None)
    rho = LoggedRun.read(record, log.run_info).rho(math.inf)
    ran = log.summary or {}
    # the settled window the run used (logs written before it existed: the default)
    settled_from = float(ran.get("settled_from_s") or SETTLED_FROM_S)
    here = pf.fingerprint()
    platform_differs = pf.differences(log.platform, here) if log.platform else None
    if args.verify and platform_differs:  # said before the (long) re-simulation starts
        print(f"arm-testbed: {args.log}: written on another platform ("
              f"{pf.describe_differences(log.platform, here)}); comparing bit for bit anyway",
              file=sys.stderr)
    from arm_testbed.sim.task_metrics import TASK_KEYS, task_from_record

    passage = LogPass(log, rho, settled_from, args.rrd, task_from_record(record))
    verdict = None
    try:
        if args.verify and log.record is not None:
            verdict = verify(passage, args.controller, args.controller_params, dist_arg,
                             getattr(args, "disturbance_params", None))
        else:
            passage.drain()
            if args.verify:
                verdict = not_verified("the log has no reproduction record (metadata "
                                       "arm_testbed.run): nothing to re-simulate from", None)
        passage.finish()
    finally:
        passage.abort()
    metrics = passage.metrics.result()
    match = None
    compared = [k for k in METRIC_KEYS if k in ran]  # older logs lack the settled metrics
    compared += [k for k in TASK_KEYS if k in ran and k in metrics]  # tracking, limits
    # a decimated log's metrics are of its samples: not comparable with the run's
    if log.summary is not None and log.log_stride == 1 \
            and all(k in ran for k in METRIC_KEYS if k not in SETTLED_KEYS):
        match = all(_same(metrics[k], ran[k]) for k in compared)
    out: dict = {k: log.run_info.get(k, ran.get(k)) for k in RUN_KEYS}
    out.update(metrics)
    out.update({
        "status": ran.get("status", "incomplete"),
        "stop_time_s": ran.get("stop_time_s"),
        "wall_s": ran.get("wall_s"),
        "realtime_factor": ran.get("realtime_factor"),
        "log": str(args.log),
        "complete": log.complete,
        "problems": log.problems,
        "messages": log.messages,
        "ticks": log.ticks,
        # the rate the ticks were read at (Hz; a log without the record: full rate)
        "log_rate_hz": log.log_rate_hz,
        "log_stride": log.log_stride,
        "time_span_s": list(log.time_span_s) if log.time_span_s else None,
        "metrics_match_run": match,
        "rrd": str(args.rrd) if args.rrd is not None else None,
        "verify": verdict,
        # the platform the log was written on (None: a log from before it was recorded) and
        # the fields in which this machine's differs (arm_testbed/platform_fingerprint.py)
        "platform": log.platform or None,
        "platform_differs": platform_differs,
    })
    if args.json:
        print(json.dumps(out))
    else:
        _print(out, log)
    code, problems = _findings(log, match, compared, metrics, ran, verdict)
    if problems:
        print(f"arm-testbed: {args.log}: {'; '.join(problems)}", file=sys.stderr)
    return code


def _check_plugin_flags(args, log) -> None:
    """``--controller`` and ``--disturbance`` only for a log whose run had that plug-in (and
    ``--disturbance-params`` only with ``--disturbance``): InputError otherwise."""
    record = log.record or {}
    dist_arg = getattr(args, "disturbance", None)
    if args.verify and args.controller is not None and log.record is not None \
            and not record.get("controller_plugin"):
        raise InputError("--controller", None, "the log is not a plug-in run; --verify "
                         "re-simulates it from the log alone")
    if getattr(args, "disturbance_params", None) is not None and dist_arg is None:
        raise InputError("--disturbance-params", None, "needs --disturbance")
    if args.verify and dist_arg is not None and log.record is not None \
            and not (log.run_info or {}).get("disturbance"):
        raise InputError("--disturbance", None, "the log's run had no disturbance plug-in; "
                         "--verify re-simulates it from the log alone")


def _findings(log, match, compared, metrics, ran, verdict) -> tuple[int, list[str]]:
    """The exit code and every finding, for one line on stderr (one error, one line)."""
    problems = []
    code = 0
    if not log.complete:
        problems.append(f"damaged or incomplete MCAP log ({'; '.join(log.problems)}); "
                        f"read {log.how_much()}")
        code = 1
    if match is False and log.complete:
        bad = [k for k in compared if not _same(metrics[k], ran.get(k))]
        problems.append("metrics recomputed from the log differ from those the run printed: "
                        + ", ".join(bad))
        code = 1
    if verdict is not None and verdict["outcome"] == "different":
        problems.append(f"verify FAILED: {_describe_diff(verdict['first_difference'])}")
        code = max(code, EXIT_DIFFERENT)
    elif verdict is not None and verdict["outcome"] == "not_verified":
        problems.append(f"NOT VERIFIED: {verdict['reason']}"
                        + (f" (add {verdict['flag']})" if verdict.get("flag") else ""))
        code = max(code, EXIT_NOT_VERIFIED)
    return code, problems


#: Exit codes of --verify: identical 0, a difference 1, not verified (nothing compared) 2.
EXIT_DIFFERENT = 1
EXIT_NOT_VERIFIED = 2


def _same(a, b) -> bool:
    """Exactly equal (floats compared by value, NaN equal to NaN)."""
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return a == b


def _describe_diff(d: dict | None) -> str:
    if not d:
        return "no difference"
    if "problem" in d:
        return d["problem"]
    where = f"topic {d['topic']} field {d['field']}"
    if d.get("t") is not None:
        where += f" at t = {d['t']!r} s (tick {d['tick']})"
    text = f"first difference: {where}: logged {d.get('logged')}, re-simulated {d.get('resimulated')}"
    if d.get("column") is not None:
        text += f"; column {d['column']}, relative difference {_g(d.get('rel_diff'))}"
    if d.get("max_rel_diff") is not None:
        text += (f"; largest relative difference {_g(d['max_rel_diff'])} (column "
                 f"{d.get('max_rel_diff_column')}, tick {d.get('max_rel_diff_tick')})")
    return text


def _g(v) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def _print(s: dict, log) -> None:
    def f(v, spec=".4g"):
        return format(v, spec) if isinstance(v, (int, float)) and v is not None else str(v)

    print(f"arm-testbed replay: {s['log']}")
    print(f"  run: {s['scenario']} ({s['backend']}), controller {s['controller']} [{s['kind']}], "
          f"seed {s['seed']}, {f(s['duration_s'], 'g')} s; status {s['status']}")
    print(f"  read {log.how_much()} ({log.reader} read); "
          + ("complete" if log.complete else "INCOMPLETE: " + "; ".join(log.problems)))
    print(f"  {rate_line(log)}")
    print(f"  x_rms {f(s['x_rms'])}   x_final {f(s['x_final'])}   dob_err_rms {f(s['dob_err_rms'])}   "
          f"nn_err_rms {f(s['nn_err_rms'])}")
    print(f"  {settled_line(s)}")
    print(f"  saturation {f(100 * s['saturation_fraction'], '.1f')} % of ticks, "
          f"u_max {f(s['u_max'], '.3g')}, applied_max {f(s['applied_max'], '.3g')}, "
          f"max |theta| {f(s['theta_norm_max'], '.3g')}; {s['mode_switches']} mode switches")
    if s["metrics_match_run"] is None and log.log_stride > 1:
        print("  metrics are of the logged samples (not compared with the run's)")
    if s["metrics_match_run"] is not None:
        print("  metrics identical to the run's" if s["metrics_match_run"]
              else "  metrics DIFFER from the run's")
    if s["rrd"]:
        print(f"  rrd: {s['rrd']}")
    if s["platform_differs"]:
        print(f"  written on another platform: {', '.join(s['platform_differs'])} differ")
    v = s["verify"]
    if v is not None and v["outcome"] == "not_verified":
        print(f"  verify: NOT VERIFIED: {v['reason']}"
              + (f" (add {v['flag']})" if v.get("flag") else ""))
    elif v is not None:
        print(f"  verify: {'identical' if v['identical'] else 'DIFFERENT'} "
              f"({v['compared_ticks']} ticks compared bit for bit)"
              + ("" if v["identical"] else f": {_describe_diff(v['first_difference'])}"))
