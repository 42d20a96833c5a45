"""A scorecard as JSON (``suite``, ``suite_version``, ``cells``, ``ranks``, ``episode_seeds``),
as Markdown (per cell a table: controllers × metrics, mean ± std (min–max) and the rank; a
cell's reported metrics after its ranked ones, without a rank) and as
a figure (per metric, the controllers' means over the cells with their min–max)."""

from __future__ import annotations

from pathlib import Path

from arm_testbed import paths
from arm_testbed.experiments.scorecard.compute import Scorecard
from arm_testbed.experiments.scorecard.suite import METRICS


def to_json(sc: Scorecard) -> dict:
    """The scorecard's JSON object."""
    s = sc.suite
    cells = []
    for cell in s.cells:
        row = {"name": cell.name, "task": cell.task, "scenario": cell.scenario,
               "description": cell.description, "metrics": list(cell.metrics),
               "reported": list(cell.report),
               "status": "missing" if cell.missing else "run", "missing": cell.missing,
               "results": {}}
        for e in sc.controllers:
            pr = sc.pairs.get((cell.name, e.name))
            if pr is not None:
                row["results"][e.name] = pr.as_dict()
        if not cell.missing and len(row["results"]) < len(sc.controllers):
            row["status"] = "partial"
        cells.append(row)
    pairs = sc.pairs.values()
    return {"suite": s.name, "suite_version": s.version, "suite_file": paths.portable(s.path),
            "suite_sha256": s.sha256, "controller": sc.scored, "all": sc.scored is None,
            "controllers": [{"name": e.name, "description": e.description,
                             "file": paths.portable(e.controller) if isinstance(e.controller,
                                                                               Path) else
                             e.controller, "overrides": e.overrides} for e in sc.controllers],
            "episodes": sc.episodes, "seed": s.seed, "episode_seeds": sc.seeds,
            "episode_seeds_from": "numpy SeedSequence(seed).spawn(episodes)",
            "duration_s": s.duration_s, "cells": cells, "ranks": sc.ranks,
            "higher_is_worse": True, "metric_units": {k: u for k, (u, _) in METRICS.items()},
            "partial": sc.partial, "interrupted_by_signal": sc.signal,
            "resumed": [f"{p.cell}/{p.controller}" for p in pairs if p.resumed],
            "computed": [f"{p.cell}/{p.controller}" for p in pairs
                         if not p.resumed and p.status == "done"],
            "wall_s": sc.wall_s}


def _num(v: float | None) -> str:
    return "—" if v is None else f"{v:.3g}"


def _cell_text(st: dict, metric: str) -> str:
    if st["mean"] is None:
        return "—"
    if metric == "failed":  # a 0/1 per seed: the count of failed seeds
        return f"{round(st['mean'] * st['n'])}/{st['n']}"
    if metric == "saturation_fraction":
        f = 100.0
        return f"{f * st['mean']:.1f} % ± {f * st['std']:.1f} ({f * st['min']:.1f}–{f * st['max']:.1f})"
    return f"{_num(st['mean'])} ± {st['std']:.1g} ({_num(st['min'])}–{_num(st['max'])})"


def _rank_text(row: dict | None, of: int) -> str:
    if row is None:
        return ""
    tied = row["tied_with"]
    tie = ", all tied" if tied and len(tied) == of - 1 else (
        f", tied with {', '.join(tied)}" if tied else "")
    return f" **[{row['rank']}{tie}]**" if tie else f" [{row['rank']}]"


def markdown(sc: Scorecard, *, note: str = "") -> str:
    """The scorecard as Markdown: a header (suite, version, seeds), per cell its table."""
    s = sc.suite
    who = "every shipped controller" if sc.scored is None else f"`{sc.scored}`"
    lines = [f"# Scorecard: suite {s.name} (version {s.version}), {who}", ""]
    if note:
        lines += [note, ""]
    lines += [f"Suite file `{paths.portable(s.path)}` (sha256 `{s.sha256[:12]}…`). "
              f"{sc.episodes} seeds per cell, the same for every controller (`run --seed S`): "
              + ", ".join(str(x) for x in sc.seeds) + f". Horizon {s.duration_s:g} s. Each entry: "
              "mean ± std (min–max) over the seeds, then [rank] among the controllers of the "
              "cell (1 = best; every metric is higher-is-worse; ties named). Metrics: "
              + "; ".join(f"`{k}` {w}" + (f" ({u})" if u else "")
                          for k, (u, w) in METRICS.items()) + ".", ""]
    if sc.partial:
        lines += [f"**Partial**: stopped by signal {sc.signal}; only the pairs listed ran.", ""]
    for cell in s.cells:
        lines += [f"## {cell.name}: {cell.task} (`{cell.scenario}`)", ""]
        if cell.description:
            lines += [cell.description, ""]
        if cell.missing:
            lines += [f"*Missing*: {cell.missing}.", ""]
            continue
        ranks = sc.ranks.get(cell.name, {})
        lines.append("| controller | " + " | ".join(
            f"`{m}`" + (" (reported, not ranked)" if m in cell.report else "")
            for m in cell.columns) + " |")
        lines.append("|---|" + "---|" * len(cell.columns))
        for e in sc.controllers:
            pr = sc.pairs.get((cell.name, e.name))
            label = f"**{e.name}**" if e.name == sc.scored else e.name
            if pr is None or pr.status != "done":
                lines.append(f"| {label} | " + " | ".join(
                    "not run" if pr is None else "interrupted" for _ in cell.columns) + " |")
                continue
            texts = []
            for m in cell.metrics:
                row = next((r for r in ranks.get(m, {}).get("order", [])
                            if r["controller"] == e.name), None)
                texts.append(_cell_text(pr.stats[m], m)
                             + _rank_text(row, ranks.get(m, {}).get("of", 0)))
            texts += ["—" if m not in pr.stats else _cell_text(pr.stats[m], m)
                      for m in cell.report]  # beside the ranked ones, no rank
            lines.append(f"| {label} | " + " | ".join(texts) + " |")
        lines.append("")
    lines += ["## Controllers", ""]
    for e in sc.controllers:
        lines.append(f"- **{e.name}**: {e.description}")
    return "\n".join(lines) + "\n"


def figure(sc: Scorecard, path: Path) -> Path | None:
    """Per metric (but ``failed``) one panel: each controller's mean over the cells that ran, with its min–max
    over the seeds (log scale where the values are positive). None when nothing ran."""
    from arm_testbed.experiments import figures  # matplotlib (Agg): only when drawing

    plt = figures.plt
    cells = [c for c in sc.suite.runnable() if c.name in sc.ranks]
    # the failure count is in the tables; a panel of zeros says nothing
    metrics = [m for m in METRICS if m != "failed" and any(m in c.metrics for c in cells)]
    if not cells or not metrics:
        return None
    fig, axes = plt.subplots(len(metrics), 1, figsize=(10, 2.8 * len(metrics)), squeeze=False)
    width = 0.8 / max(1, len(sc.controllers))
    for ax, m in zip(axes[:, 0], metrics, strict=True):
        positive = True
        for k, e in enumerate(sc.controllers):
            xs, ys, lo, hi = [], [], [], []
            for i, c in enumerate(cells):
                pr = sc.pairs.get((c.name, e.name))
                if pr is None or pr.status != "done" or m not in pr.stats:
                    continue
                st = pr.stats[m]
                if st["mean"] is None:
                    continue
                xs.append(i + (k - (len(sc.controllers) - 1) / 2) * width)
                ys.append(st["mean"])
                lo.append(st["mean"] - st["min"])
                hi.append(st["max"] - st["mean"])
                positive &= st["min"] > 0
            if xs:
                ax.bar(xs, ys, width, yerr=[lo, hi], capsize=2, label=e.name,
                       edgecolor="k" if e.name == sc.scored else None)
        if positive:
            ax.set_yscale("log")
        ax.set_ylabel(m)
        ax.set_xticks(range(len(cells)), [c.name for c in cells], fontsize=8)
        ax.set_xlim(-0.5, len(cells) - 0.5)
    axes[0, 0].legend(fontsize=7, ncol=min(4, len(sc.controllers)), loc="upper left")
    who = "all shipped controllers" if sc.scored is None else sc.scored
    axes[0, 0].set_title(f"scorecard: suite {sc.suite.name}, version {sc.suite.version}, {who} "
                         f"({sc.episodes} seeds; bars: mean, whiskers: min–max; lower is better)")
    fig.tight_layout()
    return figures._save(fig, path)
