"""`arm-testbed replay LOG.mcap`: read a run's MCAP log, recompute its metrics from the logged
signals, optionally write a Rerun recording from it (``--rrd``) and re-simulate it bit for bit
(``--verify``).

Exit codes: 0 the log is complete (and, with --verify, identical to a re-simulation); 1 the log
is damaged or incomplete (what was readable is still summarised), or --verify found a
difference, or the recomputed metrics differ from those the run printed; 2 the file is missing
or is not MCAP.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import sys
import tempfile
import tomllib
from pathlib import Path

import numpy as np

from arm_testbed.errors import InputError
from arm_testbed.sim.metrics import METRIC_KEYS, SETTLED_FROM_S, SETTLED_KEYS, episode_metrics

#: Keys of `run --json` that come from the run itself rather than from its signals.
RUN_KEYS = ("scenario", "controller", "kind", "seed", "duration_s", "physics_dt", "control_dt",
            "backend", "torque_limit")


def main(args) -> int:
    from arm_testbed.telemetry.mcap_read import read_log

    if args.rrd is not None and args.rrd.exists() and not args.force:
        raise InputError(str(args.rrd), None, "exists; pass --force to overwrite it")
    data = read_log(args.log)
    if data.record is None and data.reader == "indexed" and not data.ticks:
        raise InputError(str(args.log), None, "an MCAP file, but not an arm-testbed log (no "
                         "arm_testbed.run record, no arm topics)")
    record = data.record or {}
    rho = float(record.get("torque_limit", data.run_info.get("torque_limit", math.inf)))
    ran = data.summary or {}
    # the settled window the run used (logs written before it existed: the default)
    settled_from = float(ran.get("settled_from_s") or SETTLED_FROM_S)
    metrics = episode_metrics(data.columns, rho, settled_from)
    match = None
    compared = [k for k in METRIC_KEYS if k in ran]  # older logs lack the settled metrics
    if data.summary is not None and all(k in ran for k in METRIC_KEYS if k not in SETTLED_KEYS):
        match = all(_same(metrics[k], ran[k]) for k in compared)
    out: dict = {k: data.run_info.get(k, ran.get(k)) for k in RUN_KEYS}
    out.update(metrics)
    out.update({
        "status": ran.get("status", "incomplete"),
        "stop_time_s": ran.get("stop_time_s"),
        "wall_s": ran.get("wall_s"),
        "realtime_factor": ran.get("realtime_factor"),
        "log": str(args.log),
        "complete": data.complete,
        "problems": data.problems,
        "messages": data.messages,
        "ticks": data.ticks,
        "time_span_s": list(data.time_span_s) if data.time_span_s else None,
        "metrics_match_run": match,
        "rrd": None,
        "verify": None,
    })
    if args.rrd is not None:
        out["rrd"] = str(_write_rrd(args.rrd, data, rho))
    diff = None
    if args.verify:
        if data.record is None:
            out["verify"] = {"identical": False, "compared_ticks": 0,
                             "first_difference": {"problem": "the log has no reproduction record"}}
        else:
            diff, compared = verify(data, args.controller, args.controller_params)
            out["verify"] = {"identical": diff is None, "compared_ticks": compared,
                             "first_difference": diff}
    if args.json:
        print(json.dumps(out))
    else:
        _print(out, data)
    code = 0
    err = sys.stderr
    if not data.complete:
        print(f"arm-testbed: {args.log}: damaged or incomplete MCAP log ({'; '.join(data.problems)}); "
              f"read {data.how_much()}", file=err)
        code = 1
    if match is False and data.complete:
        bad = [k for k in compared if not _same(metrics[k], ran.get(k))]
        print(f"arm-testbed: {args.log}: metrics recomputed from the log differ from those the run "
              f"printed: {', '.join(bad)}", file=err)
        code = 1
    if args.verify and out["verify"] and not out["verify"]["identical"]:
        print(f"arm-testbed: {args.log}: verify FAILED: {_describe_diff(out['verify']['first_difference'])}",
              file=err)
        code = 1
    return code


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
    return f"first difference: {where}: logged {d.get('logged')}, re-simulated {d.get('resimulated')}"


def _print(s: dict, data) -> None:
    def f(v, spec=".4g"):
        return format(v, spec) if isinstance(v, (int, float)) and v is not None else str(v)

    print(f"arm-testbed replay: {s['log']}")
    print(f"  run: {s['scenario']} ({s['backend']}), controller {s['controller']} [{s['kind']}], "
          f"seed {s['seed']}, {f(s['duration_s'], 'g')} s; status {s['status']}")
    print(f"  read {data.how_much()} ({data.reader} read); "
          + ("complete" if data.complete else "INCOMPLETE: " + "; ".join(data.problems)))
    print(f"  x_rms {f(s['x_rms'])}   x_final {f(s['x_final'])}   dob_err_rms {f(s['dob_err_rms'])}   "
          f"nn_err_rms {f(s['nn_err_rms'])}")
    print(f"  saturation {f(100 * s['saturation_fraction'], '.1f')} % of ticks, "
          f"u_max {f(s['u_max'], '.3g')}, applied_max {f(s['applied_max'], '.3g')}, "
          f"max |theta| {f(s['theta_norm_max'], '.3g')}; {s['mode_switches']} mode switches")
    if s["metrics_match_run"] is not None:
        print("  metrics identical to the run's" if s["metrics_match_run"]
              else "  metrics DIFFER from the run's")
    if s["rrd"]:
        print(f"  rrd: {s['rrd']}")
    v = s["verify"]
    if v is not None:
        print(f"  verify: {'identical' if v['identical'] else 'DIFFERENT'} "
              f"({v['compared_ticks']} ticks compared bit for bit)")


# -- --rrd ---------------------------------------------------------------------------------------
def _write_rrd(path: Path, data, rho: float) -> Path:
    from arm_testbed.telemetry.outputs import part_path
    from arm_testbed.telemetry.rerun_log import write_rrd

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = part_path(path)
    name = Path(data.path).name.removesuffix(".part").removesuffix(".mcap")
    write_rrd(tmp, data.columns, data.events, geometry=data.geometry or {}, rho=rho,
              recording_name=name)
    tmp.replace(path)
    return path


# -- --verify ------------------------------------------------------------------------------------
def resimulate(record: dict, plugin_arg: str | None = None, plugin_params: Path | None = None):
    """Run the recorded episode again from the record alone (scenario, mode table, MJCF and
    controller texts, overrides, seed, horizon); a plug-in run with the plug-in the user names
    (``plugin_arg``), with the logged constructor arguments unless ``plugin_params`` is given."""
    from arm_testbed.control.params import load_controller
    from arm_testbed.model import scenario
    from arm_testbed.sim.episode import run_episode

    with tempfile.TemporaryDirectory(prefix="arm_testbed_verify_") as tmp:
        d = Path(tmp)
        text = record["scenario_toml"]
        try:
            table = tomllib.loads(text).get("scenario", {})
        except tomllib.TOMLDecodeError as exc:
            raise InputError("record.scenario_toml", None, f"not valid TOML ({exc})") from None
        for key, content in (("model", record.get("mjcf", "")),
                             ("mode_table", record.get("mode_table_toml", ""))):
            rel = table.get(key)
            if not rel or not content:
                continue
            p = Path(rel)
            if p.is_absolute() or ".." in p.parts:  # put it inside the folder, point the file at it
                target = d / "inputs" / p.name
                text = _replace_toml_string(text, key, rel, f"inputs/{p.name}")
            else:
                target = d / p
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_text(content, encoding="utf-8")
        scen = d / "scenario.toml"
        scen.write_text(text, encoding="utf-8")
        sc = scenario.load(scen)
        if record.get("controller_plugin"):
            spec = plugin_for_verify(record["controller_plugin"], plugin_arg, plugin_params,
                                     sc.physics_dt_s)
            return run_episode(sc, spec, seed=int(record["seed"]),
                               duration_s=float(record["duration_s"]), keep_columns=True)
        ctrl = d / "controller.toml"
        ctrl.write_text(record["controller_toml"], encoding="utf-8")
        params = load_controller(ctrl, sc.system, sc.physics_dt_s)
        overrides = record.get("controller_overrides") or {}
        if overrides:
            params = dataclasses.replace(params, **overrides)
        return run_episode(sc, params, seed=int(record["seed"]), duration_s=float(record["duration_s"]),
                           keep_columns=True)


def plugin_for_verify(logged: dict, plugin_arg: str | None, plugin_params: Path | None,
                      physics_dt_s: float):
    """The plug-in the user named, checked against the log (same file: SHA-256)."""
    from arm_testbed.control import plugin

    if plugin_arg is None:
        raise PluginNotGiven(f"a plug-in run ({logged.get('spec')}): re-simulating it imports its "
                             "code, which replay does only when asked: give --controller "
                             f"{logged.get('spec')} again")
    spec_text = str(plugin_arg)
    if not plugin.is_plugin_spec(spec_text) and Path(spec_text).is_file() \
            and plugin.is_plugin_toml(Path(spec_text)):
        spec_text = plugin.load_plugin_toml(Path(spec_text), physics_dt_s=physics_dt_s).spec
    kwargs = None if plugin_params is not None else dict(logged.get("kwargs") or {})
    spec = plugin.load_plugin(spec_text, plugin_params, physics_dt_s=physics_dt_s, kwargs=kwargs)
    if logged.get("sha256") and spec.sha256 != logged["sha256"]:
        raise PluginNotGiven(f"{spec.source_path}: SHA-256 {spec.sha256[:16]}… differs from the "
                             f"logged {str(logged['sha256'])[:16]}… (not the file that ran)")
    return spec


class PluginNotGiven(Exception):
    """--verify of a plug-in run cannot re-simulate (plug-in not named, or another file)."""


def _replace_toml_string(text: str, key: str, old: str, new: str) -> str:
    pattern = re.compile(rf"^(\s*{re.escape(key)}\s*=\s*)([\"']){re.escape(old)}\2", re.MULTILINE)
    return pattern.sub(lambda m: f'{m.group(1)}"{new}"', text, count=1)


def _bits_differ(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-row: True where any value differs bit for bit (NaN payloads, signed zeros included)."""
    if a.dtype == np.float64 and b.dtype == np.float64:
        ne = a.view(np.uint64) != b.view(np.uint64)
    else:
        ne = a != b
    return ne.any(axis=tuple(range(1, ne.ndim))) if ne.ndim > 1 else ne


def verify(data, plugin_arg: str | None = None, plugin_params: Path | None = None
           ) -> tuple[dict | None, int]:
    """Compare every logged value with a re-simulation: None when identical, else the first
    difference (earliest tick; topic, field, time, both values)."""
    from arm_testbed.telemetry import plugin_signals
    from arm_testbed.telemetry.mcap_log import COLUMN_FIELDS, MODE_TOPIC

    record = data.record
    if plugin_arg is not None and not record.get("controller_plugin"):
        raise InputError("--controller", None, "the log is not a plug-in run; --verify "
                         "re-simulates it from the log alone")
    try:
        result = resimulate(record, plugin_arg, plugin_params)
    except PluginNotGiven as exc:
        return {"problem": str(exc)}, 0
    COLUMN_FIELDS = {**COLUMN_FIELDS, **{  # noqa: N806 - plus a plug-in's signals (issue 14)
        c: (plugin_signals.SIGNALS_TOPIC, plugin_signals.field_name(c))
        for c in plugin_signals.signal_columns(result.columns)}}
    sim = result.columns
    logged = data.columns
    n_log = data.ticks
    n_sim = result.recorder.rows
    n = min(n_log, n_sim)
    gen = np.asarray(record.get("transition_rates", []), dtype=np.float64)
    if gen.shape != result.exogenous.generator.shape or _bits_differ(
            gen.reshape(1, -1), result.exogenous.generator.reshape(1, -1)).any():
        return {"topic": "metadata " + "arm_testbed.run", "field": "transition_rates", "t": None,
                "tick": None, "logged": gen.tolist(),
                "resimulated": result.exogenous.generator.tolist()}, 0
    best = None
    for col, (topic, fld) in COLUMN_FIELDS.items():
        if col not in logged or col not in sim:
            continue
        a, b = logged[col][:n], sim[col][:n]
        if a.shape != b.shape:
            return {"topic": topic, "field": fld, "t": None, "tick": None,
                    "logged": f"shape {a.shape}", "resimulated": f"shape {b.shape}"}, n
        rows = np.flatnonzero(_bits_differ(a, b))
        if rows.size and (best is None or rows[0] < best[0]):
            best = (int(rows[0]), topic, fld, col)
    if best is not None:
        k, topic, fld, col = best
        return {"topic": topic, "field": fld, "tick": k, "t": float(sim["t"][k]),
                "logged": _jsonable(logged[col][k]), "resimulated": _jsonable(sim[col][k])}, n
    # mode switches inside the logged span
    t_end = n * result.control_dt_s
    sim_sw = [e for e in result.recorder.events if e["kind"] == "mode_switch" and e["t"] <= t_end + 1e-9]
    log_sw = [e for e in data.events if e["kind"] == "mode_switch"]
    for le, se in zip(log_sw, sim_sw, strict=False):
        for key, fld in (("t", "t"), ("from", "from_mode"), ("to", "to_mode")):
            lv, sv = le[key], se[key]
            differ = (np.float64(lv).view(np.uint64) != np.float64(sv).view(np.uint64)) if key == "t" \
                else lv != sv
            if differ:
                return {"topic": MODE_TOPIC, "field": fld, "t": float(se["t"]), "tick": None,
                        "logged": lv, "resimulated": sv}, n
    if len(log_sw) > len(sim_sw) or (data.complete and len(log_sw) != len(sim_sw)):
        return {"topic": MODE_TOPIC, "field": "number of switches", "t": None, "tick": None,
                "logged": len(log_sw), "resimulated": len(sim_sw)}, n
    if data.complete:
        stop = data.stop or {}
        sim_stop = {"reason": result.stop_reason, "t": result.stop_time_s} if result.stop_reason else {}
        if (stop.get("reason"), stop.get("t")) != (sim_stop.get("reason"), sim_stop.get("t")):
            return {"topic": "metadata arm_testbed.summary", "field": "stop", "t": sim_stop.get("t"),
                    "tick": None, "logged": stop or None, "resimulated": sim_stop or None}, n
    if data.complete and n_log != n_sim:
        return {"topic": "(all)", "field": "tick count", "t": None, "tick": None,
                "logged": n_log, "resimulated": n_sim}, n
    return None, n


def _jsonable(v):
    a = np.asarray(v)
    if a.ndim == 0:
        x = a.item()
        return x if not (isinstance(x, float) and not math.isfinite(x)) else repr(x)
    return [(_jsonable(x)) for x in a]
