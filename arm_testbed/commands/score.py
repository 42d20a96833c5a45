"""`arm-testbed score`: a controller's scorecard on a versioned suite (or, with --all, every
shipped controller's, written to docs/scorecard.md)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from tqdm import tqdm

from arm_testbed import interrupt, paths
from arm_testbed.commands import runner
from arm_testbed.errors import ClusterError
from arm_testbed.experiments.scorecard import compute, render, store
from arm_testbed.experiments.scorecard import suite as suite_mod


def main(args) -> int:
    suite = suite_mod.load(args.suite)
    if args.all:
        scored, shipped = None, True
    else:
        scored, shipped = compute.scored_entry(suite, args.controller)
    episodes = args.episodes or suite.episodes
    out = runner.out_dir(args.out)
    who = "all" if scored is None else scored.name
    name = args.name or f"score_{suite.name}_{who}_n{episodes}"
    files = [out / f"{name}.{ext}" for ext in ("json", "md", "png")]
    if args.all:
        doc = args.doc or paths.ROOT / "docs" / "scorecard.md"
        files += [doc, doc.with_suffix(".png")]
    for f in files:  # refuse before anything runs
        paths.check_new(f, args.force, "pass --force to overwrite it, or --name")
    if args.resume is not None:
        store.check_folder(args.resume)
    pairs = len(suite.runnable()) * (len(suite.controllers) + (0 if shipped else 1))
    with interrupt.stop_on_signals() as stop, tqdm(total=pairs * episodes, unit="ep",
                                                   file=sys.stderr, disable=None,
                                                   desc="score") as bar:
        opts = compute.Options(episodes, workers=args.workers, cluster=args.cluster,
                               connect_timeout_s=args.connect_timeout, jobs=args.jobs,
                               resume=args.resume,
                               progress=bar.update, stop=stop)
        try:
            card = compute.compute(suite, scored, shipped, opts)
        except ClusterError as exc:
            bar.close()
            print(f"score: {exc}", file=sys.stderr)
            return exc.exit_code
    result = render.to_json(card)
    md = render.markdown(card, note=args.note)
    if not card.partial:  # a stopped score writes no files: it is gone within a second
        with interrupt.phase("writing the scorecard"):
            out.mkdir(parents=True, exist_ok=True)
            png = render.figure(card, files[2])
            files[0].write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")
            files[1].write_text(md, encoding="utf-8")
            result["files"] = [str(f) for f in files[:2]] + ([str(png)] if png else [])
            if args.all:
                _write_doc(card, files[3], files[4], args.note)
                result["files"] += [str(files[3]), str(files[4])]
    if args.json:
        print(json.dumps(result))
    else:
        print(md, end="")
    if card.partial:
        print(f"score: interrupted by signal {card.signal}: partial, "
              f"{len(result['computed']) + len(result['resumed'])} of {pairs} "
              "(cell, controller) pairs finished; no files written"
              + (f"; finished pairs kept in {args.resume}" if args.resume else ""),
              file=sys.stderr)
        return 128 + (card.signal or 0)
    return 0


def _write_doc(card, doc: Path, png: Path, note: str) -> None:
    """docs/scorecard.md: the Markdown with the figure linked (both written whole)."""
    drawn = render.figure(card, png)
    text = render.markdown(card, note=note)
    if drawn is not None:
        text += f"\n![scorecard]({png.name})\n"
    doc.parent.mkdir(parents=True, exist_ok=True)
    tmp = doc.with_name(doc.name + ".part")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(doc)
