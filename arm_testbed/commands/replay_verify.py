"""`arm-testbed replay LOG.mcap --verify`: re-simulate a logged run from its reproduction record
and compare it with the log block by block, bit for bit (identical, different with the first
differing tick, column and size, or not verified with the reason and the flag to add)."""

from __future__ import annotations

import dataclasses
import math
import re
import tempfile
import tomllib
from pathlib import Path

import numpy as np

from arm_testbed.commands.replay_pass import LogPass
from arm_testbed.errors import InputError
from arm_testbed.sim.blocks import INTERRUPTED


def not_verified(reason: str, flag: str | None) -> dict:
    """--verify's verdict when nothing could be compared (exit 2): the reason and the flag
    that would let it compare. ``first_difference.problem`` repeats the reason (older key)."""
    return {"identical": False, "compared_ticks": 0, "first_difference": {"problem": reason},
            "outcome": "not_verified", "reason": reason, "flag": flag}


def resimulate(record: dict, plugin_arg: str | None = None, plugin_params: Path | None = None,
               on_block=None, keep_columns: bool = False, disturbance=None, should_stop=None):
    """Run the recorded episode again from the record alone (scenario, mode table, MJCF and
    controller texts, overrides, seed, horizon); a plug-in run with the plug-in the user names
    (``plugin_arg``), with the logged constructor arguments unless ``plugin_params`` is given.
    ``on_block(result, cols)`` gets each block of rows (``run_episode``'s); whole columns are
    kept only with ``keep_columns``. ``disturbance``: the run's disturbance plug-in (a
    DisturbanceSpec the user named again: :func:`disturbance_for_verify`). ``should_stop``:
    run_episode's (the re-simulation ends at its next block when it returns True)."""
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
        if record.get("randomize"):  # the same true plant: the logged distributions, the seed
            from arm_testbed.model.randomize import from_dict

            sc = scenario.with_randomize(sc, from_dict(record["randomize"], "record.randomize"))
        if record.get("controller_plugin"):
            spec = plugin_for_verify(record["controller_plugin"], plugin_arg, plugin_params,
                                     sc.physics_dt_s)
            return run_episode(sc, spec, seed=int(record["seed"]),
                               duration_s=float(record["duration_s"]), on_block=on_block,
                               keep_columns=keep_columns, disturbance=disturbance,
                               should_stop=should_stop)
        ctrl = d / "controller.toml"
        ctrl.write_text(record["controller_toml"], encoding="utf-8")
        params = load_controller(ctrl, sc.system, sc.physics_dt_s)
        overrides = record.get("controller_overrides") or {}
        if overrides:
            params = dataclasses.replace(params, **overrides)
        return run_episode(sc, params, seed=int(record["seed"]), duration_s=float(record["duration_s"]),
                           on_block=on_block, keep_columns=keep_columns, disturbance=disturbance,
                           should_stop=should_stop)


def plugin_for_verify(logged: dict, plugin_arg: str | None, plugin_params: Path | None,
                      physics_dt_s: float):
    """The plug-in the user named, checked against the log (same file: SHA-256)."""
    from arm_testbed.control import plugin

    if plugin_arg is None:
        raise PluginNotGiven(f"a plug-in run ({logged.get('spec')}): re-simulating it imports its "
                             "code, which replay does only when asked: give --controller "
                             f"{logged.get('spec')} again", f"--controller {logged.get('spec')}")
    spec_text = str(plugin_arg)
    if not plugin.is_plugin_spec(spec_text) and Path(spec_text).is_file() \
            and plugin.is_plugin_toml(Path(spec_text)):
        spec_text = plugin.plugin_toml_class(Path(spec_text))  # read, not imported
    kwargs = None if plugin_params is not None else dict(logged.get("kwargs") or {})
    try:  # the file's bytes are hashed and checked before any of its code runs
        return plugin.load_plugin(spec_text, plugin_params, physics_dt_s=physics_dt_s,
                                  kwargs=kwargs, expect_sha=logged.get("sha256") or None)
    except plugin.PluginChanged as exc:
        raise PluginNotGiven(f"{exc.source}: SHA-256 {exc.found_sha[:16]}… differs from the "
                             f"logged {exc.expected_sha[:16]}… (not the file that ran; not "
                             "imported)", f"--controller with the file that ran (SHA-256 "
                             f"{exc.expected_sha[:16]}…)") from None


def disturbance_for_verify(logged: dict, dist_arg: str | None, dist_params: Path | None):
    """The disturbance plug-in the user named, checked against the log (same file: SHA-256,
    checked before any of its code runs); the logged constructor arguments unless
    ``dist_params`` is given."""
    from arm_testbed.control import plugin
    from arm_testbed.plant.disturbance_plugin import load_disturbance

    spec = logged.get("spec")
    if dist_arg is None:
        raise PluginNotGiven(f"a run with the disturbance plug-in {spec}: re-simulating it "
                             "imports its code, which replay does only when asked: give "
                             f"--disturbance {spec} again", f"--disturbance {spec}")
    kwargs = None if dist_params is not None else dict(logged.get("kwargs") or {})
    try:
        return load_disturbance(str(dist_arg), dist_params, kwargs=kwargs,
                                expect_sha=logged.get("sha256") or None)
    except plugin.PluginChanged as exc:
        raise PluginNotGiven(f"{exc.source}: SHA-256 {exc.found_sha[:16]}… differs from the "
                             f"logged {exc.expected_sha[:16]}… (not the disturbance file that "
                             "ran; not imported)", f"--disturbance with the file that ran "
                             f"(SHA-256 {exc.expected_sha[:16]}…)") from None


class PluginNotGiven(Exception):
    """--verify of a plug-in run cannot re-simulate (plug-in not named, or another file);
    ``flag`` is what to add to the command line."""

    def __init__(self, reason: str, flag: str | None = None) -> None:
        super().__init__(reason)
        self.flag = flag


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


def _rel_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per row: the largest |a − b| / max(|a|, |b|) over its values (0 where equal, inf where
    one is NaN and the other is not)."""
    a = np.asarray(a, dtype=np.float64).reshape(len(a), -1)
    b = np.asarray(b, dtype=np.float64).reshape(len(b), -1)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        d = np.abs(a - b)
        scale = np.maximum(np.abs(a), np.abs(b))
        r = np.where(d == 0, 0.0, d / scale)
    na, nb = np.isnan(a), np.isnan(b)
    r = np.where(na & nb, 0.0, np.where(na | nb, np.inf, r))
    r = np.where(np.isnan(r), np.inf, r)  # inf − inf
    return r.max(axis=1) if r.shape[1] else np.zeros(len(a))


class _Comparison:
    """The logged rows against the re-simulation's, block by block: the first differing tick
    (earliest; the first column in topic order at that tick), the largest relative difference
    over every row compared, the mode switches pair by pair."""

    def __init__(self, passage: LogPass, fields: dict[str, tuple[str, str]]) -> None:
        self.passage = passage
        self.fields = dict(fields)
        self.compared = 0
        self.sim_rows = 0
        self.first: dict | None = None
        self.shape: dict | None = None
        self.max_rel = (0.0, None, None)  # (value, column, tick)
        self.sim_events: list[dict] | None = None  # the re-simulation's mode switches
        self.logged_switches = 0
        self.switch_diff: tuple[int, dict] | None = None  # (pair index, difference)
        self._early: list[dict] = []  # logged switches read before the re-simulation's are known
        passage.on_event = self._logged_event

    def _logged_event(self, ev: dict) -> None:
        if ev["kind"] != "mode_switch":
            return
        if self.sim_events is None:
            self._early.append(ev)
            return
        i = self.logged_switches
        self.logged_switches += 1
        if self.switch_diff is not None or i >= len(self.sim_events):
            return
        se = self.sim_events[i]
        for key, fld in (("t", "t"), ("from", "from_mode"), ("to", "to_mode")):
            lv, sv = ev[key], se[key]
            differ = (np.float64(lv).view(np.uint64) != np.float64(sv).view(np.uint64)) if key == "t" \
                else lv != sv
            if differ:
                from arm_testbed.telemetry.mcap_log import MODE_TOPIC

                self.switch_diff = (i, {"topic": MODE_TOPIC, "field": fld, "t": float(se["t"]),
                                        "tick": None, "logged": lv, "resimulated": sv})
                return

    def sim_known(self, events: list[dict]) -> None:
        if self.sim_events is None:
            self.sim_events = [e for e in events if e["kind"] == "mode_switch"]
            early, self._early = self._early, []
            for ev in early:
                self._logged_event(ev)

    def on_block(self, result, sim: dict[str, np.ndarray]) -> None:
        """``run_episode``'s on_block: compare its rows with as many logged rows."""
        self.sim_known(result.recorder.events)
        n = len(sim["t"])
        k0 = self.sim_rows
        self.sim_rows += n
        if n == 0:
            return
        from arm_testbed.telemetry import plugin_signals

        for c in plugin_signals.signal_columns(sim):
            self.fields.setdefault(c, (plugin_signals.SIGNALS_TOPIC, plugin_signals.field_name(c)))
        stride = self.passage.log.log_stride  # a decimated log: its ticks only (log_rate.py)
        rows_at = None
        if stride > 1:
            from arm_testbed.telemetry import log_rate

            rows_at = log_rate.sampled_rows(k0, n, stride)
            sim = {k: np.asarray(v)[rows_at] for k, v in sim.items()}
            if not len(rows_at):
                return
        logged = self.passage.take(len(sim["t"]))
        if logged is None:
            return
        m = len(logged["t"])

        def tick(r: int) -> int:
            return k0 + (int(rows_at[r]) if rows_at is not None else r)

        best = None
        for col, (topic, fld) in self.fields.items():
            if col not in logged or col not in sim:
                continue
            a, b = logged[col][:m], sim[col][:m]
            if a.shape[1:] != b.shape[1:]:
                if self.shape is None:
                    self.shape = {"topic": topic, "field": fld, "t": None, "tick": None,
                                  "column": col, "logged": f"shape {a.shape}",
                                  "resimulated": f"shape {b.shape}"}
                continue
            rows = np.flatnonzero(_bits_differ(a, b))
            if not rows.size:
                continue
            rel = _rel_diff(a[rows], b[rows])
            j = int(np.argmax(rel))
            if rel[j] > self.max_rel[0] or self.max_rel[1] is None:
                self.max_rel = (float(rel[j]), col, tick(int(rows[j])))
            if self.first is None and (best is None or rows[0] < best[0]):
                best = (int(rows[0]), topic, fld, col, float(rel[0]))
        if best is not None:
            r, topic, fld, col, rel0 = best
            self.first = {"topic": topic, "field": fld, "tick": tick(r), "t": float(sim["t"][r]),
                          "logged": _jsonable(logged[col][r]), "resimulated": _jsonable(sim[col][r]),
                          "column": col, "rel_diff": _finite(rel0)}
        self.compared += m


def _finite(v: float):
    return v if math.isfinite(v) else repr(v)


def verify(passage: LogPass, plugin_arg: str | None = None, plugin_params: Path | None = None,
           dist_arg: str | None = None, dist_params: Path | None = None) -> dict:
    """Re-simulate the logged run and compare every logged value with it bit for bit, block
    by block as both are produced (bounded memory), reading the whole log through ``passage``.
    The verdict: ``outcome`` "identical", "different" (``first_difference``: topic, field,
    tick, t, both values, column, its relative difference and the largest one over the run)
    or "not_verified" (``reason``, ``flag``). A disturbance plug-in's run needs the plug-in
    named again (``dist_arg``: ``--disturbance``; ``dist_params``: ``--disturbance-params``)."""
    from arm_testbed.telemetry.mcap_log import COLUMN_FIELDS

    log = passage.log
    record = log.record
    logged_dist = (log.run_info or {}).get("disturbance")
    cmp = _Comparison(passage, COLUMN_FIELDS)
    try:  # a disturbance plug-in's run (plant/disturbance_plugin.py): the user names it again
        dist = (disturbance_for_verify(logged_dist, dist_arg, dist_params) if logged_dist
                else None)
        result = resimulate(record, plugin_arg, plugin_params, on_block=cmp.on_block,
                            disturbance=dist, should_stop=_past_the_log(passage, cmp))
    except PluginNotGiven as exc:
        passage.drain()
        return not_verified(str(exc), exc.flag)
    cmp.sim_known(result.recorder.events)
    passage.drain()  # the rest of a log longer than the re-simulation
    stride = log.log_stride
    n_log, n_sim = log.ticks, -(-cmp.sim_rows // stride)  # the ticks a log at its rate holds
    diff = _first_difference(cmp, log, result, record, min(n_log * stride, cmp.sim_rows),
                             n_log, n_sim)
    if diff is not None and cmp.max_rel[1] is not None:
        diff.update(max_rel_diff=_finite(cmp.max_rel[0]), max_rel_diff_column=cmp.max_rel[1],
                    max_rel_diff_tick=cmp.max_rel[2])
    return {"identical": diff is None, "compared_ticks": cmp.compared, "first_difference": diff,
            "outcome": "identical" if diff is None else "different",
            "resimulated_ticks": cmp.sim_rows}


def _stopped_by_signal(log) -> bool:
    """Whether the logged run was stopped by a signal (its summary's stop reason)."""
    return (log.stop or {}).get("reason") == INTERRUPTED


def _past_the_log(passage: LogPass, cmp: _Comparison):
    """The re-simulation's ``should_stop`` for a log that ends before its horizon: one cut short
    (a killed run's ``.part``, a damaged file) or a run stopped by a signal. Once every logged
    tick has been compared there is nothing left to compare, so the re-simulation stops at its
    next block instead of running the rest of the horizon (a 24 h run stopped after 4 h: 4 h
    of re-simulation, not 24). None for any other log, which is re-simulated to its end."""
    log = passage.log
    if log.complete and not _stopped_by_signal(log):
        return None
    return lambda: cmp.sim_rows > 0 and passage.exhausted()


def _first_difference(cmp: _Comparison, log, result, record: dict, n: int, n_log: int,
                      n_sim: int) -> dict | None:
    """The difference to report, in order: the rate matrix, a column's shape, the first
    differing value, the mode switches, their number, the stop, the tick count."""
    from arm_testbed.telemetry.mcap_log import MODE_TOPIC

    gen = np.asarray(record.get("transition_rates", []), dtype=np.float64)
    if gen.shape != result.exogenous.generator.shape or _bits_differ(
            gen.reshape(1, -1), result.exogenous.generator.reshape(1, -1)).any():
        return {"topic": "metadata " + "arm_testbed.run", "field": "transition_rates", "t": None,
                "tick": None, "logged": gen.tolist(),
                "resimulated": result.exogenous.generator.tolist()}
    if cmp.shape is not None:
        return cmp.shape
    if cmp.first is not None:
        return cmp.first
    t_end = n * result.control_dt_s
    sim_sw = sum(1 for e in cmp.sim_events or [] if e["t"] <= t_end + 1e-9)
    log_sw = cmp.logged_switches
    if cmp.switch_diff is not None and cmp.switch_diff[0] < min(log_sw, sim_sw):
        return cmp.switch_diff[1]
    if log_sw > sim_sw or (log.complete and log_sw != sim_sw):
        return {"topic": MODE_TOPIC, "field": "number of switches", "t": None, "tick": None,
                "logged": log_sw, "resimulated": sim_sw}
    # a run stopped by a signal: the stop came from outside the episode, and the re-simulation
    # stopped where the log ends (_past_the_log): at the same block, or, for a plug-in run
    # stopped between two blocks, at the end of that block; so its stop is the signal's and it
    # holds at least the logged ticks
    outside = (log.complete and _stopped_by_signal(log) and result.stop_reason == INTERRUPTED
               and n_sim >= n_log)
    if log.complete and not outside:
        stop = log.stop or {}
        sim_stop = {"reason": result.stop_reason, "t": result.stop_time_s} if result.stop_reason else {}
        if (stop.get("reason"), stop.get("t")) != (sim_stop.get("reason"), sim_stop.get("t")):
            return {"topic": "metadata arm_testbed.summary", "field": "stop", "t": sim_stop.get("t"),
                    "tick": None, "logged": stop or None, "resimulated": sim_stop or None}
    if log.complete and not outside and n_log != n_sim:
        return {"topic": "(all)", "field": "tick count", "t": None, "tick": None,
                "logged": n_log, "resimulated": n_sim}
    return None


def _jsonable(v):
    a = np.asarray(v)
    if a.ndim == 0:
        x = a.item()
        return x if not (isinstance(x, float) and not math.isfinite(x)) else repr(x)
    return [(_jsonable(x)) for x in a]
