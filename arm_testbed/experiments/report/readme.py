"""The README's generated regions: text between ``<!-- report:begin NAME -->`` and
``<!-- report:end NAME -->`` is written by `arm-testbed report --readme README.md`, never typed.
:data:`GENERATORS` names each region and the function that renders it from a
:class:`~.stages.Report`; :func:`fill` replaces the regions of a text."""

from __future__ import annotations

import re
from collections.abc import Callable

from arm_testbed.errors import InputError
from arm_testbed.experiments.ablation import markdown as ablation_markdown
from arm_testbed.experiments.report.stages import Ablation, RealisticRun, Report

REGION = re.compile(r"(<!-- report:begin (?P<name>[a-z0-9_]+) -->\n)(?P<body>.*?)"
                    r"(<!-- report:end (?P=name) -->)", re.S)
BEGIN = re.compile(r"<!-- report:begin ([a-z0-9_]+) -->")


def sci(v: float | None, digits: int = 2) -> str:
    """A number as the README writes it: 1.9e-5, 2.8e-3, 0.12 (``digits`` significant; "—"
    for None, e.g. a settled metric of a horizon shorter than its window)."""
    if v is None:
        return "—"
    if v == 0 or 1e-2 <= abs(v) < 1e4:
        return f"{v:.{digits}g}"
    mant, exp = f"{v:.{digits - 1}e}".split("e")
    return f"{mant}e{int(exp)}"


def _pct(v: float) -> str:
    return f"{100 * v:.1f} %"


def realistic_vs_ideal(rep: Report) -> str:
    """The realistic-against-ideal table (both controllers on both arms) and what it says."""
    runs = rep.realistic
    lines = ["| scenario | controller | x_final (rad) | saturated ticks |", "|---|---|---|---|"]
    for r in runs:
        name = f"`{r.scenario}`" + (" (ideal)" if r.scenario == "example2" else "")
        lines.append(f"| {name} | `{r.controller}` ({r.controller_kind}) | {sci(r.x_final)} | "
                     f"{_pct(r.saturation_fraction)} |")
    by = {(r.scenario, r.controller_kind): r for r in runs}

    def compare(kind: str) -> str:
        ideal, real = by[("example2", kind)], by[("example2_realistic", kind)]
        f = real.x_final / ideal.x_final if ideal.x_final > 0 else float("inf")
        where = (f"ends {f:.2g}× further from 0 than the ideal one" if f >= 1 else
                 f"ends {1 / f:.2g}× closer to 0 than the ideal one")
        return (f"under the {kind} gains (`{ideal.controller}`) the realistic arm {where} "
                f"(x_final {sci(real.x_final)} against {sci(ideal.x_final)} rad) and saturates "
                f"on {_pct(real.saturation_fraction)} of the ticks against "
                f"{_pct(ideal.saturation_fraction)}")

    r0: RealisticRun = runs[0]
    lines += ["", f"{r0.duration_s:g} s, `--seed {r0.seed}`, the same {r0.switches} mode "
              f"switches on both arms: {compare('feasibility')}; {compare('designed')}."]
    return "\n".join(lines)


def main_job(rep: Report) -> str:
    """The main job's numbers (the designed controller, the scenario's seed and horizon), with
    the paper's Fig. 8 values beside them."""
    r, c2 = rep.example2.runs[0], rep.claims["example2"]
    m = r.metrics
    x0 = ", ".join(f"{v:g}" for v in rep.example2.x0)
    settle = "—" if m["settle_time_s"] is None else f"{m['settle_time_s']:.1f}"
    return (f"`{r.file}`, seed {r.seed}, {r.duration_s:g} s: after t ≥ "
            f"{m['settled_from_s']:g} s an observer error of {sci(m['dob_err_rms_settled'], 3)} "
            f"RMS (peak {sci(m['dob_err_peak_settled'])}; the paper's Fig. 8(c) shows ≈ "
            f"{c2['observer_error_low']:g}–{c2['observer_error_high']:g}), a network error of "
            f"{sci(m['nn_err_rms_settled'])} RMS (peak {sci(m['nn_err_peak_settled'])}; Fig. 8(b) "
            f"≈ {c2['nn_error']:g}), ‖x‖ < {c2['state_settle_level']:g} from t = "
            f"{settle} s on and x_final {sci(m['x_final'])}, with the actuator "
            f"saturated on {_pct(m['saturation_fraction'])} of the ticks (the transient from "
            f"x(0) = [{x0}]). Over the whole run, transient included, the errors are "
            f"{sci(m['dob_err_rms'])} and {sci(m['nn_err_rms'])} RMS.")


def _times(a: float | None, b: float | None) -> str:
    """a / b as a factor to 2 significant digits ("200×"); "—" without both."""
    if a is None or not b:
        return "—"
    return f"{float(f'{a / b:.2g}'):g}×"


def design_targets(rep: Report) -> str:
    """Whether the designed row of the ablation meets the targets on every seed, and how far
    the feasibility gains' row is from it (means over the seeds)."""
    table = rep.ablation.table
    d = table[0]  # the designed composite law, the scenario's default
    f = next(r for r in table if "example2_thm4" in r["row"])
    cert = {r.file: r.certificate for r in rep.example2.runs}
    checks = (("observer error RMS after 10 s", "dob_err_rms_settled", 0.01),
              ("network error RMS", "nn_err_rms_settled", 0.005), ("x_final", "x_final", 1e-4))
    judged = all(d[f"{k}_max"] is not None for _, k, _ in checks)
    met = judged and d["failures"] == 0 and all(d[f"{k}_max"] <= t for _, k, t in checks)
    head = ("**The design meets the targets on every seed**" if met else
            "**The design misses a target on some seed**" if judged else
            "**The targets are not judged** (the horizon ends before the settled window)")
    worst = ", ".join(f"{name} ≤ {sci(d[f'{k}_max'])} (target {t:g})" for name, k, t in checks)
    return (f"{head} ({d['episodes']} seeds, {rep.ablation.duration_s:g} s): {worst}; its "
            f"observer poles lie left of −{cert['example2_design.toml']['observer_decay']:.3g} "
            "1/s. The feasibility point `example2_thm4.toml` (the paper's way: LMIs solved for "
            "feasibility only) has an observer error "
            f"{_times(f['dob_err_rms_settled'], d['dob_err_rms_settled'])} larger "
            f"({sci(f['dob_err_rms_settled'])}), a network error "
            f"{_times(f['nn_err_rms_settled'], d['nn_err_rms_settled'])} larger "
            f"({sci(f['nn_err_rms_settled'])}) and x_final {_times(f['x_final'], d['x_final'])} "
            f"larger ({sci(f['x_final'])}), because its slowest observer pole is at "
            f"−{cert['example2_thm4.toml']['observer_decay']:.2g} 1/s.")


def _row(a: Ablation, start: str) -> dict:
    """The row of ``a`` whose label starts with ``start``."""
    return next(r for r in a.table if r["row"].startswith(start))


def _command(a: Ablation) -> str:
    return (f"`arm-testbed ablate --scenario {a.scenario} --rows {a.row_set} --episodes "
            f"{a.episodes}` ({a.duration_s:g} s, the same seeds in every row: "
            f"{', '.join(str(s) for s in a.seeds[:2])}{', …' if len(a.seeds) > 2 else ''})")


def _paired(num: dict, den: dict, key: str) -> str:
    """The per-seed ratio num / den of ``key``: its mean and range over the seeds."""
    pairs = [(p[key], q[key]) for p, q in zip(num["per_episode"], den["per_episode"],
                                              strict=True)
             if p[key] is not None and q[key]]
    if not pairs:
        return "—"
    r = [p / q for p, q in pairs]
    return f"{sum(r) / len(r):.2g} ({min(r):.2g}–{max(r):.2g})"


def offset_network(rep: Report) -> str:
    """The network rows on `example2_offset`: the table and the composite against DOBC."""
    a = rep.offset
    comp, dobc = _row(a, "designed composite"), _row(a, "DOBC")
    return (f"{_command(a)}:\n\n{ablation_markdown(a.table)}\n\n"
            f"The designed composite against DOBC alone: x_final {sci(comp['x_final'])} against "
            f"{sci(dobc['x_final'])}, x_rms {comp['x_rms']:.4f} against {dobc['x_rms']:.4f} "
            f"(over the whole run), settled peak ‖x‖ per seed "
            f"{_paired(comp, dobc, 'x_peak_settled')}× DOBC's.")


def cogging_layout(rep: Report) -> str:
    """The network layouts on `example2_cogging`: the table and the set-point network against
    DOBC."""
    a = rep.cogging
    comp, dobc = _row(a, "scenario's composite"), _row(a, "DOBC")
    disjoint = (comp["x_final_max"] is not None and dobc["x_final_min"] is not None
                and comp["x_final_max"] < dobc["x_final_min"])
    return (f"{_command(a)}:\n\n{ablation_markdown(a.table)}\n\n"
            f"The scenario's composite (one centre at the set point) against DOBC alone: "
            f"x_final {sci(comp['x_final'])} against {sci(dobc['x_final'])} "
            f"({_times(dobc['x_final'], comp['x_final'])} closer; ranges "
            f"{'disjoint' if disjoint else 'overlapping'}), observer error "
            f"{sci(comp['dob_err_rms_settled'])} against {sci(dobc['dob_err_rms_settled'])}, "
            f"settled peak ‖x‖ per seed {_paired(comp, dobc, 'x_peak_settled')}× DOBC's, "
            f"x_rms {comp['x_rms']:.5f} against {dobc['x_rms']:.5f}.")


def robustness(rep: Report) -> str:
    """The robustness study's table (mean ± std over the seeds) and its settings."""
    from arm_testbed.experiments.robustness import markdown

    r = rep.robustness
    res = r.result
    head = (f"`arm-testbed robustness --episodes {r.episodes} --duration {r.duration_s:g}` "
            f"(seed 1: the same {r.episodes} episode seeds in every cell, "
            f"{', '.join(str(s) for s in res['seeds'])}; {len(res['cells'])} cells; "
            f"`failures` per controller, out of {r.episodes}):")
    return f"{head}\n\n{markdown(res)}"


#: Each README region and its generator.
GENERATORS: dict[str, Callable[[Report], str]] = {
    "ablation": lambda rep: ablation_markdown(rep.ablation.table),
    "realistic_vs_ideal": realistic_vs_ideal,
    "main_job": main_job,
    "design_targets": design_targets,
    "offset_network": offset_network,
    "cogging_layout": cogging_layout,
    "robustness": robustness,
}


def region_names(text: str) -> list[str]:
    """The names of the regions a text marks, in order (a begin without its end included)."""
    return BEGIN.findall(text)


def regions(text: str) -> dict[str, str]:
    """Each complete region's name and body."""
    return {m["name"]: m["body"] for m in REGION.finditer(text)}


def fill(text: str, contents: dict[str, str], source: str = "README.md") -> str:
    """``text`` with each marked region's body replaced by ``contents[name]``.

    Raises :class:`InputError` (naming ``source``) for a region without a generator, a begin
    marker without its end, or a name marked twice."""
    names = region_names(text)
    complete = [m["name"] for m in REGION.finditer(text)]
    for name in names:
        if name not in contents:
            raise InputError(source, name, f"region has no generator; known: "
                             f"{', '.join(sorted(contents))}")
        if names.count(name) > 1:
            raise InputError(source, name, "region marked more than once")
        if name not in complete:
            raise InputError(source, name, f"no <!-- report:end {name} --> after its begin")

    def body(m: re.Match) -> str:
        new = contents[m["name"]].rstrip("\n")
        return m.group(1) + (new + "\n" if new else "") + m.group(4)

    return REGION.sub(body, text)
