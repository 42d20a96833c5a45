"""`arm-testbed figures RUN.mcap`: the paper's Fig. 8 panels (plus u vs sat(u)) from a log."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from arm_testbed.harness.run_info import LoggedRun


def draw_run(cols, record: dict | None, run_info: dict, path: Path) -> Path:
    """Fig. 8 for a run's columns; ρ and labels from the run's record."""
    from arm_testbed.experiments import figures  # matplotlib: imported only when drawing

    ran = LoggedRun.read(record, run_info)
    return figures.fig8(cols, ran.rho(1.0), path, title=ran.title, arm=ran.arm)


def preload_figures() -> None:
    """Import the figure module (matplotlib, ≈ 0.5-1 s) on a daemon thread, to overlap work
    that releases the GIL (the episode's kernel in `run`, the log's decoding here). Drawing
    imports it again: it waits on the import lock while the import runs, and an import error
    surfaces there."""
    import threading

    def load() -> None:
        try:
            import arm_testbed.experiments.figures  # noqa: F401
        except Exception:  # noqa: BLE001 - reported when the figure is drawn
            pass

    threading.Thread(target=load, name="arm-testbed-figure-import", daemon=True).start()


def certificate_from_record(record: dict | None):
    """(K, P1) from the controller file the log carries (X1 or P1 in [gains]); (None, None)
    when it has neither (e.g. P1_source = "lyapunov") or cannot be read. Data only: parsed as
    TOML, nothing executed."""
    import tomllib

    import numpy as np

    try:
        g = tomllib.loads((record or {}).get("controller_toml", "")).get("gains", {})
        K = np.asarray(g["K"], dtype=float)
        if "X1" in g:
            P1 = np.linalg.inv(np.asarray(g["X1"], dtype=float))
        elif "P1" in g:
            P1 = np.asarray(g["P1"], dtype=float)
        else:
            return None, None
        if K.ndim != 2 or P1.shape != (K.shape[0], K.shape[1], K.shape[1]):
            return None, None
        return K, P1
    except (tomllib.TOMLDecodeError, KeyError, TypeError, ValueError, np.linalg.LinAlgError):
        return None, None


def certified_set_from_record(record: dict | None):
    """X of the saturation-aware certified set ([provenance.certified_set], certified = true)
    of the controller file the log carries, or None. Data only: parsed as TOML."""
    import tomllib

    import numpy as np

    try:
        doc = tomllib.loads((record or {}).get("controller_toml", ""))
        cs = doc.get("provenance", {}).get("certified_set", {})
        if cs.get("certified") is not True or "X" not in cs:
            return None
        X = np.asarray(cs["X"], dtype=float)
        return X if X.ndim == 2 and X.shape[0] == X.shape[1] else None
    except (tomllib.TOMLDecodeError, AttributeError, TypeError, ValueError):
        return None


def draw_phase(cols, record: dict | None, run_info: dict, path: Path) -> Path:
    from arm_testbed.experiments import figures

    rec = record or {}
    ran = LoggedRun.read(record, run_info)
    K, P1 = certificate_from_record(rec)
    name = Path(ran.controller).name
    return figures.phase_plane(cols, K, P1, ran.rho(1.0), path, title=f"phase plane — {name}",
                               certified_set=certified_set_from_record(rec))


def main(args) -> int:
    import itertools

    from arm_testbed import paths
    from arm_testbed.startup_gc import paused
    from arm_testbed.telemetry.mcap_read import LogStream
    from arm_testbed.telemetry.recorder import Envelope, Subsample, figure_columns, figure_series

    out = args.out or args.log.parent
    stem = args.log.name.removesuffix(".part").removesuffix(".mcap")
    for target in (out / f"{stem}.png", out / f"{stem}_phase.png"):  # before reading the log
        paths.check_new(target, args.force, "pass --force to redraw it, or --out DIR")
    with paused():  # start-up: the log's index and the decoder's first (numba) call
        log = LogStream(args.log)
        preload_figures()  # matplotlib loads while the log's chunks are decoded (without the GIL)
        blocks = log.blocks()
        first = next(blocks, None)
    # streamed: Fig. 8 from the bounded min/max envelope `run` draws from, the phase plane
    # from a bounded subsample of the trajectory; memory does not grow with the log
    envelope, phase = Envelope(), Subsample()
    for b in itertools.chain([first] if first is not None else [], blocks):
        if b.ticks:
            envelope.update(b.k0, b.columns["t"],
                            figure_series(b.columns, "x_ref" in log.shapes))  # a tracking run
            phase.update(b.k0, {k: b.columns[k] for k in ("x", "mode", "omega", "omega_hat")
                                if k in b.columns})  # ω, ω̂: the certified set's V(z)
    if log.ticks == 0:
        print(f"arm-testbed: {args.log}: no control ticks could be read ({log.how_much()})",
              file=sys.stderr)
        return 1
    png = draw_run(figure_columns(envelope), log.record, log.run_info, out / f"{stem}.png")
    phase = draw_phase(phase.cols, log.record, log.run_info, out / f"{stem}_phase.png")
    if args.json:
        print(json.dumps({"log": str(args.log), "png": str(png), "phase_png": str(phase),
                          "ticks": log.ticks, "complete": log.complete,
                          "log_rate_hz": log.log_rate_hz, "log_stride": log.log_stride}))
    else:
        from arm_testbed.commands.replay import rate_line

        print(f"figure: {png}" + ("" if log.complete else f" (partial log: {log.how_much()})"))
        print(f"phase plane: {phase}")
        print(rate_line(log))
    if not log.complete:  # the same rule as replay: drawn from what was read, exit 1
        print(f"arm-testbed: {args.log}: damaged or incomplete MCAP log "
              f"({'; '.join(log.problems)}); figures drawn from {log.how_much()}",
              file=sys.stderr)
        return 1
    return 0
