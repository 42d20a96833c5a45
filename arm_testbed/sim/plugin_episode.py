"""One episode with a controller that is a Python object (a plug-in, or the API's ready object):
the plant's compiled sense and act stages as in :func:`arm_testbed.sim.episode.run_episode`, the
controller's ``step`` called from Python once per control tick in between.

Interim: the compiled episode kernel brings its own Python branch; until then this module is
the plug-in path (``run_episode`` dispatches here for anything that is not ``ControllerParams``).

Columns are the built-in law's (so metrics, MCAP, Rerun, figures and replay read them as they
are); a plug-in has no observer or network of the composite law, so ``omega_hat``, ``d0_hat``,
``nn``, ``theta_norm`` and ``v`` are 0 and ``theta`` has width 0 — ``dob_err_rms`` and
``nn_err_rms`` are then the RMS of d0 and f themselves. ``signals()`` adds one column per key,
``signal.<key>``, fixed by its first call (after the first ``step``).

A ``step`` (or ``reset``/``signals``) that raises, or returns NaN/inf or not a number, stops the
episode with reason ``controller_error`` at that tick; the row of that tick is not written and
the message is the stop's detail.
"""

from __future__ import annotations

import math
import numbers
import re
import time

import numpy as np

from arm_testbed.model.scenario import Scenario
from arm_testbed.telemetry.recorder import Recorder, column_shapes

#: Prefix of the recorder columns holding a plug-in's ``signals()``.
SIGNAL_PREFIX = "signal."
MAX_SIGNALS = 64
_KEY = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class ControllerFault(Exception):
    """What the plug-in did wrong at one tick (becomes the stop detail)."""


def run_plugin_episode(sc: Scenario, spec, *, seed: int, duration_s: float, plant=None,
                       exogenous=None, on_tick=None, should_stop=None):
    """Run one episode of ``spec`` (a :class:`~arm_testbed.control.plugin.PluginSpec`, or any
    object with ``make()`` giving a controller) and return an
    :class:`~arm_testbed.sim.episode.EpisodeResult`."""
    from arm_testbed.sim.episode import EpisodeResult, _stop, draw_exogenous, make_plant

    dt = sc.physics_dt_s
    Tc = float(spec.period_s)
    spt = int(round(Tc / dt))
    n_ticks = int(math.floor(duration_s / Tc + 1e-9))
    exo = exogenous or draw_exogenous(sc, seed, duration_s)
    system = sc.system
    plant = plant or make_plant(sc)
    plant.begin(exo.path, n_ticks * spt, spt)
    shapes = column_shapes(system.n, system.r, 0, system.modes[0].C1.shape[0])
    rec = Recorder(shapes, n_ticks)
    result = EpisodeResult(sc.name, seed, duration_s, dt, Tc, exo, rec, 0.0)
    for k_switch, t_switch in enumerate(exo.path.times[1:], start=1):
        rec.events.append({"t": float(t_switch), "kind": "mode_switch",
                           "from": int(exo.path.modes[k_switch - 1]) + 1,
                           "to": int(exo.path.modes[k_switch]) + 1})
    C1, C2 = system.stacked("C1"), system.stacked("C2")
    bound = sc.divergence_bound
    col = rec.columns
    keys: list[str] | None = None
    controller = spec.make()
    t0 = time.perf_counter()
    if n_ticks:
        x_init, _, mode_init, _, _ = plant.observe()
        try:
            controller.reset(np.array(x_init), int(mode_init))
        except Exception as exc:  # noqa: BLE001 - the plug-in's fault ends the episode
            _stop(result, "controller_error", 0.0, f"reset() raised {_describe(exc)}")
            n_ticks = 0
    for k in range(n_ticks):
        t = k * Tc
        x, omega, mode, d0, f = plant.observe()
        sq = float(x @ x)
        if not (math.isfinite(sq) and math.isfinite(float(omega.sum()))):
            _stop(result, "nonfinite", t, "plant state is NaN or inf")
            break
        if sq > bound * bound:
            _stop(result, "diverged", t,
                  f"||x|| = {math.sqrt(sq):.3g} > divergence_bound = {bound:g}")
            break
        if should_stop is not None and should_stop():
            _stop(result, "interrupted", t, "stopped by signal")
            break
        try:
            u = _command(controller.step(t, np.array(x), int(mode)))
            sig = _signals(controller)
            if keys is None:
                keys = _signal_columns(rec, sig)
            elif list(sig) != keys:
                raise ControllerFault(f"signals() keys changed from {keys} to {list(sig)}")
        except ControllerFault as exc:
            _stop(result, "controller_error", t, str(exc))
            break
        except Exception as exc:  # noqa: BLE001 - the plug-in raised: stop, keep the log
            _stop(result, "controller_error", t, f"step() raised {_describe(exc)}")
            break
        d1, d2, F = plant.exogenous_at(t, x)
        pos, quat = plant.pose_at_tick()
        applied = plant.advance(u)
        warning = plant.warning()
        col["t"][k] = t
        col["mode"][k] = mode + 1
        col["x"][k] = x
        col["omega"][k] = omega
        col["d0"][k] = d0
        col["f"][k] = f
        col["u"][k] = u
        col["sat_u"][k] = applied
        col["d3"][k] = applied - u
        col["z"][k] = C1[mode] @ x + C2[mode] @ omega  # no observer: e_ω = ω
        col["d1"][k] = d1
        col["d2"][k] = d2
        col["F"][k] = F
        col["payload_pos"][k] = pos
        col["link_quat"][k] = quat
        for key in keys:
            col[SIGNAL_PREFIX + key][k] = sig[key]
        rec.rows = k + 1
        if warning is not None:
            _stop(result, "mujoco_warning", t + Tc, warning)
            break
        if on_tick is not None:
            on_tick(result, k)
    result.wall_s = time.perf_counter() - t0
    return result


def as_plugin(controller, physics_dt_s: float | None = None):
    """A PluginSpec as is; a ready controller object wrapped (checked against the protocol)."""
    from arm_testbed.control.plugin import PluginSpec, from_instance

    return controller if isinstance(controller, PluginSpec) else from_instance(controller,
                                                                               physics_dt_s)


def _command(u) -> float:
    if isinstance(u, np.ndarray) and u.size == 1:
        u = u.reshape(()).item()
    if isinstance(u, bool) or not isinstance(u, numbers.Real):
        raise ControllerFault(f"step() returned {type(u).__name__} {u!r:.60}, not a number (N·m)")
    u = float(u)
    if not math.isfinite(u):
        raise ControllerFault(f"step() returned {u} (N·m)")
    return u


def _signals(controller) -> dict[str, float]:
    fn = getattr(controller, "signals", None)
    if not callable(fn):
        return {}
    try:
        raw = fn()
    except Exception as exc:  # noqa: BLE001
        raise ControllerFault(f"signals() raised {_describe(exc)}") from None
    if not isinstance(raw, dict):
        raise ControllerFault(f"signals() returned {type(raw).__name__}, not a dict")
    out = {}
    for key, v in raw.items():
        if isinstance(v, bool) or not isinstance(v, numbers.Real):
            raise ControllerFault(f"signals()[{key!r}] is {type(v).__name__}, not a number")
        out[key] = float(v)
    return out


def _signal_columns(rec: Recorder, sig: dict[str, float]) -> list[str]:
    keys = list(sig)
    bad = [k for k in keys if not isinstance(k, str) or not _KEY.match(k)]
    if bad:
        raise ControllerFault(f"signals() key {bad[0]!r} is not an identifier ([A-Za-z_][A-Za-z0-9_]*)")
    if len(keys) > MAX_SIGNALS:
        raise ControllerFault(f"signals() has {len(keys)} keys (at most {MAX_SIGNALS})")
    for k in keys:  # one () column per key, added before the first row is written
        rec.shapes[SIGNAL_PREFIX + k] = ()
        rec.columns[SIGNAL_PREFIX + k] = np.zeros(rec.capacity, dtype=np.float64)
    return keys


def _describe(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    if len(text) > 200:
        text = text[:197] + "..."
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
