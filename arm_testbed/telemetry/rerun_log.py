"""The run's Rerun recording (``logs/<run>.rrd``): timeline ``sim_time``, one row per control tick,
sent in columns (``rr.send_columns``) a block of ticks at a time, with a blueprint.

Entities:

- ``world/axis``: the pivot; ``world/link``: the link's orientation from MuJoCo (``Transform3D``
  per tick) and its capsule; ``world/payload``: a sphere at MuJoCo's payload position, its size
  and colour showing the mode.
- time series (one row per control tick; several series per entity where they share a panel):
  ``signals/x/x1``, ``signals/x/x2`` (with ``signals/x/x1/ref``, ``signals/x/x2/ref``: r and ṙ
  of a tracking run, drawn in the state's panel), ``signals/mode`` (mode r, believed sigma), ``signals/d0``
  (d0, d0_hat), ``signals/f`` (f(x), theta_hat^T xi(x)), ``signals/u/u`` (u, sat(u)) with
  ``signals/u/rho`` (+rho, -rho: two points per block), ``signals/theta_norm``, ``signals/theta``
  (one series per weight), ``signals/d3``, ``signals/disturbance`` (d1, d2, F(t)), ``signals/load``
  (the load torque d_load), ``signals/z``, ``signals/omega``, ``signals/omega_hat``.
- ``events``: a text log of mode switches and the stop reason.

Every name the viewer draws is ASCII (``VIEW_NAMES``, ``SERIES_NAMES``; see ``blueprint``). The
3D eye is set in the blueprint (``camera``) from the run's geometry.

The same writer serves ``run`` (streaming while the episode runs, to a file and/or a spawned
viewer) and ``replay --rrd`` (from an MCAP log alone).
"""

from __future__ import annotations

import errno
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from arm_testbed import interrupt
from arm_testbed.telemetry.rerun_columns import (
    Entity,
    RowBatch,
    arrow_kinds,
)

APP_ID = "arm_testbed"
#: Rerun's (Rust) log filter: its file sink logs a failed write in several lines of its own;
#: ``RerunLog.close`` reports it instead, as one OSError naming the file.
RERUN_LOG_FILTER = "warn,re_log_encoding::rrd=off,re_sdk::recording_stream=off"


def import_rerun_quietly() -> None:
    """Import rerun with :data:`RERUN_LOG_FILTER` as RUST_LOG (its Rust logger reads RUST_LOG
    once, when the bindings load), then restore the environment, so that the processes we
    start (viewers, the ``rerun`` CLI) see the user's. A RUST_LOG the user sets wins."""
    if "rerun_bindings" in sys.modules:
        return
    mine = "RUST_LOG" not in os.environ
    if mine:
        os.environ["RUST_LOG"] = RERUN_LOG_FILTER
    try:
        import rerun  # noqa: F401
    finally:
        if mine:
            os.environ.pop("RUST_LOG", None)
TIMELINE = "sim_time"
#: A file recording's flush waits in steps of this (s) while the file grows, at most the limit.
FLUSH_STEP_S = 2.0
FLUSH_LIMIT_S = 600.0
#: How long a recording's ``disconnect`` may take (s) before it is left behind on its thread.
#: After Rerun's file writer stopped on a failed write, rerun-sdk 0.41's disconnect sometimes
#: never returns (1 run in 8 of the full-disk case of tests/test_reliability.py, reproduced
#: 2026-12-17); a healthy one returns in milliseconds, the data being flushed before it.
DISCONNECT_LIMIT_S = 10.0

_MODE_COLOURS = ((217, 89, 51), (51, 153, 217), (77, 191, 89), (204, 179, 51), (153, 102, 204))


def mode_colour(mode: int) -> tuple[int, int, int]:
    return _MODE_COLOURS[(max(int(mode), 1) - 1) % len(_MODE_COLOURS)]


def rerun_binary() -> list[str]:
    """The command that runs the Rerun viewer/CLI shipped with rerun-sdk."""
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
        if exe.exists() and os.access(exe, os.X_OK):
            return [str(exe)]
    except ImportError:
        pass
    venv_bin = Path(sys.executable).parent / "rerun"
    if venv_bin.exists():
        return [str(venv_bin)]
    found = shutil.which("rerun")
    if found:
        return [found]
    return [sys.executable, "-m", "rerun"]


def camera(geometry: dict | None = None) -> dict:
    """The 3D view's eye: on the -y side of the hinge (the joint axis is y, the arm swings in the
    x-z plane), looking at the axis, far enough that a disc of the arm's full reach (link length
    plus the largest payload radius, metres) fits with a margin at any angle and in every mode."""
    g = geometry or {}
    radii = [float(r) for r in g.get("payload_radius_m", [])] or [0.05]
    reach_m = float(g.get("link_length_m", 0.2)) + max(radii)
    distance_m = CAMERA_DISTANCE_PER_REACH * reach_m
    return {"position": [0.0, -distance_m, 0.0], "look_target": [0.0, 0.0, 0.0],
            "eye_up": [0.0, 0.0, 1.0], "reach_m": reach_m}


#: Eye distance over the arm's reach. Rerun's 3D eye has a vertical field of view of about 60 deg
#: (measured on a screenshot: tan(fov/2) = 0.59), so at this ratio the reach disc spans about
#: 3/4 of the view's height: the pivot, the link and the payload stay inside at any angle.
CAMERA_DISTANCE_PER_REACH = 2.2


def blueprint(n_states: int = 2, geometry: dict | None = None):
    """The recording's layout. Every name is ASCII: the viewer's bundled font (Inter) lacks
    modifier letters such as U+1D40 and draws combining hats badly, and ``rerun --headless``
    panics on a glyph it cannot find."""
    import rerun as rr
    import rerun.blueprint as rrb

    legend = rrb.PlotLegend(corner="LeftTop", visible=True)
    # the whole run on the time axis (the default follows the time cursor with a window
    # narrower than a 70 s run)
    whole = rr.TimeRange(start=rr.TimeRangeBoundary.infinite(), end=rr.TimeRangeBoundary.infinite())

    def plot(origin: str, name: str):
        return rrb.TimeSeriesView(origin=origin, name=name, plot_legend=legend,
                                  axis_x=rrb.archetypes.TimeAxis(view_range=whole))

    xs = [plot(f"signals/x/x{i + 1}", f"x{i + 1}") for i in range(max(n_states, 1))]
    eye = camera(geometry)
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(
                    origin="world", name=VIEW_NAMES["arm"],
                    eye_controls=rrb.EyeControls3D(
                        kind=rrb.Eye3DKind.Orbital, position=eye["position"],
                        look_target=eye["look_target"], eye_up=eye["eye_up"]),
                    line_grid=rrb.LineGrid3D(visible=False)),
                plot("signals/mode", VIEW_NAMES["mode"]),
                rrb.TextLogView(origin="events", name=VIEW_NAMES["events"]),
                row_shares=[4, 2, 2],
            ),
            rrb.Vertical(
                rrb.Horizontal(*xs) if len(xs) > 1 else xs[0],
                plot("signals/d0", VIEW_NAMES["d0"]),
                plot("signals/f", VIEW_NAMES["f"]),
                plot("signals/u", VIEW_NAMES["u"]),
            ),
            column_shares=[2, 3],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
    )


#: View titles (ASCII, see ``blueprint``).
VIEW_NAMES = {
    "arm": "arm (MuJoCo pose; payload size and colour = mode)",
    "mode": "mode r(t)",
    "events": "events",
    "d0": "d0 vs d0_hat",
    "f": "f(x) vs theta_hat^T xi(x)",
    "u": "u vs sat(u), +/-rho",
}

#: Series names per entity (ASCII, see ``blueprint``).
SERIES_NAMES = {
    "signals/mode": ["mode r", "believed sigma"],
    "signals/d0": ["d0", "d0_hat"],
    "signals/f": ["f(x)", "theta_hat^T xi(x)"],
    "signals/u/u": ["u", "sat(u)"],
    "signals/u/rho": ["+rho", "-rho"],
    "signals/theta_norm": ["|theta_hat|"],
    "signals/d3": ["d3 = sat(u) - u"],
    "signals/disturbance": ["d1", "d2", "F(t)"],
    "signals/load": ["d_load (load torque)"],
}


def check_can_spawn() -> None:
    """InputError (exit 2) when no viewer window can open here (no display on Linux)."""
    from arm_testbed.errors import InputError

    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY")
                                                 or os.environ.get("WAYLAND_DISPLAY")):
        raise InputError("--spawn", None, "no display to open a Rerun viewer on (DISPLAY and "
                         "WAYLAND_DISPLAY are unset); keep the .rrd and run `arm-testbed view` "
                         "where there is one")


def spawn_viewer(recording_name: str, n_states: int, port: int = 9876, geometry: dict | None = None):
    """Start the Rerun viewer and return a recording streaming to it (call before the episode:
    the viewer takes a moment to start)."""
    import rerun as rr

    check_can_spawn()
    live = rr.RecordingStream(APP_ID, recording_id=recording_name)
    rr.spawn(port=port, connect=True, default_blueprint=blueprint(n_states, geometry), recording=live)
    return live


class RerunLog:
    """Streams a run's columns into Rerun: a recording written to ``path`` and/or ``live``, a
    recording streaming to a spawned viewer (``spawn_viewer``; a viewer that goes away only
    costs a warning). ``close()`` is idempotent and safe in a ``finally``."""

    def __init__(self, path: Path | None, *, geometry: dict, rho: float, n_states: int,
                 recording_name: str, live=None, reference: bool = False) -> None:
        """``reference``: draw ``x_ref`` (a tracking run) beside the state."""
        import_rerun_quietly()
        import rerun as rr

        self.rr = rr
        self.path = Path(path) if path is not None else None
        self.geometry = geometry
        self.rho = float(rho)
        self.rows = 0
        self._closed = False
        self._n_states = n_states
        self._reference = bool(reference)
        radii = self.geometry.get("payload_radius_m") or [0.05]
        self._arrow = arrow_kinds(rr, radii, [mode_colour(i + 1) for i in range(len(radii))])
        bp = blueprint(n_states, geometry)
        self.recs = []  # (recording, live)
        if self.path is not None:
            rec = rr.RecordingStream(APP_ID, recording_id=recording_name)
            rec.save(str(self.path), default_blueprint=bp)
            self.recs.append((rec, False))
        if live is not None:
            self.recs.append((live, True))
        for rec, _ in self.recs:
            rec.send_blueprint(bp)
        self._static()

    def _each(self, fn) -> None:
        for rec, _ in self.recs:
            fn(rec)

    def _static(self) -> None:
        rr = self.rr
        g = self.geometry
        L = float(g.get("link_length_m", 0.0))
        items = [
            ("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP),
            ("world/axis", rr.Points3D([[0.0, 0.0, 0.0]], radii=[0.016], colors=[(235, 235, 240)])),  # pivot
            ("world/payload", rr.Ellipsoids3D.from_fields(fill_mode="solid")),
        ]
        if L > 0:
            items.append(("world/link", rr.Capsules3D(
                lengths=[L], radii=[float(g.get("link_radius_m", 0.012))],
                translations=[[0.0, 0.0, -L]], colors=[(191, 191, 204)])))
        colours = {
            "signals/mode": [(148, 103, 189), (214, 39, 40)],
            "signals/d0": [(31, 119, 180), (255, 127, 14)],
            "signals/f": [(31, 119, 180), (255, 127, 14)],
            "signals/u/u": [(31, 119, 180), (214, 39, 40)],
            "signals/u/rho": [(127, 127, 127), (127, 127, 127)],
            "signals/theta_norm": [(44, 160, 44)],
            "signals/d3": [(148, 103, 189)],
            "signals/disturbance": [(31, 119, 180), (255, 127, 14), (44, 160, 44)],
            "signals/load": [(214, 39, 40)],
        }
        lines = {path: (SERIES_NAMES[path], c) for path, c in colours.items()}
        for i in range(self._n_states):
            lines[f"signals/x/x{i + 1}"] = ([f"x{i + 1}"], [(31, 119, 180)])
            if self._reference:  # in the state's panel (the view's origin holds its subtree)
                lines[f"signals/x/x{i + 1}/ref"] = ([f"x{i + 1} reference"], [(255, 127, 14)])
        for path, (names, colours) in lines.items():
            items.append((path, rr.SeriesLines(names=names, colors=colours, widths=[1.5] * len(names))))
        for rec, _ in self.recs:
            for path, arch in items:
                rec.log(path, arch, static=True)

    def write(self, cols: dict[str, np.ndarray], a: int, b: int, events: list[dict] = ()) -> None:
        """Send ticks [a, b) and the given events (dicts with t, kind, ...)."""
        if self._closed:
            return
        if b > a:
            self._write_rows(cols, a, b)
        self._events(events)

    def _write_rows(self, cols: dict[str, np.ndarray], a: int, b: int) -> None:
        """Send ticks [a, b) now, one chunk per entity. Blocks are not gathered into larger
        sends: fewer, larger chunks cost Rerun's writer less, but once its file writer has
        stopped on a failed write (full disk, size limit) a large send just before the flush
        left ``disconnect`` and Rerun's own shutdown waiting for ever (rerun-sdk 0.41). Sent
        block by block it still happens, about one run in eight: ``close`` bounds the wait
        (``DISCONNECT_LIMIT_S``)."""
        batch = RowBatch(self._entities(cols), self._arrow, cols, b - a)
        batch.add(cols, a, b)
        self.rows = max(self.rows, b)
        self._send(batch)

    def _entities(self, cols: dict[str, np.ndarray]) -> list[Entity]:
        """The time-series entities of a block and the columns of their series."""
        from arm_testbed.telemetry import plugin_signals

        def width(name: str) -> int:
            v = cols[name]
            return v.shape[1] if v.ndim == 2 else 0

        ent: list[Entity] = [(f"signals/x/x{i + 1}", (("x", i),)) for i in range(width("x"))]
        if self._reference and "x_ref" in cols:  # the reference beside the state
            ent += [(f"signals/x/x{i + 1}/ref", (("x_ref", i),)) for i in range(width("x_ref"))]
        ent += [("signals/mode", (("mode", None), ("sigma" if "sigma" in cols else "mode", None))),
                ("signals/d0", (("d0", None), ("d0_hat", None))),
                ("signals/f", (("f", None), ("nn", None))),
                ("signals/u/u", (("u", None), ("sat_u", None))),
                ("signals/theta_norm", (("theta_norm", None),)),
                ("signals/d3", (("d3", None),)),
                ("signals/disturbance", (("d1", None), ("d2", None), ("F", None)))]
        if "d_load" in cols:  # the load torque at the joint (0 where the scenario poses none)
            ent.append(("signals/load", (("d_load", None),)))
        ent += [(f"signals/{name}", ((name, slice(None)),))
                for name in ("theta", "z", "omega", "omega_hat") if width(name)]
        # a plug-in controller's signals(): signals/controller/<key>
        ent += [(f"{plugin_signals.RERUN_PATH}/{plugin_signals.field_name(name)}", ((name, None),))
                for name in plugin_signals.signal_columns(cols)]
        return ent

    def _send(self, batch: RowBatch) -> None:
        """Send ``batch``: one chunk per entity."""
        if batch.n == 0:
            return
        send = self.rr.send_columns
        for path, index, columns in batch.chunks(self.rho, TIMELINE):
            for rec, _ in self.recs:
                send(path, indexes=index, columns=columns, recording=rec)

    def _events(self, events) -> None:
        rr = self.rr
        for ev in events:
            if ev.get("kind") == "mode_switch":
                text, level = f"mode {ev['from']} -> {ev['to']}", "INFO"
            elif ev.get("kind") == "stop":
                text, level = f"stopped: {ev.get('reason')} ({ev.get('detail', '')})", "WARN"
            else:
                text, level = str(ev.get("text", ev)), "INFO"
            when = np.timedelta64(int(np.rint(ev["t"] * 1e9)), "ns")
            for rec, _ in self.recs:
                rec.set_time(TIMELINE, duration=when)
                rec.log("events", rr.TextLog(text, level=level))

    def close(self) -> None:
        """Flush and close every sink; a live viewer that cannot be reached only warns."""
        if self._closed:
            return
        self._closed = True
        error = self._flush()
        if error is not None:  # the file sink's thread failed (full disk, size limit, ...)
            raise OSError(errno.EIO, f"Rerun could not write the recording ({error}); disk "
                          "full or a file-size limit?", str(self.path))

    def _flush_file(self, rec) -> None:
        """Flush the file's recording in steps of ``FLUSH_STEP_S`` while the file still grows
        (at most ``FLUSH_LIMIT_S``): a flush queued just before Rerun's file writer stopped on a
        failed write (full disk, size limit) would otherwise wait out its whole timeout."""
        size, deadline = -1, time.monotonic() + FLUSH_LIMIT_S
        while True:
            try:
                rec.flush(timeout_sec=FLUSH_STEP_S)
                return
            except Exception:
                try:
                    now = os.path.getsize(self.path)
                except OSError:
                    now = size
                if now == size or time.monotonic() > deadline:  # the writer has stopped
                    raise
                size = now

    def _flush(self) -> Exception | None:
        """Flush and disconnect every recording; the file sink's error, if any."""
        error = None
        for rec, live in self.recs:
            try:
                if live:
                    rec.flush(timeout_sec=5.0)
                else:
                    self._flush_file(rec)
            except Exception as exc:  # noqa: BLE001
                if live:
                    print(f"arm-testbed: warning: live Rerun viewer: {exc}", file=sys.stderr)
                else:
                    error = exc
            finally:
                if not interrupt.call_bounded(rec.disconnect, DISCONNECT_LIMIT_S,
                                              "rerun-disconnect"):
                    # Rerun's exit hook disconnects every recording again: it would wait for
                    # ever on this one, so the process could not exit
                    self.rr.unregister_shutdown()
                    stuck = f"its writer did not stop within {DISCONNECT_LIMIT_S:g} s"
                    if live:
                        print(f"arm-testbed: warning: live Rerun viewer: {stuck}",
                              file=sys.stderr)
                    elif error is None:
                        error = TimeoutError(stuck)
        return error


def write_rrd(path: Path, cols: dict[str, np.ndarray], events: list[dict], *, geometry: dict,
              rho: float, recording_name: str) -> None:
    """A whole recording at once (``replay --rrd``)."""
    n = len(cols["t"])
    log = RerunLog(path, geometry=geometry, rho=rho, n_states=cols["x"].shape[1] if cols["x"].ndim == 2
                   else 1, recording_name=recording_name)
    try:
        log.write(cols, 0, n, events)
    finally:
        log.close()
