"""A sweep as content (:class:`SweepSpec`: everything its numbers depend on, as bytes), its
episode seeds and work units, and the setups rebuilt from a spec's content in this process
(shared by the units of one sweep, on any thread)."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
import tempfile
import threading
import tomllib
from collections import OrderedDict
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from arm_testbed.errors import InputError

#: Episodes per work unit of the episodes engine (ODE backend).
CHUNK = 4
#: Episodes per work unit of the batched engine (MuJoCo backend), stepped in lockstep: small
#: enough that 1000 episodes make 20 tasks for a cluster, large enough that the per-tick cost
#: of the lockstep loop is shared. Local and cluster sweeps use the same partition.
UNIT_EPISODES = 50
#: E‖x‖² is kept every GRID_TICKS control ticks (10 ms at T_c = 1 ms).
GRID_TICKS = 10
#: Zero-initial-state episodes run for the empirical L2 gain (the first ones of the sweep).
L2_EPISODES = 100


def episode_seed(seed: int, e: int) -> int:
    """Episode e's seed: SeedSequence(seed).spawn(n)[e], computed without spawning the others."""
    return int(np.random.SeedSequence(seed, spawn_key=(e,)).generate_state(1)[0])


def episode_seeds(seed: int, n: int) -> list[int]:
    """Independent per-episode seeds spawned from the sweep's seed."""
    return [int(c.generate_state(1)[0]) for c in np.random.SeedSequence(seed).spawn(n)]


@functools.lru_cache(maxsize=1)
def code_fingerprint() -> dict:
    """What the numbers depend on besides the spec: this package's source and the numerical
    libraries' versions. Workers of a cluster sweep must match the client's exactly."""
    import platform

    import mujoco
    import numba

    import arm_testbed  # its __version__ as set now (a worker may differ)

    pkg = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for f in sorted(pkg.rglob("*.py")):
        h.update(f.relative_to(pkg).as_posix().encode())
        h.update(f.read_bytes())
    return {"arm_testbed": arm_testbed.__version__, "source_sha256": h.hexdigest()[:16],
            "mujoco": mujoco.__version__, "numpy": np.__version__, "numba": numba.__version__,
            "python": platform.python_version()}


@dataclass(frozen=True)
class SweepSpec:
    """A sweep as content: a worker needs nothing else (no shared filesystem)."""

    scenario_file: str  # the scenario's path on the client (messages only)
    scenario_bytes: bytes
    refs: tuple[tuple[str, str, bytes], ...]  # (key, path as the scenario writes it, bytes)
    controller_name: str
    controller_bytes: bytes
    overrides: tuple[tuple[str, object], ...]
    episodes: int
    seed: int
    duration_s: float
    sample_rates: bool
    l2_episodes: int
    engine: str  # "batched" | "episodes"
    unit_episodes: int
    n_grid: int
    period_s: float  # control period T_c (s)
    design_gamma: float | None
    code: tuple[tuple[str, str], ...]  # code_fingerprint() of the client
    # a plug-in controller: its spec, arguments and file's bytes and SHA-256 as JSON
    # (arm_testbed.control.plugin.to_blob); controller_* then hold the scenario's controller
    # file, which gives the episode's settings
    plugin: bytes = b""
    # c_i of the certified ellipsoids ε(P1i, c_i) per mode (synthesis.ellipsoid.levels); None
    # without a certificate (a plug-in). inf: K_i = 0, the feedback never saturates
    certified_levels: tuple[float, ...] | None = None
    # the client's platform fields that can change a result (platform_fingerprint.RESULT_FIELDS:
    # machine, libc, python, numpy, numba, llvmlite, mujoco); a worker must match them
    platform: tuple[tuple[str, str], ...] = ()
    # ``--randomize FILE``'s distributions (model/randomize.py) as JSON; b"" without (a
    # scenario's own [randomize] travels in its text)
    randomize: bytes = b""
    # a disturbance plug-in (plant/disturbance_plugin.py ``to_blob``: spec, arguments, the
    # file's bytes and SHA-256) as JSON, shipped because the user named it; b"" without
    disturbance: bytes = b""

    @functools.cached_property
    def sha256(self) -> str:
        """The sweep's identity: equal specs give equal statistics (names the cluster tasks)."""
        h = hashlib.sha256()
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name in ("randomize", "disturbance") and not v:
                continue  # a sweep without randomisation or plug-in keeps its identity
            h.update(f.name.encode())
            if f.name == "refs":
                for key, ref, data in v:
                    h.update(f"{key}={ref}:{len(data)}".encode())
                    h.update(data)
            elif isinstance(v, bytes):
                h.update(len(v).to_bytes(8, "little"))
                h.update(v)
            else:
                h.update(json.dumps(v, sort_keys=True, default=repr).encode())
        return h.hexdigest()

    @property
    def n_units(self) -> int:
        return -(-self.episodes // self.unit_episodes)

    def unit_range(self, b: int) -> range:
        """Episode indices of work unit b."""
        a = b * self.unit_episodes
        return range(a, min(a + self.unit_episodes, self.episodes))


def make_spec(sc, params, overrides: dict, *, episodes: int, seed: int, duration_s: float,
              sample_rates: bool = False, l2_episodes: int = L2_EPISODES,
              engine: str = "batched", unit_episodes: int | None = None,
              disturbance=None) -> SweepSpec:
    """The content spec of a sweep of ``sc`` with ``params`` (as loaded by load_setup).
    ``disturbance``: a DisturbanceSpec (plant/disturbance_plugin.py), shipped as content.
    ``unit_episodes``: episodes per work unit (default: UNIT_EPISODES batched, CHUNK episodes);
    part of the sweep's identity, since the grid sums are added unit by unit."""
    if unit_episodes is None:
        unit_episodes = UNIT_EPISODES if engine == "batched" else CHUNK
    refs = []
    if sc.backend == "mujoco":
        written = tomllib.loads(sc.text)["scenario"]
        for key, path in (("model", sc.model_path), ("mode_table", sc.mode_table_path)):
            refs.append((key, str(written[key]), Path(path).read_bytes()))
    n_ticks = int(np.floor(duration_s / params.period_s + 1e-9))
    ctrl_file, blob = Path(params.path), b""
    if params.is_plugin:  # the plug-in travels as content; the settings file beside it
        from arm_testbed.control.plugin import settings_params, to_blob

        blob = to_blob(params)
        ctrl_file = Path(settings_params(sc).path)
    from arm_testbed.synthesis.ellipsoid import certificate

    cert = certificate(params, sc.system.torque_limit)
    rand = b""
    if getattr(sc, "randomize", None) is not None:  # shipped unless the text poses it as is
        from arm_testbed.model.config import Table
        from arm_testbed.model.randomize import read_table

        own = read_table(Table(tomllib.loads(sc.text).get("randomize", {}), str(sc.path)))
        if own is None or own.as_dict() != sc.randomize.as_dict():
            rand = json.dumps(sc.randomize.as_dict(), sort_keys=True).encode()
    dist = b""
    if disturbance is not None:
        from arm_testbed.plant.disturbance_plugin import to_blob as dist_blob

        dist = dist_blob(disturbance)
    return SweepSpec(randomize=rand, disturbance=dist,
        scenario_file=str(sc.path), scenario_bytes=sc.text.encode("utf-8"), refs=tuple(refs),
        controller_name=ctrl_file.name, controller_bytes=ctrl_file.read_bytes(),
        plugin=blob,
        overrides=tuple(sorted(overrides.items())), episodes=episodes, seed=seed,
        duration_s=float(duration_s), sample_rates=bool(sample_rates), l2_episodes=l2_episodes,
        engine=engine, unit_episodes=int(unit_episodes),
        n_grid=(n_ticks + GRID_TICKS - 1) // GRID_TICKS, period_s=params.period_s,
        design_gamma=params.gamma, code=tuple(sorted(code_fingerprint().items())),
        certified_levels=None if cert is None else tuple(float(c) for c in cert[1]),
        platform=tuple(sorted(result_platform().items())))


def result_platform() -> dict[str, str]:
    """This process's platform fields that can change a result (platform_fingerprint)."""
    from arm_testbed import platform_fingerprint as pf

    return pf.result_fields(pf.fingerprint())


def _literal(text: str, ref: str, src: str, key: str) -> str:
    """The TOML string literal that writes ``ref`` in the scenario text (it must be unique)."""
    hits = [lit for lit in (json.dumps(ref), f"'{ref}'") if text.count(lit) == 1]
    if len(hits) != 1 or sum(text.count(lit) for lit in (json.dumps(ref), f"'{ref}'")) != 1:
        raise InputError(src, f"scenario.{key}", f"the absolute path {ref!r} must appear exactly "
                         "once, as a plain string, for the file to be shipped to a worker")
    return hits[0]


def check_portable(spec: SweepSpec) -> None:
    """Raise InputError unless the spec can be rebuilt from its content alone on a worker."""
    text = spec.scenario_bytes.decode("utf-8", errors="replace")
    for key, ref, data in spec.refs:
        if Path(ref).is_absolute():
            _literal(text, ref, spec.scenario_file, key)
        if key == "model" and b"file=" in data:
            raise InputError(ref, "file", "the MJCF references other files (include, mesh, "
                             "texture): a cluster sweep ships only the MJCF itself")


#: Setups rebuilt from specs' content in this process: sha256 -> [temp dir, sc, params,
#: disturbance, users].
_BUILT: OrderedDict[str, list] = OrderedDict()
_BUILT_LOCK = threading.Lock()
#: Setups kept for later units (a worker may serve several sweeps); in-use ones are never removed.
KEEP_SETUPS = 4


@contextmanager
def setup_from_spec(spec: SweepSpec):
    """``with setup_from_spec(spec) as (sc, params)``: the scenario and controller rebuilt from
    the spec's bytes in a temporary folder (the plant reads the MJCF from it), shared by the
    units of the same sweep that run in this process, on any thread."""
    with built_from_spec(spec) as (sc, params, _):
        yield sc, params


@contextmanager
def built_from_spec(spec: SweepSpec):
    """``with built_from_spec(spec) as (sc, params, disturbance)``: :func:`setup_from_spec`'s
    setup and the disturbance plug-in rebuilt from the spec's bytes (None without one)."""
    key = spec.sha256
    with _BUILT_LOCK:
        entry = _BUILT.get(key)
        if entry is None:
            entry = _BUILT[key] = [*_build(spec), 0]
        _BUILT.move_to_end(key)
        entry[4] += 1
        for old in [k for k, e in _BUILT.items() if e[4] == 0][:max(0, len(_BUILT) - KEEP_SETUPS)]:
            _BUILT.pop(old)[0].cleanup()
    try:
        yield entry[1], entry[2], entry[3]
    finally:
        with _BUILT_LOCK:
            entry[4] -= 1


def _build(spec: SweepSpec):
    tmp = tempfile.TemporaryDirectory(prefix="arm-testbed-unit-")
    root = Path(tmp.name)
    text = spec.scenario_bytes.decode("utf-8", errors="replace")
    # relative paths keep their place next to the scenario (deep enough for any "../")
    rel = [os.path.normpath(ref) for _, ref, _ in spec.refs if not Path(ref).is_absolute()]
    scen_dir = root.joinpath("s", *(["s"] * max([0] + [Path(r).parts.count("..") for r in rel])))
    for i, (key, ref, data) in enumerate(spec.refs):
        if Path(ref).is_absolute():
            target = root / "abs" / f"{i}_{Path(ref).name}"
            text = text.replace(_literal(text, ref, spec.scenario_file, key), json.dumps(str(target)))
        else:
            target = Path(os.path.normpath(scen_dir / ref))
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
    scen = scen_dir / Path(spec.scenario_file).name
    if not scen.suffix:
        scen = scen.with_suffix(".toml")
    scen.parent.mkdir(parents=True, exist_ok=True)
    original = spec.scenario_bytes.decode("utf-8", errors="replace")
    scen.write_bytes(spec.scenario_bytes if text == original else text.encode())
    ctrl = root / "controller" / spec.controller_name
    ctrl.parent.mkdir(parents=True, exist_ok=True)
    ctrl.write_bytes(spec.controller_bytes)
    try:
        from arm_testbed.control.resolve import resolve_controller
        from arm_testbed.model import scenario

        sc = scenario.load(str(scen))
        if spec.randomize:  # --randomize FILE's distributions, as the client read them
            from arm_testbed.model.randomize import from_dict

            sc = scenario.with_randomize(sc, from_dict(json.loads(spec.randomize),
                                                       "--randomize"))
        params = resolve_controller(sc, ctrl, dict(spec.overrides))
        if spec.plugin:  # the plug-in rebuilt from its bytes, settings from ctrl
            from arm_testbed.control.plugin import from_blob

            sc = dataclasses.replace(sc, controller_path=ctrl)
            params = from_blob(spec.plugin, root / "plugin", sc.physics_dt_s)
        dist = None
        if spec.disturbance:  # the disturbance plug-in rebuilt from its bytes
            from arm_testbed.plant.disturbance_plugin import from_blob as dist_from_blob

            dist = dist_from_blob(spec.disturbance, root / "disturbance")
    except BaseException:
        tmp.cleanup()
        raise
    return tmp, dataclasses.replace(sc, text=original), params, dist


def episode_log_name(prefix: str, e: int) -> str:
    return f"{prefix}_ep{e:04d}"




def same_content(a, b) -> bool:
    """Whether two loaded objects (a Scenario and the one rebuilt from its spec) hold the same
    numbers and texts; file paths (which differ on a worker: ``*path`` fields and a system's
    ``source``, the file it was read from; ``disturbance_plugin``, a file named relative to the
    scenario, whose code travels as the spec's ``disturbance``) are not compared."""
    if isinstance(a, Path) or isinstance(b, Path):
        return True
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        return type(a) is type(b) and all(
            f.name.endswith("path") or f.name in ("source", "disturbance_plugin")
            or same_content(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()
    if isinstance(a, list | tuple):
        return (type(a) is type(b) and len(a) == len(b)
                and all(same_content(x, y) for x, y in zip(a, b, strict=True)))
    if isinstance(a, dict):
        return (isinstance(b, dict) and a.keys() == b.keys()
                and all(same_content(a[k], b[k]) for k in a))
    return type(a) is type(b) and (a == b or (a != a and b != b))
