"""Fuzzing with a seeded numpy Generator (the same cases on every run).

1. >= 500 random mutations of the shipped scenarios (example2 and example2_realistic, with its
   [sensing], [actuation] and [mode_observation] tables), mode table and controller files (types,
   values, keys, shapes, NaN/inf, huge numbers, unicode, TOML dates, raw-text damage): each
   either loads or raises an InputError whose one-line message names a file and a key, never
   anything else. Validated in process with the readers `run` uses (scenario.load, the mode
   table, load_controller, and the run estimate), not by spawning processes; every 45th case
   that loads also runs a real 10-tick episode on the MuJoCo plant.
2. >= 200 damaged logs (truncations, flipped bytes, duplicated and dropped chunks, zeroed
   spans) through `arm-testbed replay` in process: exit 1 or 2, never an exception, never a
   hang (an alarm bounds every case).
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as dt
import io
import json
import math
import signal
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from arm_testbed.cli import main
from arm_testbed.commands import runner
from arm_testbed.control.params import load_controller
from arm_testbed.errors import InputError
from arm_testbed.model import scenario
from arm_testbed.model.system import load_arm_table
from arm_testbed.sim import budget
from arm_testbed.sim.episode import run_episode
from tests.conftest import ROOT

SCN = ROOT / "scenarios/example2.toml"
REALISTIC = ROOT / "scenarios/example2_realistic.toml"  # [sensing], [actuation], [mode_observation]
TABLE = ROOT / "models/single_link_arm.toml"
CTRL = ROOT / "controllers/example2_thm4.toml"

#: Values a mutation puts in place of another (every TOML type, edge numbers, unicode).
POOL: list[Any] = [
    "", "x", "?", "ünïcødé ✓ 🚀", "a\u0000b", "../../etc", "nan", "1.0", " " * 3,
    0, -1, 1, 3, 2**31, 2**63 - 1, -(2**63),
    0.0, -0.0, -1.5, 1e-300, 5e-324, 1e300, 1.7976931348623157e308, math.nan, math.inf,
    -math.inf, True, False,
    [], [1.0], [[1.0, 2.0]], [["a", "b"]], [[math.nan]], [1.0, "x"], [[[1.0]]], {}, {"a": 1},
    dt.datetime(2020, 1, 2, 3, 4, 5), dt.date(2021, 2, 3), dt.time(4, 5, 6),
]


# -- a small TOML writer (inline tables; tomllib reads it back as the same dict) -----------------
def _key(k: str) -> str:
    return json.dumps(k, ensure_ascii=False)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, dt.datetime | dt.date | dt.time):
        return v.isoformat()
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def dumps(data: dict) -> str:
    return "".join(f"{_key(k)} = {_value(v)}\n" for k, v in data.items())


# -- mutations --------------------------------------------------------------------------------------
def _paths(node: Any, prefix: tuple = ()) -> list[tuple]:
    out = []
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in items:
        out.append((*prefix, k))
        out += _paths(v, (*prefix, k))
    return out


def _parent(root: Any, path: tuple) -> Any:
    for k in path[:-1]:
        root = root[k]
    return root


def _random_value(rng: np.random.Generator, old: Any) -> Any:
    if isinstance(old, int | float) and not isinstance(old, bool) and rng.random() < 0.4:
        factor = [-1.0, 0.0, 1e6, 1e-6, 1e15, 1e20, 1.0 + 1e-9][rng.integers(7)]
        return float(old) * factor if math.isfinite(float(old) * factor) else math.inf
    return POOL[rng.integers(len(POOL))]


def mutate(data: dict, rng: np.random.Generator) -> dict:
    import copy

    data = copy.deepcopy(data)
    for _ in range(int(rng.integers(1, 4))):
        paths = _paths(data)
        path = paths[rng.integers(len(paths))]
        parent, last = _parent(data, path), path[-1]
        old = parent[last]
        op = rng.integers(7)
        if op <= 2:  # replace the value
            parent[last] = _random_value(rng, old)
        elif op == 3:  # delete the key / element
            del parent[last]
        elif op == 4:  # an unknown key (a typo) beside it
            target = parent if isinstance(parent, dict) else data
            target[f"{last}_ünknown" if isinstance(last, str) else "extra"] = _random_value(rng, old)
        elif op == 5 and isinstance(old, list):  # change the shape
            how = rng.integers(4)
            if how == 0 and old:
                old.pop()
            elif how == 1 and old:
                old.append(copy.deepcopy(old[-1]))
            elif how == 2:
                parent[last] = [old]
            elif old and isinstance(old[0], list):
                parent[last] = old[0]
        elif op == 6 and isinstance(parent, dict):  # rename (a misspelt key)
            parent[str(last)[:-1] or "k"] = parent.pop(last)
        else:
            parent[last] = _random_value(rng, old)
        if not data:
            break
    return data


def damage_text(text: str, rng: np.random.Generator) -> str:
    """Raw-text damage: a cut, an inserted character, a deleted span."""
    i = int(rng.integers(len(text)))
    how = rng.integers(3)
    if how == 0:
        return text[:i]
    if how == 1:
        return text[:i] + "=[{\"'\u00e9\u0000#"[rng.integers(8)] + text[i:]
    return text[:i] + text[i + int(rng.integers(1, 40)):]


# -- the case runner --------------------------------------------------------------------------------
def _files(tmp: Path, scn: str, table: str, ctrl: str) -> tuple[Path, Path, Path]:
    paths = tmp / "scn.toml", tmp / "table.toml", tmp / "ctrl.toml"
    for p, text in zip(paths, (scn, table, ctrl), strict=True):
        p.write_text(text, encoding="utf-8")
    return paths


def _scenario_text(data: dict, table: Path, ctrl: Path) -> str:
    data = dict(data)
    sc = dict(data.get("scenario", {})) if isinstance(data.get("scenario"), dict) else None
    if sc is not None:
        if sc.get("mode_table") == "models/single_link_arm.toml":
            sc["mode_table"] = str(table)
        if sc.get("controller") == "controllers/example2_thm4.toml":
            sc["controller"] = str(ctrl)
        if sc.get("model") == "models/single_link_arm.xml":
            sc["model"] = str(ROOT / "models/single_link_arm.xml")
        data["scenario"] = sc
    return dumps(data)


def _validate(which: str, scn: Path, table: Path, ctrl: Path, base, episode: bool) -> str:
    """'ok' or 'input error'; anything else raises (the test fails with its traceback)."""
    try:
        if which == "scenario":
            sc, params = runner.load_setup(str(scn), None)
        elif which == "table":
            system = load_arm_table(table)
            params = load_controller(ctrl, system, base.physics_dt_s)
            sc = dataclasses.replace(base, system=system)
        else:
            params = load_controller(ctrl, base.system, base.physics_dt_s)
            sc = base
        budget.for_run(sc, params, sc.seed, 0.01, mcap=False, rrd=False, out_dir=None,
                       force=False, from_cli=True)
        if episode:
            res = run_episode(sc, params, duration_s=0.01)
            assert res.recorder.rows <= 10
    except InputError as exc:
        line = f"arm-testbed: {exc.one_line()}"
        assert "\n" not in line, line
        named = {str(scn), str(table), str(ctrl), "command line"}
        assert exc.source in named, line
        assert exc.key or "not valid TOML" in exc.problem, line
        return "input error"
    return "ok"


@pytest.fixture(scope="module")
def base_scenario():
    return scenario.load("example2")


@pytest.mark.parametrize("which", ["scenario", "realistic", "table", "controller"])
def test_mutated_data_files_load_or_name_file_and_key(which, base_scenario, tmp_path):
    rng = np.random.default_rng({"scenario": 11, "table": 12, "controller": 13,
                                 "realistic": 14}[which])
    originals = {"scenario": SCN.read_text(), "table": TABLE.read_text(),
                 "controller": CTRL.read_text(), "realistic": REALISTIC.read_text()}
    parsed = tomllib.loads(originals[which])
    outcomes: dict[str, int] = {}
    cases = 150  # x 4 files = 600 mutations
    for case in range(cases):
        scn_p, table_p, ctrl_p = tmp_path / "scn.toml", tmp_path / "table.toml", tmp_path / "ctrl.toml"
        texts = {"scenario": tomllib.loads(originals["scenario"]), "table": originals["table"],
                 "controller": originals["controller"]}
        if case % 9 == 8:  # raw-text damage
            mutated_text = damage_text(originals[which], rng)
        else:
            mutated_text = None
            mutated = mutate(parsed, rng)
        if which in ("scenario", "realistic"):
            scn_text = (mutated_text if mutated_text is not None
                        else _scenario_text(mutated, table_p, ctrl_p))
            if mutated_text is not None:
                scn_text = (scn_text.replace('"models/single_link_arm.toml"', f'"{table_p}"')
                            .replace('"controllers/example2_thm4.toml"', f'"{ctrl_p}"')
                            .replace('"models/single_link_arm.xml"',
                                     f'"{ROOT / "models/single_link_arm.xml"}"'))
        else:
            scn_text = _scenario_text(texts["scenario"], table_p, ctrl_p)
        table_text = originals["table"]
        ctrl_text = originals["controller"]
        if which == "table":
            table_text = mutated_text if mutated_text is not None else dumps(mutated)
        if which == "controller":
            ctrl_text = mutated_text if mutated_text is not None else dumps(mutated)
        _files(tmp_path, scn_text, table_text, ctrl_text)
        result = _validate("scenario" if which == "realistic" else which, scn_p, table_p, ctrl_p,
                           base_scenario, episode=case % 45 == 0)
        outcomes[result] = outcomes.get(result, 0) + 1
    assert sum(outcomes.values()) == cases
    assert outcomes.get("input error", 0) > cases // 3, outcomes  # the mutations do bite


# -- damaged logs -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def small_log(tmp_path_factory) -> bytes:
    """A real 0.1 s log of the shipped scenario with a chunk every 10 ticks (10 chunks)."""
    from arm_testbed.telemetry.outputs import RunOutputs, Telemetry

    d = tmp_path_factory.mktemp("fuzzlog")
    sc, params = runner.load_setup("example2", None)
    out = RunOutputs(d, "f", mcap=True, rrd=False)
    tel = Telemetry(out, sc=sc, params=params, seed=1, duration_s=0.1, flush_every_s=0.01)
    res = run_episode(sc, params, duration_s=0.1, on_block=tel.on_block, block_s=0.01)
    tel.close(res, {"status": "ok"})
    return (d / "f.mcap").read_bytes()


def _damage_log(blob: bytes, rng: np.random.Generator) -> bytes:
    b = bytearray(blob)
    n = len(b)
    how = rng.integers(5)
    if how == 0:  # truncation
        return bytes(b[: int(rng.integers(0, n))])
    if how == 1:  # flipped bytes
        for _ in range(int(rng.integers(1, 9))):
            b[int(rng.integers(n))] ^= int(rng.integers(1, 256))
        return bytes(b)
    i = int(rng.integers(0, n - 1))
    j = min(n, i + int(rng.integers(1, n // 4)))
    if how == 2:  # a duplicated span (a chunk written twice)
        return bytes(b[:j] + b[i:j] + b[j:])
    if how == 3:  # a dropped span
        return bytes(b[:i] + b[j:])
    b[i:j] = bytes(j - i)  # a zeroed span (a hole after a crash)
    return bytes(b)


CASES_LOGS = 210


class _Hang(Exception):
    pass


def _alarm(_signum, _frame):
    raise _Hang


def test_damaged_logs_never_crash_or_hang_replay(small_log, tmp_path):
    rng = np.random.default_rng(21)
    p = tmp_path / "damaged.mcap"
    codes: dict[int, int] = {}
    old = signal.signal(signal.SIGALRM, _alarm)
    try:
        for case in range(CASES_LOGS):
            p.write_bytes(_damage_log(small_log, rng))
            out, err = io.StringIO(), io.StringIO()
            signal.setitimer(signal.ITIMER_REAL, 10.0)
            try:
                with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                    rc = main(["replay", str(p), "--json"])
            except _Hang:
                pytest.fail(f"replay hung on damaged log case {case}")
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0.0)
            assert rc in (1, 2), (case, rc, err.getvalue())
            assert "Traceback" not in err.getvalue()
            assert len(err.getvalue().strip().splitlines()) >= 1, case  # says what is wrong
            if rc == 1:
                json.loads(out.getvalue())  # a prefix: one JSON object, marked incomplete
            codes[rc] = codes.get(rc, 0) + 1
    finally:
        signal.signal(signal.SIGALRM, old)
    assert sum(codes.values()) == CASES_LOGS and set(codes) <= {1, 2}, codes
