"""Uncertainty study: how the laws degrade as the world leaves the design model, on the same
seeds per cell as the robustness study (experiments/robustness.py runs it:
``arm-testbed robustness --only load_std,payload_mismatch``).

Two uncertainties, each alone, from the scenario as it is (level 0) to harsh:
- ``load_std``: a load torque at the joint (N·m), first-order Gauss–Markov noise of this std
  with a 0.5 s time constant (``[disturbance] load = { kind = "colored_noise", … }``), in no
  design model and seen by no controller; drawn from the episode's seed;
- ``payload_mismatch``: the true payload mass of each mode drawn uniformly within ± this
  fraction of the mode table's (``[randomize] payload_mass_kg = { kind = "relative", … }``),
  per episode from its seed; the controller keeps the design's model and gains.

Per episode it also records whether the state, once it entered the composite design's certified
ellipsoids xᵀP1ᵢx ≤ cᵢ (synthesis/ellipsoid.py, the test the sweep's
``left_certified_fraction`` makes), stayed inside at every later tick: x(0) = [0.8, 0] of
Example 2 lies outside them, so the sweep's from-x(0) fraction is 1 for every law; a failed
episode, or one that never entered, did not stay. The set is the
composite design's, applied to every controller's trajectory as the same yardstick: it is a
certificate only for the composite law on the design model.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

from arm_testbed.errors import InputError
from arm_testbed.model.disturbance import Signal
from arm_testbed.model.scenario import Scenario

#: Correlation time of the load torque's Gauss–Markov noise (s).
LOAD_TIME_CONSTANT_S = 0.5
#: The imperfection names this module defines.
NAMES = ("load_std", "payload_mismatch")


def load_std(sc: Scenario, v: float) -> Scenario:
    """``sc`` with a colored-noise load torque of std ``v`` (N·m)."""
    load = Signal(kind="colored_noise", amplitude=float(v),
                  time_constant_s=LOAD_TIME_CONSTANT_S)
    return replace(sc, disturbances=replace(sc.disturbances, load=load))


def payload_mismatch(sc: Scenario, v: float) -> Scenario:
    """``sc`` whose true payload masses are drawn within ± ``v`` (a fraction) of the table's,
    the scenario's other randomised parameters kept."""
    from arm_testbed.model.randomize import from_dict

    table = sc.randomize.as_dict() if sc.randomize is not None else {}
    table["payload_mass_kg"] = {"kind": "relative", "fraction": float(v)}
    return replace(sc, randomize=from_dict(table, "payload_mismatch"))


def level_error(name: str, v: float) -> str | None:
    """Why ``v`` is no harsh level of imperfection ``name`` (None: it is one)."""
    if not math.isfinite(v):
        return f"a level must be a finite number, got {v!r}"
    if name == "load_std" and v <= 0:
        return f"load_std is a std in N·m, > 0 (0 is the ideal cell), got {v:g}"
    if name == "payload_mismatch" and not 0 < v < 1:
        return f"payload_mismatch is a fraction in (0, 1), got {v:g}"
    return None


def parse_levels(text: str, name: str) -> tuple[float, ...]:
    """``--levels 0.1,0.2,0.4`` for imperfection ``name``; InputError naming the flag."""
    try:
        vals = tuple(float(p) for p in text.split(","))
    except ValueError:
        raise InputError("command line", "--levels", "comma-separated numbers, got "
                         f"{text!r}") from None
    for v in vals:
        why = level_error(name, v)
        if why is not None:
            raise InputError("command line", "--levels", why)
    if len(set(vals)) != len(vals) or list(vals) != sorted(vals):
        raise InputError("command line", "--levels", f"levels must increase, got {text!r}")
    return vals


class Containment:
    """Streams an episode's blocks (run_episode's ``on_block``): once x has entered the
    certified set ε(P1ᵢ, cᵢ) of its mode r (x(0) may lie outside: Example 2's does), did it
    leave it again at a later tick?"""

    def __init__(self, cert: tuple | None) -> None:
        self.cert = cert
        self.entered = False
        self.left = False

    def __call__(self, result, cols: dict) -> None:
        if self.cert is None or self.left or not len(cols["x"]):
            return
        from arm_testbed.synthesis.ellipsoid import inside

        ok = inside(cols["x"], cols["mode"] - 1, *self.cert)  # modes are 1-based
        if not self.entered:
            if not ok.any():
                return
            self.entered = True
            ok = ok[int(ok.argmax()):]  # from the first tick inside on
        self.left = not bool(ok.all())

    def inside(self, failed: bool) -> bool | None:
        """Entered and then stayed inside at every tick (None: no certificate; False for a
        failed episode or one that never entered)."""
        return None if self.cert is None else self.entered and not (self.left or failed)


def cell_scenario(sc: Scenario, name: str, level: float, path: Path) -> Path | None:
    """Write a scenario file posing cell (``name``, ``level``) on ``sc`` for `run` lines, or
    None where its text already poses a load or a randomisation (left as it is)."""
    lines = sc.text.splitlines()
    if any(s.lstrip().startswith(("load", "[randomize]")) for s in lines):
        return None
    if name == "load_std":
        at = next((i for i, s in enumerate(lines) if s.strip() == "[disturbance]"), None)
        if at is None:
            lines += ["[disturbance]"]
            at = len(lines) - 1
        lines.insert(at + 1, f'load = {{ kind = "colored_noise", std = {level!r}, '
                     f"time_constant_s = {LOAD_TIME_CONSTANT_S!r} }}")
    elif name == "payload_mismatch":
        lines += ["", "[randomize]",
                  f'payload_mass_kg = {{ kind = "relative", fraction = {level!r} }}']
    else:
        return None
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f"# {sc.name} with {name} = {level:g} (arm-testbed robustness --only)\n"
                    + "\n".join(lines) + "\n")
    return path


def rerun_notes(res: dict, scenario_arg: str, spec: dict, duration_s: float,
                folder: Path, stem: str) -> list[str]:
    """Per cell of an uncertainty, the `run` lines of its worst and best episode (x_final),
    on a scenario file posing the cell written into ``folder``; ``spec``: label →
    (controller, overrides), robustness.controllers_for's."""
    from arm_testbed.experiments.episode_lines import describe, extremes, run_line
    from arm_testbed.model import scenario

    base = scenario.load(scenario_arg)
    out = []
    for r in res["cells"]:
        name, v = r["imperfection"], r["level"]
        if name not in NAMES:
            continue
        f = cell_scenario(base, name, v, folder / f"{stem}_{name}_{v:g}.toml")
        c, o = spec[r["controller"]]
        eps = [{**e, "row": f"{r['controller']}, {name} {v:g}",
                "run": None if f is None else run_line(str(f), c, o, e["seed"], duration_s)}
               for e in r["per_episode"]]
        ends = extremes(eps)
        if ends:
            out += [describe("worst", ends[0]), describe("best", ends[1])]
    return out


def _spread(s: dict | None) -> str:
    if not s or s.get("mean") is None:
        return "—"
    return f"{s['mean']:.3g} ± {s['std']:.2g} ({s['min']:.3g}–{s['max']:.3g})"


def markdown(res: dict, key: str = "x_final") -> str:
    """One row per level and controller: ``key`` as mean ± std (min–max) over the seeds, the
    episodes that stayed inside the certified ellipsoids, and the failures."""
    head = ["imperfection", "level", "controller", f"{key} mean ± std (min–max)",
            "stayed in certified set", "failures"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    by = {(r["imperfection"], r["level"]): [] for r in res["cells"]}
    for r in res["cells"]:
        by[(r["imperfection"], r["level"])].append(r)
    for (name, v), rows in by.items():
        label = name if name == "ideal" else f"{v:g}"
        for r in rows:
            frac = r.get("inside_certified_fraction")
            inside = "—" if frac is None else f"{round(frac * r['episodes'])}/{r['episodes']}"
            lines.append(f"| {name} | {'—' if name == 'ideal' else label} | {r['controller']} "
                         f"| {_spread(r[key])} | {inside} | {r['failures']} |")
    return "\n".join(lines)


def _curves(res: dict, spec: dict, key: str) -> dict[str, list[dict | None]]:
    """Per controller, the cells' ``key`` stats (the fraction as a stats dict) at the ideal
    level and each level of imperfection ``spec`` (res["imperfections"]'s entry)."""
    by = {(r["controller"], r["imperfection"], r["level"]): r for r in res["cells"]}
    out = {}
    for c in res["controllers"]:
        got = [by.get((c, "ideal", 0.0))] + [by.get((c, spec["name"], v))
                                             for v in spec["levels"][1:]]
        if key == "x_final":
            out[c] = [None if r is None else r[key] for r in got]
            continue
        fr = [None if r is None else r.get(key) for r in got]
        out[c] = [None if f is None else {"mean": f, "min": f, "max": f} for f in fr]
    return out


def figure(res: dict, path: Path, title: str = "") -> Path:
    """Per selected imperfection: x_final (mean, min–max band over seeds) and the fraction of
    episodes that stayed in the certified ellipsoids, against the level, one line per
    controller."""
    from arm_testbed.experiments import figures

    curves = []
    for spec in res["imperfections"]:
        for key, title_key in (("x_final", "x_final"),
                               ("inside_certified_fraction", "stayed in certified set")):
            curves.append((spec["label"], spec["unit"], spec["levels"], title_key,
                           _curves(res, spec, key)))
    return figures.degradation_curves(curves, path, title=title)
