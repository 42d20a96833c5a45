"""A scenario ties together the plant (MJCF + mode table, or explicit MJS matrices), the
transition rates, the disturbances, the physics step, the horizon, the seed, the initial
state and the default controller. Shipped scenarios live in scenarios/ and are found by name.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from arm_testbed import paths
from arm_testbed.errors import InputError
from arm_testbed.model.config import Table, load_toml
from arm_testbed.model.disturbance import Disturbances, read_disturbances, read_signal
from arm_testbed.model.limits import NO_LIMITS, Limits, read_limits
from arm_testbed.model.mode_observation import (
    DELAY_DISTRIBUTIONS,
    EXACT,
    KINDS,
    ModeObservationConfig,
)
from arm_testbed.model.randomize import RandomizeSpec, read_table
from arm_testbed.model.reference import Reference, read_reference
from arm_testbed.model.synthesis_settings import read_synthesis
from arm_testbed.model.system import MJSystem, load_arm_table, read_explicit_system, read_rates
from arm_testbed.plant import actuation, sensing
from arm_testbed.plant.mjcf import check_mjcf

BACKENDS = ("mujoco", "ode")
#: Finest physics step accepted (s): finer steps make even a tiny horizon take minutes.
MIN_PHYSICS_DT_S = 1e-6


@dataclass(frozen=True)
class Scenario:
    name: str
    path: Path
    text: str  # the file's contents, for the reproduction record
    backend: str
    system: MJSystem
    disturbances: Disturbances
    duration_s: float
    physics_dt_s: float
    seed: int
    divergence_bound: float
    controller_path: Path | None
    model_path: Path | None  # MJCF (mujoco backend)
    mode_table_path: Path | None
    mode_table_text: str = ""
    synthesis: dict[str, Any] = field(default_factory=dict)
    description: str = ""
    sensing: sensing.SensingConfig = sensing.IDEAL  # [sensing]
    actuation: actuation.ActuationConfig = actuation.IDEAL  # [actuation]
    mode_observation: ModeObservationConfig = EXACT  # [mode_observation]
    reference: Reference = Reference()  # [reference]: zero = regulation
    limits: Limits = NO_LIMITS  # [limits]
    #: [randomize] (or ``--randomize FILE``): distributions of the true plant per episode
    randomize: RandomizeSpec | None = None
    #: Set on a drawn true plant (model/randomize.py): the design system the law is built from
    design: MJSystem | None = None
    #: Set on a drawn true plant: the design and drawn values (``randomized`` of ``run --json``)
    randomized: dict | None = None
    #: ``[disturbance] plugin`` (and ``plugin_params``): a disturbance plug-in the scenario
    #: names, as (spec with its file resolved, params file or None); imported by the setup
    disturbance_plugin: tuple[str, Path | None] | None = None

    @property
    def sha256(self) -> str:
        """Hash of everything the plant depends on (scenario + mode table + MJCF text)."""
        h = hashlib.sha256(self.text.encode())
        h.update(self.mode_table_text.encode())
        if self.model_path is not None:
            h.update(self.model_path.read_bytes())
        return h.hexdigest()


def find(name_or_path: str | Path) -> Path:
    """A shipped scenario by name (``example2``) or any scenario file by path."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists() or "/" in str(name_or_path):
        if not p.exists():
            raise InputError(str(p), None, "scenario file not found")
        return p
    shipped = paths.SCENARIOS / f"{name_or_path}.toml"
    if not shipped.exists():
        names = ", ".join(sorted(q.stem for q in paths.SCENARIOS.glob("*.toml")))
        raise InputError(str(name_or_path), None, f"unknown scenario (shipped: {names})")
    return shipped


def load(name_or_path: str | Path = "example2") -> Scenario:
    path = find(name_or_path)
    src = str(path)
    text = path.read_text(encoding="utf-8", errors="replace")
    root = Table(load_toml(path), src)
    sc = root.table("scenario", required=True)
    name = sc.str("name", path.stem)
    if not name or any(c in name for c in '/\\\x00') or name in (".", "..") or len(name) > 100:
        raise sc.error("name", f"must be a file-name-safe label (1-100 characters, no / \\ or "
                       f"NUL; it names the run's files), got {name[:60]!r}")
    description = sc.str("description", "")
    backend = sc.str("backend", "mujoco", choices=BACKENDS)
    duration = sc.float("duration_s", 70.0, positive=True)
    dt = sc.float("physics_dt_s", 0.0005, positive=True)
    if dt > 0.01:
        raise sc.error("physics_dt_s", f"physics step {dt} s is too coarse (max 0.01 s)")
    if dt < MIN_PHYSICS_DT_S:
        raise sc.error("physics_dt_s", f"physics step {dt:g} s is too fine (min "
                       f"{MIN_PHYSICS_DT_S:g} s)")
    seed = sc.int("seed", 1, minimum=0)
    bound = sc.float("divergence_bound", 100.0, positive=True, max_abs=math.inf)
    ctrl = sc.str("controller", "")
    controller_path = _path(sc, "controller", path.parent) if ctrl else None
    model_path = mode_table_path = None
    mode_table_text = ""
    if backend == "mujoco":
        model_path = _path(sc, "model", path.parent)
        if not model_path.is_file():
            raise sc.error("model", f"MJCF file not found: {model_path}")
        mode_table_path = _path(sc, "mode_table", path.parent)
        if not mode_table_path.is_file():
            raise sc.error("mode_table", f"mode table not found: {mode_table_path}")
        system = load_arm_table(mode_table_path)
        check_mjcf(model_path)  # compiles and names shoulder / payload / shoulder_motor
        mode_table_text = mode_table_path.read_text(encoding="utf-8", errors="replace")
        if root.has("system"):
            raise root.error("system", "explicit [system] matrices need backend = \"ode\"")
    else:
        system = read_explicit_system(root.table("system", required=True))
    rho = sc.optional_float("torque_limit", positive=True)
    sc.done()
    if rho is not None:
        system = replace(system, torque_limit=rho)
    if root.has("rates"):  # scenario-level override of the mode table's rates
        rates, true = read_rates(root.table("rates"), system.s)
        system = replace(system, rates=rates, true_rates=true)
    if root.has("initial"):
        system = _override_initial(system, root.table("initial"))
    dist_table = root.table("disturbance")
    plugin = _disturbance_plugin(dist_table, path.parent)
    disturbances = read_disturbances(dist_table, d1_is_gravity=backend == "mujoco")
    synthesis = read_synthesis(root.table("synthesis"), system.s)
    sensing_cfg = read_sensing(root.table("sensing"))
    actuation_cfg = read_actuation(root.table("actuation"), dt)
    mode_obs = read_mode_observation(root.table("mode_observation"), system.s)
    reference = read_reference(root.table("reference"))
    limits = read_limits(root.table("limits"))
    if backend != "mujoco":
        _require_ideal_stages(root, sensing_cfg, actuation_cfg, mode_obs)
        for key, posed in (("reference", reference.posed), ("limits", limits.posed)):
            if posed:
                raise root.error(key, "tracking and joint limits run on the MuJoCo arm only "
                                 "(backend = \"mujoco\")")
    randomize = read_table(root.table("randomize"))
    root.done()
    sc = Scenario(
        name=name, path=path, text=text, backend=backend, system=system,
        disturbances=disturbances, duration_s=duration, physics_dt_s=dt, seed=seed,
        divergence_bound=bound, controller_path=controller_path, model_path=model_path,
        mode_table_path=mode_table_path, mode_table_text=mode_table_text, synthesis=synthesis,
        description=description, sensing=sensing_cfg, actuation=actuation_cfg,
        mode_observation=mode_obs, reference=reference, limits=limits, randomize=randomize,
        disturbance_plugin=plugin,
    )
    return with_randomize(sc, randomize)


def with_randomize(sc: Scenario, spec: RandomizeSpec | None) -> Scenario:
    """``sc`` with the randomisation ``spec`` (None: none), checked by one draw from the
    scenario's seed (InputError naming the file and field when it cannot be drawn)."""
    from arm_testbed.model import randomize

    if spec is not None:
        randomize.draw(spec, sc, sc.seed)
    return replace(sc, randomize=spec)


def _disturbance_plugin(t: Table, base: Path) -> tuple[str, Path | None] | None:
    """``plugin = "file.py:Class"`` (a file relative to the scenario's folder, or
    ``package.module:Class``) and optional ``plugin_params = "FILE"`` of ``[disturbance]``;
    only read here: the code is imported when the run's setup is resolved."""
    if not t.has("plugin"):
        if t.has("plugin_params"):
            raise t.error("plugin_params", "needs plugin = \"file.py:ClassName\"")
        return None
    from arm_testbed.control.plugin import _SPEC, is_plugin_spec

    spec = t.str("plugin")
    m = _SPEC.match(spec)
    if m is None or not is_plugin_spec(spec):
        raise t.error("plugin", f"not a plug-in spec (path/to/file.py:ClassName or "
                      f"package.module:ClassName): {spec[:80]!r}")
    if m.group("target").endswith(".py"):
        target = paths.resolve(m.group("target"), base)
        spec = f"{target}:{m.group('cls')}"
    params = _path(t, "plugin_params", base) if t.has("plugin_params") else None
    return spec, params


def _require_ideal_stages(root: Table, sensing_cfg, actuation_cfg, mode_obs) -> None:
    """The ODE reference loop has ideal physical stages only: refuse any other."""
    for key, cfg, ideal in (("sensing", sensing_cfg, sensing.IDEAL),
                            ("actuation", actuation_cfg, actuation.IDEAL),
                            ("mode_observation", mode_obs, EXACT)):
        if cfg != ideal:
            raise root.error(key, "the physical stages run on the MuJoCo arm only "
                             "(backend = \"mujoco\")")


def _path(t: Table, key: str, base: Path) -> Path:
    """A file named by string ``key``, resolved like every data-file path (paths.resolve)."""
    text = t.str(key)
    if "\x00" in text:
        raise t.error(key, "a path cannot contain a NUL character")
    try:
        p = paths.resolve(text, base)
        p.exists()
    except (OSError, ValueError) as exc:
        raise t.error(key, f"not a usable path ({exc})") from None
    return p


def _override_initial(system: MJSystem, t: Table) -> MJSystem:
    x0 = t.array("x", (system.n,), system.x0.tolist())
    omega0 = t.array("omega", (system.r,), system.omega0.tolist())
    mode = t.int("mode", system.initial_mode + 1, minimum=1)
    if mode > system.s:
        raise t.error("mode", f"initial mode {mode} but only {system.s} modes")
    t.done()
    return replace(system, x0=np.asarray(x0), omega0=np.asarray(omega0), initial_mode=mode - 1)


#: Longest delay line accepted (control ticks): 10 s at 1 kHz.
MAX_DELAY_TICKS = 10_000


def _delay_ticks(t: Table, name: str) -> int:
    n = t.int(name, 0, minimum=0)
    if n > MAX_DELAY_TICKS:
        raise t.error(name, f"must be <= {MAX_DELAY_TICKS} control ticks, got {n}")
    return n


def read_sensing(t: Table) -> sensing.SensingConfig:
    """``[sensing]``: encoder, noise, velocity estimate, measurement delay (all default ideal)."""
    counts = t.int("counts_per_rev", 0, minimum=0)
    pos_std = t.float("pos_noise_std_rad", 0.0, nonnegative=True)
    vel_std = t.float("vel_noise_std_rad_s", 0.0, nonnegative=True)
    from_encoder = t.bool("velocity_from_encoder", False)
    tau = t.float("vel_filter_tau_s", 0.0, nonnegative=True)
    delay = _delay_ticks(t, "delay_ticks")
    pos_sig = read_signal(t, "pos_noise") if t.has("pos_noise") else None
    vel_sig = read_signal(t, "vel_noise") if t.has("vel_noise") else None
    t.done()
    if pos_sig is not None and pos_std > 0:
        raise t.error("pos_noise", "give the angle's noise once: pos_noise or pos_noise_std_rad")
    if vel_sig is not None and vel_std > 0:
        raise t.error("vel_noise", "give the velocity's noise once: vel_noise or "
                      "vel_noise_std_rad_s")
    if vel_sig is not None and from_encoder:
        raise t.error("vel_noise", "a tachometer's noise; with velocity_from_encoder the "
                      "velocity's noise is the differentiated angle's (remove it)")
    if from_encoder and vel_std > 0:
        raise t.error("vel_noise_std_rad_s", "a tachometer's noise; with velocity_from_encoder "
                      "the velocity's noise is the differentiated angle's (set it to 0)")
    if not from_encoder and tau > 0:
        raise t.error("vel_filter_tau_s", "filters the encoder's finite difference: needs "
                      "velocity_from_encoder = true")
    return sensing.SensingConfig(counts_per_rev=counts, pos_noise_std_rad=pos_std,
                                 vel_noise_std_rad_s=vel_std,
                                 velocity_from_encoder=from_encoder, vel_filter_tau_s=tau,
                                 delay_ticks=delay, pos_noise=pos_sig, vel_noise=vel_sig)


def read_actuation(t: Table, physics_dt_s: float) -> actuation.ActuationConfig:
    """``[actuation]``: computation delay (ticks), motor time constant (s), Coulomb friction (N·m)."""
    delay = _delay_ticks(t, "computation_delay_ticks")
    tau = t.float("time_constant_s", 0.0, nonnegative=True)
    friction = t.float("coulomb_friction_Nm", 0.0, nonnegative=True)
    t.done()
    if 0 < tau < physics_dt_s:
        raise t.error("time_constant_s", f"{tau} s is shorter than the physics step "
                      f"{physics_dt_s} s (use 0 for an ideal motor)")
    return actuation.ActuationConfig(computation_delay_ticks=delay, time_constant_s=tau,
                                     coulomb_friction_Nm=friction)


def read_mode_observation(t: Table, s: int) -> ModeObservationConfig:
    """``[mode_observation]``: ``exact``, ``delayed`` (delay_s, delay_distribution) or
    ``hidden`` (confusion P(σ = j | r = i), s×s; observation_period_s)."""
    kind = t.str("kind", "exact", choices=KINDS)
    used = {"delayed": ("delay_s", "delay_distribution"),
            "hidden": ("confusion", "observation_period_s")}.get(kind, ())
    for key in ("delay_s", "delay_distribution", "confusion", "observation_period_s"):
        if t.has(key) and key not in used:
            raise t.error(key, f"not used with kind = {kind!r}")
    delay = t.float("delay_s", 0.0, nonnegative=True)
    dist = t.str("delay_distribution", "fixed", choices=DELAY_DISTRIBUTIONS)
    period = t.float("observation_period_s", 0.1, positive=True)
    confusion: tuple[tuple[float, ...], ...] = ()
    if kind == "hidden":
        P = t.array("confusion", (s, s))
        if np.any(P < 0) or np.any(P > 1):
            raise t.error("confusion", "probabilities must lie in [0, 1]")
        sums = P.sum(axis=1)
        bad = np.flatnonzero(np.abs(sums - 1.0) > 1e-6)
        if bad.size:
            raise t.error("confusion", f"row {int(bad[0]) + 1} sums to {sums[bad[0]]:g}, "
                          "not 1 (rows are P(sigma = j | r = i))")
        confusion = tuple(tuple(float(v) for v in row) for row in P)
    t.done()
    return ModeObservationConfig(kind=kind, delay_s=delay, delay_distribution=dist,
                                 confusion=confusion, observation_period_s=period)
