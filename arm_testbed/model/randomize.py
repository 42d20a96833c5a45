"""Per-episode randomised plants: distributions over the *true* plant's parameters, drawn from
the episode's seed, while the controller keeps its design model and gains.

A ``[randomize]`` table in a scenario, or a TOML file given with ``--randomize FILE`` (the same
keys at its top level or under ``[randomize]``), maps parameter names (:data:`PARAMETERS`) to a
distribution, ``{ kind = ..., ... }``:

- ``uniform``: ``low``, ``high``;
- ``normal``: ``std``, optional ``mean`` (default: the nominal value) and ``low``/``high``, the
  interval the draw is truncated to;
- ``log_uniform``: ``low`` > 0, ``high``;
- ``relative``: ``fraction`` in [0, 1): nominal · (1 + U(−fraction, fraction)).

A per-mode parameter (``payload_mass_kg``, ``inertia_kgm2``) and a vector one (``initial_x``,
``initial_omega``, ``rate_scale`` per row of the generator) take one table (drawn
independently for each entry) or an array of tables, one per entry.

Draws come from a Generator of their own, ``default_rng(SeedSequence(seed,
spawn_key=(RANDOMIZE_KEY,)))`` of the episode's seed, in the order of :data:`PARAMETERS` (entries
in index order), then the completion of the unknown rates when ``rate_scale`` is given. The
episode's own Generator (mode path, noise) is untouched, so a scenario without
``[randomize]`` keeps every bit.

Out-of-range draws (a negative mass, a link inertia left ≤ 0, a motor lag shorter than the
physics step, ...) are **redrawn**, up to :data:`MAX_TRIES` times; then the run is refused
with one line naming the file and the field.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from arm_testbed.errors import InputError
from arm_testbed.model.config import Table, load_toml

KINDS = ("uniform", "normal", "log_uniform", "relative")
#: The randomiser's spawn key: its Generator is independent of the episode's.
RANDOMIZE_KEY = 0x52414E44
#: Redraws of one out-of-range value before the run is refused.
MAX_TRIES = 1000
#: Longest delay a draw may give (control ticks), as the scenario's [sensing]/[actuation].
MAX_DELAY_TICKS = 10_000

#: name -> (shape: scalar | mode | x | omega | row, integer, needs the MuJoCo arm, unit)
PARAMETERS: dict[str, tuple[str, bool, bool, str]] = {
    "payload_mass_kg": ("mode", False, True, "kg"),
    "inertia_kgm2": ("mode", False, True, "kg m^2"),
    "payload_distance_m": ("scalar", False, True, "m"),
    "damping_Nms_per_rad": ("scalar", False, True, "N m s/rad"),
    "coulomb_friction_Nm": ("scalar", False, True, "N m"),
    "motor_time_constant_s": ("scalar", False, True, "s"),
    "pos_noise_std_rad": ("scalar", False, True, "rad"),
    "vel_noise_std_rad_s": ("scalar", False, True, "rad/s"),
    "counts_per_rev": ("scalar", True, True, "counts"),
    "sensing_delay_ticks": ("scalar", True, True, "ticks"),
    "computation_delay_ticks": ("scalar", True, True, "ticks"),
    "torque_limit_Nm": ("scalar", False, False, "N m"),
    "initial_x": ("x", False, False, "rad, rad/s"),
    "initial_omega": ("omega", False, False, ""),
    "rate_scale": ("row", False, False, "factor"),
}


@dataclass(frozen=True)
class Distribution:
    """One distribution of a parameter's value (units of the parameter)."""

    kind: str
    low: float = -math.inf
    high: float = math.inf
    mean: float | None = None
    std: float = 0.0
    fraction: float = 0.0

    def sample(self, rng: np.random.Generator, nominal: float) -> float:
        """One draw (the normal's truncation by redrawing inside [low, high])."""
        if self.kind == "uniform":
            return float(rng.uniform(self.low, self.high))
        if self.kind == "log_uniform":
            return math.exp(float(rng.uniform(math.log(self.low), math.log(self.high))))
        if self.kind == "relative":
            return nominal * (1.0 + float(rng.uniform(-self.fraction, self.fraction)))
        mean = nominal if self.mean is None else self.mean
        for _ in range(MAX_TRIES):
            v = mean + self.std * float(rng.standard_normal())
            if self.low <= v <= self.high:
                return v
        return math.nan  # refused by the caller (no value inside the interval)

    def as_dict(self) -> dict:
        d: dict[str, Any] = {"kind": self.kind}
        if self.kind in ("uniform", "log_uniform"):
            d.update(low=self.low, high=self.high)
        elif self.kind == "relative":
            d["fraction"] = self.fraction
        else:
            d["std"] = self.std
            if self.mean is not None:
                d["mean"] = self.mean
            for k in ("low", "high"):
                if math.isfinite(getattr(self, k)):
                    d[k] = getattr(self, k)
        return d


@dataclass(frozen=True)
class RandomizeSpec:
    """The parsed distributions: ``entries`` (name, one Distribution or one per entry), in the
    order of :data:`PARAMETERS`; ``source`` names the file for messages."""

    entries: tuple[tuple[str, tuple[Distribution, ...], bool], ...]  # (name, dists, per-entry)
    source: str = ""
    key_path: str = ""  # the table's dotted key in its file ("randomize" in a scenario)

    def key(self, name: str) -> str:
        """The dotted key of parameter ``name`` in its file (for messages)."""
        return f"{self.key_path}.{name}" if self.key_path else name

    def as_dict(self) -> dict:
        """The spec as JSON (the log's record; :func:`from_dict` reads it back)."""
        return {name: [d.as_dict() for d in dists] if each else dists[0].as_dict()
                for name, dists, each in self.entries}

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(name for name, _, _ in self.entries)


def _distribution(t: Table) -> Distribution:
    kind = t.str("kind", choices=KINDS)
    if kind in ("uniform", "log_uniform"):
        low, high = t.float("low"), t.float("high")
        if kind == "log_uniform" and low <= 0:
            raise t.error("low", f"log_uniform needs low > 0, got {low:g}")
        if high < low:
            raise t.error("high", f"must be >= low = {low:g}, got {high:g}")
        t.done()
        return Distribution(kind, low=low, high=high)
    if kind == "relative":
        f = t.float("fraction", nonnegative=True)
        if f >= 1:
            raise t.error("fraction", f"must be < 1 (a fraction of the nominal), got {f:g}")
        t.done()
        return Distribution(kind, fraction=f)
    std = t.float("std", nonnegative=True)
    mean = t.optional_float("mean")
    low = t.optional_float("low")
    high = t.optional_float("high")
    t.done()
    lo = -math.inf if low is None else low
    hi = math.inf if high is None else high
    if hi <= lo:
        raise t.error("high", f"must be > low = {lo:g}, got {hi:g}")
    return Distribution(kind, low=lo, high=hi, mean=mean, std=std)


def read_table(t: Table) -> RandomizeSpec | None:
    """A ``[randomize]`` table (None when empty)."""
    for key in t.data:
        if key not in PARAMETERS:
            raise t.error(key, f"unknown parameter (one of {', '.join(PARAMETERS)})")
    entries = []
    for name, (shape, _, _, _) in PARAMETERS.items():
        if not t.has(name):
            continue
        raw = t.data[name]
        if isinstance(raw, list) and shape != "scalar":
            dists = tuple(_distribution(sub) for sub in t.tables(name))
            entries.append((name, dists, True))
        else:
            entries.append((name, (_distribution(t.table(name)),), False))
    t.done()
    return RandomizeSpec(tuple(entries), t.source, t.prefix) if entries else None


def load_file(path: str | Path) -> RandomizeSpec:
    """``--randomize FILE``: the distributions at the file's top level or under
    ``[randomize]``."""
    p = Path(path)
    root = Table(load_toml(p), str(p))
    t = root.table("randomize") if root.has("randomize") else root
    spec = read_table(t)
    if t is not root:
        root.done()
    if spec is None:
        raise InputError(str(p), None, "no parameter to randomize (give e.g. payload_mass_kg = "
                         "{ kind = \"relative\", fraction = 0.3 })")
    return spec


def from_dict(data: dict | str | Path, source: str = "randomize") -> RandomizeSpec:
    """A spec from a dict (the API, the Gymnasium env, a log's record) or a file path."""
    if isinstance(data, str | Path):
        return load_file(data)
    if isinstance(data, RandomizeSpec):
        return data
    spec = read_table(Table(dict(data), source))
    if spec is None:
        raise InputError(source, None, "no parameter to randomize")
    return spec


# -- drawing --------------------------------------------------------------------------------------
def rng_for(seed: int) -> np.random.Generator:
    """The randomiser's Generator of an episode seed (independent of the episode's own)."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(RANDOMIZE_KEY,)))


def _nominals(sc) -> dict[str, list[float]]:
    """The design (nominal) value of every parameter, as a list of entries."""
    system, arm = sc.system, sc.system.arm
    out: dict[str, list[float]] = {
        "torque_limit_Nm": [system.torque_limit],
        "initial_x": [float(v) for v in system.x0],
        "initial_omega": [float(v) for v in system.omega0],
        "rate_scale": [1.0] * system.s,
    }
    if arm is not None:
        out.update(payload_mass_kg=list(arm.payload_mass_kg), inertia_kgm2=list(arm.inertia_kgm2),
                   payload_distance_m=[arm.payload_distance_m],
                   damping_Nms_per_rad=[arm.damping_Nms_per_rad])
    out.update(coulomb_friction_Nm=[sc.actuation.coulomb_friction_Nm],
               motor_time_constant_s=[sc.actuation.time_constant_s],
               pos_noise_std_rad=[sc.sensing.pos_noise_std_rad],
               vel_noise_std_rad_s=[sc.sensing.vel_noise_std_rad_s],
               counts_per_rev=[float(sc.sensing.counts_per_rev)],
               sensing_delay_ticks=[float(sc.sensing.delay_ticks)],
               computation_delay_ticks=[float(sc.actuation.computation_delay_ticks)])
    return out


def _link_floor(sc, i: int) -> float:
    """The least J_i (kg m²) that leaves the link (rotor) a positive inertia with the nominal
    payload of mode i."""
    arm = sc.system.arm
    m, L = arm.payload_mass_kg[i], arm.payload_distance_m
    radius = arm.payload_radius_m * (m / max(arm.payload_mass_kg)) ** (1.0 / 3.0)
    return m * L * L + 0.4 * m * radius * radius


def _admissible(name: str, v: float, sc, i: int) -> bool:
    """Whether a drawn value can be stepped (MJCF and law accept it)."""
    if not math.isfinite(v):
        return False
    if name in ("payload_mass_kg", "payload_distance_m", "torque_limit_Nm"):
        return v > 0
    if name == "inertia_kgm2":
        return v > _link_floor(sc, i)
    if name == "motor_time_constant_s":
        return v == 0 or v >= sc.physics_dt_s
    if name in ("sensing_delay_ticks", "computation_delay_ticks"):
        return 0 <= v <= MAX_DELAY_TICKS
    if name in ("initial_x", "initial_omega"):
        return True
    return v >= 0


def draw(spec: RandomizeSpec, sc, seed: int) -> dict[str, list[float]]:
    """The drawn values (name -> entries) of episode seed ``seed``; the unknown rates'
    completion is drawn by :func:`true_plant` after these, from the same Generator."""
    values, _ = _draw(spec, sc, seed)
    return values


def _draw(spec: RandomizeSpec, sc, seed: int):
    rng = rng_for(seed)
    nominal = _nominals(sc)
    values: dict[str, list[float]] = {}
    for name, dists, each in spec.entries:
        _, integer, needs_arm, _ = PARAMETERS[name]
        if needs_arm and sc.backend != "mujoco":
            raise InputError(spec.source, spec.key(name), "randomises the MuJoCo arm "
                             "(backend = \"mujoco\")")
        nom = nominal[name]
        if each and len(dists) != len(nom):
            raise InputError(spec.source, spec.key(name), f"{len(dists)} distributions "
                             f"for {len(nom)} entries")
        out = []
        for i, v0 in enumerate(nom):
            d = dists[i if each else 0]
            for _ in range(MAX_TRIES):
                v = d.sample(rng, v0)
                if integer and math.isfinite(v):
                    v = float(round(v))
                if _admissible(name, v, sc, i):
                    break
            else:
                raise InputError(spec.source, spec.key(name), f"no admissible draw in "
                                 f"{MAX_TRIES} tries (entry {i + 1}, nominal {v0:g}): the "
                                 "distribution lies outside what the plant accepts")
            out.append(v)
        values[name] = out
    return values, rng


def true_plant(spec: RandomizeSpec, sc, seed: int):
    """(the scenario of the true plant, its :func:`table`) for episode seed ``seed``.

    The returned scenario's ``system``, ``sensing`` and ``actuation`` are the drawn plant's; its
    ``design`` holds the design system the law is built from, and marks it as drawn.
    """
    from arm_testbed.model import markov
    from arm_testbed.model.system import ArmParameters, Mode

    values, rng = _draw(spec, sc, seed)
    system = sc.system
    arm = system.arm
    changes: dict[str, Any] = {}
    if "torque_limit_Nm" in values:
        changes["torque_limit"] = values["torque_limit_Nm"][0]
    if "initial_x" in values:
        changes["x0"] = np.array(values["initial_x"], dtype=float)
    if "initial_omega" in values:
        changes["omega0"] = np.array(values["initial_omega"], dtype=float)
    if "rate_scale" in values:
        known = system.rates.known.copy()
        for i, f in enumerate(values["rate_scale"]):
            known[i] *= f  # NaN (unknown) stays unknown
        generator = markov.complete(markov.RateMatrix(known), rng)
        changes["true_rates"] = generator
        values["transition_rates"] = [float(v) for v in generator.ravel()]
    if arm is not None and any(k in values for k in ("payload_mass_kg", "inertia_kgm2",
                                                      "payload_distance_m",
                                                      "damping_Nms_per_rad")):
        true_arm = _true_arm(sc, values)
        changes["arm"] = true_arm
        D = true_arm.damping_Nms_per_rad
        g, L = true_arm.gravity_m_s2, true_arm.payload_distance_m
        modes = []
        for i, mode in enumerate(system.modes):  # the plant's matrices, eq. (51)-(52)
            J, m = true_arm.inertia_kgm2[i], true_arm.payload_mass_kg[i]
            modes.append(dataclasses.replace(
                mode, A=np.array([[0.0, 1.0], [0.0, -D / J]]), B=np.array([[0.0], [1.0 / J]]),
                E=np.array([[0.0], [-m * g * L / J]])))
        changes["modes"] = tuple(modes)
        assert isinstance(true_arm, ArmParameters) and all(isinstance(m, Mode) for m in modes)
    sensing, actuation = sc.sensing, sc.actuation
    sense = {k: v for k, v in (("pos_noise_std_rad", "pos_noise_std_rad"),
                               ("vel_noise_std_rad_s", "vel_noise_std_rad_s"),
                               ("counts_per_rev", "counts_per_rev"),
                               ("sensing_delay_ticks", "delay_ticks")) if k in values}
    if sense:
        sensing = dataclasses.replace(sensing, **{
            field: (int(values[k][0]) if field in ("counts_per_rev", "delay_ticks")
                    else values[k][0]) for k, field in sense.items()})
    act = {k: v for k, v in (("coulomb_friction_Nm", "coulomb_friction_Nm"),
                             ("motor_time_constant_s", "time_constant_s"),
                             ("computation_delay_ticks", "computation_delay_ticks"))
           if k in values}
    if act:
        actuation = dataclasses.replace(actuation, **{
            field: (int(values[k][0]) if field == "computation_delay_ticks" else values[k][0])
            for k, field in act.items()})
    drawn = table(sc, values)
    true = dataclasses.replace(sc, system=dataclasses.replace(system, **changes),
                               sensing=sensing, actuation=actuation, design=system,
                               randomized=drawn)
    return true, drawn


def _true_arm(sc, values: dict[str, list[float]]):
    """The drawn arm: the link (rotor) inertia of each mode, J_i − m_i L² − I_payload with the
    drawn or nominal J_i and the nominal payload, is kept; the payload (mass, distance) is the
    drawn one, so J_true = I_link + m' L'² + I_payload'."""
    arm = sc.system.arm
    J = values.get("inertia_kgm2", list(arm.inertia_kgm2))
    m_new = values.get("payload_mass_kg", list(arm.payload_mass_kg))
    L_new = values.get("payload_distance_m", [arm.payload_distance_m])[0]
    J_true = list(J)  # the payload as designed: J_i as drawn (or nominal), bit for bit
    if m_new != list(arm.payload_mass_kg) or L_new != arm.payload_distance_m:
        link = [J[i] - _link_floor(sc, i) for i in range(len(J))]
        top = max(m_new)
        for i, m in enumerate(m_new):
            radius = arm.payload_radius_m * (m / top) ** (1.0 / 3.0)
            J_true[i] = link[i] + m * L_new * L_new + 0.4 * m * radius * radius
    return dataclasses.replace(
        arm, payload_mass_kg=tuple(m_new), inertia_kgm2=tuple(J_true), payload_distance_m=L_new,
        damping_Nms_per_rad=values.get("damping_Nms_per_rad", [arm.damping_Nms_per_rad])[0])


def table(sc, values: dict[str, list[float]]) -> dict:
    """``randomized``: per parameter, the design value(s) and the drawn one(s) (a scalar
    parameter as a number, a vector one as a list)."""
    nominal = _nominals(sc)
    nominal["transition_rates"] = [float(v) for v in (
        sc.system.true_rates if sc.system.true_rates is not None
        else sc.system.rates.known).ravel()]
    out = {}
    for name, drawn in values.items():
        design = nominal[name]
        scalar = PARAMETERS.get(name, ("row",))[0] == "scalar"
        out[name] = {"design": design[0] if scalar else list(design),
                     "drawn": drawn[0] if scalar else list(drawn)}
    return json.loads(json.dumps(out, default=float).replace("NaN", "null"))


def episode_plant(sc, seed: int):
    """The scenario an episode of seed ``seed`` steps: ``sc`` itself without randomisation
    or when already drawn (``sc.design`` set), else :func:`true_plant`'s."""
    if sc.randomize is None or sc.design is not None:
        return sc
    return true_plant(sc.randomize, sc, seed)[0]


def summary(tables: list[dict]) -> dict:
    """``randomized_summary``: per drawn value (``name`` or ``name[i]``, 1-based), its min,
    max and mean over the episodes' :func:`table` s."""
    acc: dict[str, list[float]] = {}
    for t in tables:
        for name, entry in t.items():
            drawn = entry["drawn"]
            if isinstance(drawn, list):
                for i, v in enumerate(drawn):
                    acc.setdefault(f"{name}[{i + 1}]", []).append(v)
            else:
                acc.setdefault(name, []).append(drawn)
    return {k: {"min": min(v), "max": max(v), "mean": math.fsum(v) / len(v)}
            for k, v in acc.items() if all(x is not None for x in v)}
