"""The bench's result as text: a Markdown table of the rows (``markdown``) and the synthesis
grid beside it. Rendering reads the JSON object (:meth:`BenchResult.to_json`), so a saved
``bench --out FILE.json`` renders the same table."""

from __future__ import annotations

from typing import Any

from arm_testbed.experiments.bench.row import BenchResult
from arm_testbed.flags.bench import KEYS


def _ratio_cell(row: dict) -> str:
    r = row.get("ratio")
    return "n/a" if r is None else f"{r:.3g}"


def _header(result: dict) -> list[str]:
    m = result["machine"]
    lines = [f"Machine: {m['cpu']}, {m['cores']} cores ({m['cores_usable']} usable), Python "
             f"{m['python']}, MuJoCo {m['mujoco']} ({m['integrator']}, dt = "
             f"{m['physics_dt_s']:g} s){' — QUICK sizes' if result.get('quick') else ''}; "
             f"bench wall {result.get('bench_wall_s', 0):.0f} s", ""]
    if result.get("quick"):
        lines += ["QUICK sizes: a smoke test. The targets are for the full sizes, so the quick "
                  "rows are not judged (met: —); tiny runs are noise-bound (e.g. telemetry can "
                  "look cheaper than none).", ""]
    return lines


def rows_table(result: dict) -> list[str]:
    """The table of the rows present in ``result``, in the order of KEYS."""
    quick = bool(result.get("quick"))
    lines = ["| key | measured | baseline | ratio | target | met |",
             "|---|---|---|---|---|---|"]
    for key in KEYS:
        row = result.get(key)
        if row is None:
            continue
        if "error" in row:
            lines.append(f"| `{key}` | error: {row['error']} | | | | no |")
            continue
        met = "—" if quick else ("yes" if row["met"] else "**no**")
        lines.append(f"| `{key}` | {row['measured']} | {row['baseline']} | {_ratio_cell(row)} | "
                     f"{row['target_text']} | {met} |")
    return lines


def synthesis_table(syn: dict) -> list[str]:
    """The Theorem-4 grid of ``synth_scaling``: seconds and worst LMI margin per solver."""
    lines = ["Theorem 4 end to end (build + solve + check), seconds; worst LMI margin "
             "(> 0: satisfied, ε = 1e-6)", "",
             "| s | n | Clarabel s | SCS s | Clarabel/SCS | Clarabel margin | SCS margin |",
             "|---|---|---|---|---|---|---|"]

    def cell(c: dict) -> tuple[str, str]:
        if not c["certified"]:
            return f"{c['seconds']:.3f} ({c['status']})", "—"
        return f"{c['seconds']:.3f}", f"{c['worst_margin']:.2g}"

    arm = syn["arm"]
    rows = [("arm", "2", arm["clarabel"], arm["scs"])]
    rows += [(str(c["s"]), str(c["n"]), c["clarabel"], c["scs"]) for c in syn["cells"]]
    for s, n, a, b in rows:
        (ta, ma), (tb, mb) = cell(a), cell(b)
        r = a["seconds"] / b["seconds"] if b["seconds"] > 0 else float("inf")
        lines.append(f"| {s} | {n} | {ta} | {tb} | {r:.2f} | {ma} | {mb} |")
    return lines


def markdown(result: BenchResult | dict[str, Any]) -> str:
    """The machine, the rows' table and (when measured) the synthesis grid, as Markdown."""
    if isinstance(result, BenchResult):
        result = result.to_json()
    lines = _header(result) + rows_table(result)
    syn = result.get("synth_scaling")
    if syn and "cells" in syn:
        lines += ["", *synthesis_table(syn)]
    return "\n".join(lines)
