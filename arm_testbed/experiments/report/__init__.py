"""The reproduction report, docs/reproduction.md: the paper's claims next to this testbed's
numbers, every number computed by the command that writes the file (none typed by hand).

Computation apart from presentation: :func:`.stages.compute` runs the stages and returns a
typed :class:`.stages.Report`; :mod:`.render` writes it as Markdown (and draws its figures);
:mod:`.readme` fills the README's marked regions from the same result.
"""

from __future__ import annotations

from pathlib import Path

from arm_testbed.experiments.report.stages import Report, compute


def _write(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file (an interrupted write leaves the old
    file whole)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(text)
    tmp.replace(path)


def filled_readme(rep: Report, readme: Path) -> tuple[str, list[str]]:
    """``readme``'s text with its marked regions generated from ``rep``, and their names."""
    from arm_testbed.experiments.report import readme as regions

    text = readme.read_text()
    contents = {name: gen(rep) for name, gen in regions.GENERATORS.items()}
    return regions.fill(text, contents, str(readme)), regions.region_names(text)


def generate(out_md: Path, *, quick: bool = False, episodes: int = 20, workers: int | None = None,
             log=print, readme: Path | None = None) -> Path:
    """Compute the report, write ``out_md`` and its figures (``figures/`` beside it) and, with
    ``readme``, fill that file's marked regions; returns ``out_md``."""
    from arm_testbed.experiments.report import render

    if readme is not None:  # a region without a generator fails before the runs, not after
        from arm_testbed.experiments.report import readme as regions

        regions.fill(readme.read_text(), dict.fromkeys(regions.GENERATORS, ""), str(readme))
    rep = compute(quick=quick, episodes=episodes, workers=workers, log=log)
    text = render.markdown(rep)  # every text is made before any file is written
    new_readme = filled_readme(rep, readme) if readme is not None else None
    render.draw_figures(rep, out_md.parent / "figures")
    _write(out_md, text)
    if readme is not None and new_readme is not None:
        _write(readme, new_readme[0])
        log(f"report: filled {', '.join(new_readme[1]) or 'no'} region(s) of {readme}")
    return out_md


__all__ = ["Report", "compute", "filled_readme", "generate"]
