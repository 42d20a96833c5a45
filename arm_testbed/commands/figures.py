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
    from arm_testbed import paths
    from arm_testbed.startup_gc import paused
    from arm_testbed.telemetry import figure_store
    from arm_testbed.telemetry.log_rate import rate_line
    from arm_testbed.telemetry.mcap_read import LogStream

    out = args.out or args.log.parent
    stem = args.log.name.removesuffix(".part").removesuffix(".mcap")
    png_path, phase_path = out / f"{stem}.png", out / f"{stem}_phase.png"
    for target in (png_path, phase_path):  # before reading the log
        paths.check_new(target, args.force, "pass --force to redraw it, or --out DIR")
    with paused():  # start-up: the log's index and the decoder's first (numba) call
        preload_figures()  # matplotlib loads while the log is checked (and decoded)
        log = LogStream(args.log)
        stored = None if args.decode else figure_store.read(log)
        if stored is None:
            blocks = log.blocks()
            first = next(blocks, None)
    if stored is not None:  # the series the run stored: the same arrays as decoding gives
        fig8, phase, ticks = stored
    else:
        fig8, phase, ticks = _decoded(log, first, blocks)
    if ticks == 0:
        print(f"arm-testbed: {args.log}: no control ticks could be read ({log.how_much()})",
              file=sys.stderr)
        return 1
    from arm_testbed import interrupt

    with interrupt.phase("drawing the figures"):
        png, phase_png = _draw_both(fig8, phase, log.record, log.run_info, png_path, phase_path)
    source = "stored" if stored is not None else "decoded"
    if args.json:
        print(json.dumps({"log": str(args.log), "png": str(png), "phase_png": str(phase_png),
                          "ticks": ticks, "complete": log.complete,
                          "log_rate_hz": log.log_rate_hz, "log_stride": log.log_stride,
                          "series": source}))
    else:
        print(f"figure: {png}" + ("" if log.complete else f" (partial log: {log.how_much()})"))
        print(f"phase plane: {phase_png}")
        print(rate_line(log) + ("; drawn from the series the log carries (--decode: from its "
                                "ticks)" if stored is not None else ""))
    if not log.complete:  # the same rule as replay: drawn from what was read, exit 1
        print(f"arm-testbed: {args.log}: damaged or incomplete MCAP log "
              f"({'; '.join(log.problems)}); figures drawn from {log.how_much()}",
              file=sys.stderr)
        return 1
    return 0


def _decoded(log, first, blocks) -> tuple[dict, dict, int]:
    """(Fig. 8's columns, the phase plane's columns, ticks read) from the log's blocks
    (``first``, then the rest of ``blocks``), streamed: the bounded min/max envelope `run`
    draws from and a bounded subsample of the trajectory (telemetry/figure_store.py); memory
    does not grow with the log."""
    import itertools

    from arm_testbed.telemetry.figure_store import FigureSeries

    series = FigureSeries(reference="x_ref" in log.shapes)  # a tracking run draws x_ref
    for b in itertools.chain([first] if first is not None else [], blocks):
        if b.ticks:
            series.update(b.k0, b.columns)
    return series.fig8(), series.phase_columns(), log.ticks


def _draw_both(fig8: dict, phase: dict, record, run_info: dict, png_path: Path,
               phase_path: Path) -> tuple[Path, Path]:
    """Fig. 8 here and the phase plane in a forked child at the same time (two cores: the
    phase plane costs about half of Fig. 8, and its certificate's numba import hides behind
    it); one after the other where ``os.fork`` is not offered or not safe (not Linux: macOS'
    system libraries do not support it after they start threads) or fails. A child that fails
    reports its error here; a signal that stops this process stops the child too."""
    import os

    def one_after_the_other() -> tuple[Path, Path]:
        return (draw_run(fig8, record, run_info, png_path),
                draw_phase(phase, record, run_info, phase_path))

    if sys.platform != "linux" or not hasattr(os, "fork"):
        return one_after_the_other()
    from arm_testbed.experiments import figures  # noqa: F401  (imported once, shared)

    read_end, write_end = os.pipe()
    try:
        pid = os.fork()
    except OSError:
        os.close(read_end)
        os.close(write_end)
        return one_after_the_other()
    if pid == 0:  # the child: draw, report, leave without the parent's exit handlers
        _child(read_end, write_end, lambda: draw_phase(phase, record, run_info, phase_path))
    os.close(write_end)
    from arm_testbed import interrupt

    interrupt.enter_phase("drawing Fig. 8 beside the phase plane's process")
    pipe = [read_end]  # emptied when closed (once: its number may be reused after)
    reaped = False
    try:
        png = draw_run(fig8, record, run_info, png_path)
        error = _reap(pid, pipe, path=phase_path)
        reaped = True
    finally:
        if not reaped:  # this process is stopping (a signal, an error): so is the child
            _kill(pid, pipe, phase_path)
    if error is not None:
        raise error
    return png, phase_path


def _child(read_end: int, write_end: int, draw) -> None:
    """The forked child's whole life: default signal handling (the parent's handlers are its
    own), ``draw()``, then its error (if any) as "kind\0text" on the pipe; ``os._exit``."""
    import os
    import signal

    code = 0
    try:
        os.close(read_end)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_DFL)
        try:
            draw()
        except OSError as exc:
            os.write(write_end, f"os\0{exc}".encode())
            code = 1
        except BaseException as exc:  # noqa: BLE001 - reported by the parent
            os.write(write_end, f"other\0{type(exc).__name__}: {exc}".encode())
            code = 1
    finally:
        os._exit(code)


def _close_pipe(pipe: list[int]) -> None:
    import os

    while pipe:
        os.close(pipe.pop())


def _reap(pid: int, pipe: list[int], path: Path) -> BaseException | None:
    """Wait for the child; the error it reported, as an exception of ours (an OSError writing
    the PNG: OutputError naming the file), or None. ``pipe``: [the read end], closed here."""
    import os

    from arm_testbed.errors import OutputError

    chunks = []
    while chunk := os.read(pipe[0], 65536):  # until the child's end closes (it exited)
        chunks.append(chunk)
    _close_pipe(pipe)
    _, status = os.waitpid(pid, 0)
    kind, _, detail = b"".join(chunks).decode("utf-8", "replace").partition("\0")
    if kind == "os":
        return OutputError(str(path), f"cannot write the figure: {detail}")
    if kind == "other":
        return RuntimeError(f"drawing the phase plane failed: {detail}")
    if os.waitstatus_to_exitcode(status) != 0:
        return RuntimeError(f"drawing the phase plane failed (exit status {status})")
    return None


def _kill(pid: int, pipe: list[int], path: Path) -> None:
    """Stop the child and wait for it, whatever state the parent's wait was left in; the
    ``.part.png`` it may have left is removed (the PNG itself is written only by a rename)."""
    import os
    import signal

    for step in (lambda: os.kill(pid, signal.SIGKILL), lambda: _close_pipe(pipe),
                 lambda: os.waitpid(pid, 0)):
        try:
            step()
        except OSError:  # already done (ChildProcessError, EBADF, ESRCH)
            pass
    path.with_name(path.name + ".part.png").unlink(missing_ok=True)
