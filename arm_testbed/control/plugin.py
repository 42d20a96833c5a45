"""Controller plug-ins: a user's class satisfying :class:`arm_testbed.control.protocol.Controller`,
named on the command line (or in an API call), never in a data file that is merely read.

Spec forms (``--controller``):

- ``path/to/file.py:ClassName`` — the file is imported as a fresh module;
- ``package.module:ClassName`` — imported with :func:`importlib.import_module`;
- a plug-in TOML file with a ``[plugin]`` table (``class = "package.module:ClassName"``) and a
  ``[params]`` table: how the shipped baselines (controllers/adrc.toml, controllers/smc.toml) are
  named. Only a module path (never a file path) is accepted there, and it is imported only
  because the user named the TOML on the command line.

Constructor arguments come from the ``[params]`` table of an optional TOML file
(``--controller-params FILE``; for a plug-in TOML, its own table, which the flag replaces).
Every instance is built fresh per episode from a :class:`PluginSpec` (picklable data: the spec,
the file's SHA-256, the arguments), so worker processes rebuild it by importing the same file,
and a file that changed while a run was going is refused.

The scenario reaches an instance through the episode, not the constructor: ``step`` gets the
reference, and an instance with a ``limits`` attribute is given the scenario's joint limits
before each ``reset`` (:func:`arm_testbed.control.protocol.give_limits`).

Where a hash is expected (a worker rebuilding a spec, ``replay --verify`` against the log's
record), the file's bytes are read once, hashed, and the module is executed from those same
bytes (``compile`` + ``exec`` into a fresh module): a file that differs is refused
(:class:`PluginChanged`) before any of its code runs, and there is no window between the check
and the load.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import json
import math
import re
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from arm_testbed.errors import InputError

#: ``kind`` of a plug-in run in logs and JSON (the built-in law's kinds: control.params.KINDS).
PLUGIN_KIND = "plugin"
_SPEC = re.compile(r"^(?P<target>.+?):(?P<cls>[A-Za-z_][A-Za-z0-9_]*)$")
_MODULE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")
#: Loaded classes of this process, keyed by (target, class name, SHA-256 of the file).
_CLASSES: dict[tuple[str, str, str], type] = {}


def is_plugin_spec(text: str | Path) -> bool:
    """True for ``file.py:Class`` or ``package.module:Class`` (a controller TOML has no colon)."""
    m = _SPEC.match(str(text))
    if m is None:
        return False
    target = m.group("target")
    return target.endswith(".py") or bool(_MODULE.match(target))


def is_plugin_toml(path: Path) -> bool:
    """True for a TOML file with a top-level ``[plugin]`` table."""
    try:
        return isinstance(tomllib.loads(Path(path).read_text(encoding="utf-8")).get("plugin"), dict)
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False  # the built-in reader reports what is wrong with it


class PluginChanged(InputError):
    """The plug-in's file is not the expected one (its SHA-256 differs); nothing was imported."""

    def __init__(self, source: str, found_sha: str, expected_sha: str, problem: str) -> None:
        self.found_sha, self.expected_sha = found_sha, expected_sha
        super().__init__(source, None, problem)


@dataclass(frozen=True)
class PluginSpec:
    """A plug-in controller, as data. Attribute names shared with ``ControllerParams`` (``kind``,
    ``period_s``, ``path``, ``text``, ``gamma``) are what the commands read from either.

    ``period_s`` is read from a first instance when the spec is loaded (s); ``sha256`` is the
    hex SHA-256 of the file that defines the class."""

    spec: str  # as the user gave it (or the [plugin] class of a plug-in TOML)
    target: str  # the .py file (absolute) or the module name
    class_name: str
    source_path: Path | None
    sha256: str
    period_s: float
    kwargs: dict[str, Any] = field(default_factory=dict)
    params_path: Path | None = None  # the TOML holding [params], if any
    params_text: str = ""
    instance: Any = field(default=None, compare=False, repr=False)  # API: a ready object

    kind = PLUGIN_KIND
    #: A Python law (:class:`arm_testbed.control.protocol.LawSettings`): run episode by
    #: episode, no certificate.
    is_plugin = True
    gamma = None  # no design γ: the sweep's L2 estimate has nothing to be compared with

    @property
    def provenance(self) -> dict:
        return {}

    @property
    def path(self) -> Path:
        """What names the run's files: the params TOML, else the class's file."""
        if self.params_path is not None:
            return self.params_path
        return self.source_path or Path(self.target)

    @property
    def text(self) -> str:
        return self.params_text

    @property
    def label(self) -> str:
        return self.spec if not self.params_path else f"{self.spec} [{self.params_path}]"

    def record(self) -> dict:
        """The JSON-serialisable description logged with a run (replay --verify reads it)."""
        return {"spec": self.spec, "target": self.target, "class": self.class_name,
                "source_path": str(self.source_path) if self.source_path else None,
                "sha256": self.sha256, "params_path": str(self.params_path) if self.params_path
                else None, "params_toml": self.params_text, "kwargs": self.kwargs,
                "period_s": self.period_s}

    def make(self):
        """A fresh controller for one episode (the API's ready object, when one was given)."""
        if self.instance is not None:
            return self.instance
        cls = _load_class(self.spec, self.target, self.class_name, expect_sha=self.sha256)[0]
        return construct(cls, self.kwargs, self)


def parse_spec(spec: str, flag: str, what: str) -> tuple[str, str]:
    """(target, class name) of ``path/to/file.py:ClassName`` or ``package.module:ClassName``,
    a file's target resolved to an absolute path; InputError naming ``flag`` for a string that
    is no plug-in spec, or the file for a ``what`` file (controller, disturbance) not found."""
    m = _SPEC.match(spec)
    if m is None or not is_plugin_spec(spec):
        raise InputError(flag, None, f"not a plug-in spec (path/to/file.py:ClassName or "
                         f"package.module:ClassName): {spec!r}")
    target, class_name = m.group("target"), m.group("cls")
    if target.endswith(".py"):
        p = Path(target).expanduser()
        if not p.is_file():
            raise InputError(target, None, f"{what} file not found")
        target = str(p.resolve())
    return target, class_name


def load_plugin(spec: str, params_file: Path | None = None, *, physics_dt_s: float | None = None,
                kwargs: dict | None = None, expect_sha: str | None = None,
                params_path: Path | None = None) -> PluginSpec:
    """Load and check a plug-in: importable, has the class, the class builds with the
    ``[params]`` arguments, has ``reset``/``step`` and a valid ``period_s``. Any problem is an
    :class:`InputError` (one line, exit 2) naming the file. ``expect_sha``: the SHA-256 the
    file must have (checked on the bytes that are then executed: :class:`PluginChanged`
    before any import). ``params_path``: the file the ``kwargs`` came from, named by an error
    in the constructor (a plug-in TOML's ``[params]``)."""
    spec = str(spec)
    target, class_name = parse_spec(spec, "--controller", "controller")
    cls, source, sha = _load_class(spec, target, class_name, expect_sha=expect_sha)
    params_text = ""
    if kwargs is None:
        kwargs, params_text = ({}, "") if params_file is None else read_params(params_file)
    where = params_file if params_file is not None else params_path  # what an error names
    probe = PluginSpec(spec, target, class_name, source, sha, math.nan, dict(kwargs),
                       Path(where) if where else None, params_text)
    obj = construct(cls, kwargs, probe)
    period = check_controller(obj, str(source or target), physics_dt_s)
    return PluginSpec(spec, target, class_name, source, sha, period, dict(kwargs),
                      Path(params_file) if params_file else None, params_text)


def plugin_toml_class(path: Path) -> str:
    """The ``[plugin] class`` a plug-in TOML names (checked; nothing imported)."""
    path = Path(path)
    data = _read_toml(path)
    table = data.get("plugin")
    unknown = sorted(set(table) - {"class", "description"})
    if unknown:
        raise InputError(str(path), f"plugin.{unknown[0]}", "unknown key (known: class, "
                         "description)")
    spec = table.get("class")
    if not isinstance(spec, str) or not _SPEC.match(spec) or spec.split(":")[0].endswith(".py") \
            or not is_plugin_spec(spec):
        raise InputError(str(path), "plugin.class", "must be \"package.module:ClassName\" (a file "
                         "path is not imported from a data file; give it with --controller)")
    return spec


def load_plugin_toml(path: Path, params_file: Path | None = None, *,
                     physics_dt_s: float | None = None) -> PluginSpec:
    """A plug-in TOML: ``[plugin] class = "package.module:ClassName"`` and its ``[params]``."""
    path = Path(path)
    spec = plugin_toml_class(path)
    if params_file is not None:
        return load_plugin(spec, params_file, physics_dt_s=physics_dt_s)
    kwargs, text = read_params(path)
    out = load_plugin(spec, None, physics_dt_s=physics_dt_s, kwargs=kwargs, params_path=path)
    return PluginSpec(out.spec, out.target, out.class_name, out.source_path, out.sha256,
                      out.period_s, out.kwargs, path, text)


def from_instance(obj, physics_dt_s: float | None = None) -> PluginSpec:
    """A spec wrapping a ready controller object (the Python API): its class's module and file
    are recorded, and the object itself is used for the episode (``reset`` starts each one)."""
    cls = type(obj)
    src = getattr(sys.modules.get(cls.__module__), "__file__", None)
    source = Path(src).resolve() if src else None
    sha = _sha256(source) if source and source.is_file() else ""
    period = check_controller(obj, str(source or cls.__module__), physics_dt_s)
    return PluginSpec(f"{cls.__module__}:{cls.__qualname__}", cls.__module__, cls.__qualname__,
                      source, sha, period, {}, None, "", instance=obj)


def settings_params(sc, period_s: float | None = None):
    """The ControllerParams a plug-in episode runs under: the scenario's controller file (the
    kernel's argument bundles, the recorder's column shapes), with the plug-in's period."""
    import dataclasses

    from arm_testbed.control.params import load_controller

    if sc.controller_path is None:
        raise InputError(str(sc.path), "scenario.controller", "a plug-in episode takes its "
                         "settings from the scenario's controller file; the scenario has none")
    params = load_controller(Path(sc.controller_path), sc.system, sc.physics_dt_s)
    return params if period_s is None else dataclasses.replace(params, period_s=float(period_s))


def episode_arguments(sc, controller):
    """(params, controller object) for :func:`arm_testbed.sim.episode.run_episode`: the
    scenario's controller file gives the episode's settings (the kernel's argument bundles),
    the plug-in the law — a fresh instance of a PluginSpec, or a ready object as it is."""
    params = settings_params(sc)
    if isinstance(controller, PluginSpec):
        return params, controller.make()
    check_controller(controller, type(controller).__name__, sc.physics_dt_s)
    return params, controller


def spec_blob(spec, what: str) -> bytes:
    """A plug-in spec (a :class:`PluginSpec`, or a disturbance's spec with the same fields) as
    content for a worker without this filesystem (a sweep's work unit): the spec, the
    arguments, and for a file plug-in the file's bytes (hex) and SHA-256; a ready object: its
    name only (:func:`unpack_blob` refuses it). ``what`` names it in the error ("controller")."""
    if spec.instance is not None:
        return json.dumps({"instance": spec.spec}).encode()
    source = None
    if spec.target.endswith(".py"):
        data = Path(spec.target).read_bytes()
        if hashlib.sha256(data).hexdigest() != spec.sha256:
            raise InputError(spec.target, None, f"the {what} file changed since it was loaded")
        source = data.hex()
    return json.dumps({"spec": spec.spec, "target": spec.target, "class": spec.class_name,
                       "kwargs": spec.kwargs, "sha256": spec.sha256, "source": source,
                       "params_path": str(spec.params_path) if spec.params_path else None,
                       "params_text": spec.params_text}, sort_keys=True).encode()


def unpack_blob(blob: bytes, folder: Path, what: str, flag: str) -> tuple[dict, str]:
    """(the fields of :func:`spec_blob`'s bytes, the target to import): a file plug-in is
    written into ``folder`` first (the caller imports it with the SHA-256 checked on those
    bytes). A ready object is refused, naming ``flag`` (e.g. "file.py:ClassName")."""
    d = json.loads(blob.decode())
    if "instance" in d:
        raise InputError(d["instance"], None, f"a ready {what} object cannot run in another "
                         f"process; name it as a plug-in ({flag})")
    target = d["target"]
    if d["source"] is not None:
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / Path(target).name
        path.write_bytes(bytes.fromhex(d["source"]))
        target = str(path)
    return d, target


def to_blob(spec: PluginSpec) -> bytes:
    """The controller plug-in as content for a worker (:func:`spec_blob`)."""
    return spec_blob(spec, "controller")


def from_blob(blob: bytes, folder: Path, physics_dt_s: float | None = None) -> PluginSpec:
    """The PluginSpec a worker rebuilds from :func:`to_blob`'s bytes (a file plug-in is written
    into ``folder`` and imported from there; its SHA-256 must match)."""
    d, target = unpack_blob(blob, folder, "controller", "file.py:ClassName")
    out = load_plugin(f"{target}:{d['class']}", physics_dt_s=physics_dt_s, kwargs=d["kwargs"],
                      expect_sha=d["sha256"] or None)  # checked before its code runs
    return PluginSpec(d["spec"], out.target, out.class_name, out.source_path, out.sha256,
                      out.period_s, out.kwargs,
                      Path(d["params_path"]) if d["params_path"] else None, d["params_text"])


def read_params(path: Path) -> tuple[dict, str]:
    """The ``[params]`` table of a TOML file (constructor keyword arguments) and the file text."""
    path = Path(path)
    data = _read_toml(path)
    params = data.get("params", {})
    if not isinstance(params, dict):
        raise InputError(str(path), "params", "must be a table of constructor arguments")
    return dict(params), path.read_text(encoding="utf-8")


def check_controller(obj, where: str, physics_dt_s: float | None) -> float:
    """``period_s`` (s) of a controller object, after checking the protocol's shape."""
    for name in ("reset", "step"):
        if not callable(getattr(obj, name, None)):
            raise InputError(where, name, f"{type(obj).__name__} has no method {name}() (the "
                             "controller protocol: period_s, reset(x0, mode), step(t, x, mode[, ref]))")
    period = getattr(obj, "period_s", None)
    if isinstance(period, bool) or not isinstance(period, int | float) or not math.isfinite(period) \
            or period <= 0:
        raise InputError(where, "period_s", f"must be a positive number of seconds, got {period!r}")
    period = float(period)
    if physics_dt_s is not None:
        spt = round(period / physics_dt_s)
        if spt < 1 or abs(spt * physics_dt_s - period) > 1e-9 * period:
            raise InputError(where, "period_s", f"control period {period} s is not an integer "
                             f"multiple of the physics step {physics_dt_s} s")
    return period


# -- internals -----------------------------------------------------------------------------------
def _read_toml(path: Path) -> dict:
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(str(path), None, "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(str(path), None, f"cannot read ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(str(path), None, f"not valid TOML ({exc})") from None


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _load_class(spec: str, target: str, class_name: str, expect_sha: str | None = None
                ) -> tuple[type, Path | None, str]:
    if target.endswith(".py"):
        source = Path(target)
        try:
            data = source.read_bytes()  # hashed, then executed: the same bytes
        except OSError as exc:
            raise InputError(target, None, f"cannot read the controller file ({exc})") from None
        sha = hashlib.sha256(data).hexdigest()
        _require_sha(target, sha, expect_sha)
        key = (target, class_name, sha)
        if key not in _CLASSES:
            module = _import_file(source, sha, data)
            _CLASSES[key] = _class_of(module, class_name, target)
        return _CLASSES[key], source, sha
    module = sys.modules.get(target)
    if module is None and expect_sha:
        module = _import_module_checked(target, expect_sha)
    if module is None:
        try:
            module = importlib.import_module(target)
        except Exception as exc:  # noqa: BLE001 - any import failure is the user's file: one line
            raise InputError(target, None, f"cannot import module ({_describe(exc)})") from None
    src = getattr(module, "__file__", None)
    source = Path(src).resolve() if src else None
    sha = _sha256(source) if source and source.is_file() else ""
    if sha:
        _require_sha(str(source), sha, expect_sha)
    cls = _class_of(module, class_name, str(source or target))
    return cls, source, sha


def _require_sha(where: str, sha: str, expect_sha: str | None) -> None:
    if expect_sha and sha != expect_sha:
        raise PluginChanged(where, sha, expect_sha, f"SHA-256 {sha[:16]}… differs from the "
                            f"expected {expect_sha[:16]}… (the controller file changed since it "
                            "was loaded or recorded); not imported")


def _import_module_checked(target: str, expect_sha: str):
    """``package.module`` executed from the bytes whose SHA-256 was checked (None when its
    source is not a plain .py file: then it is imported as usual and its file hashed)."""
    try:
        found = importlib.util.find_spec(target)  # may import the parent packages
    except Exception as exc:  # noqa: BLE001 - the user's package: one line
        raise InputError(target, None, f"cannot import module ({_describe(exc)})") from None
    if found is None:
        raise InputError(target, None, "cannot import module (no such module)")
    origin = found.origin
    if not found.has_location or not origin or not origin.endswith(".py"):
        return None
    try:
        data = Path(origin).read_bytes()
    except OSError:
        return None
    _require_sha(str(Path(origin).resolve()), hashlib.sha256(data).hexdigest(), expect_sha)
    module = importlib.util.module_from_spec(found)
    sys.modules[target] = module
    try:
        exec(compile(data, origin, "exec", dont_inherit=True), module.__dict__)  # noqa: S102
    except Exception as exc:  # noqa: BLE001 - the user's module failed: one line
        del sys.modules[target]
        raise InputError(origin, None, f"cannot import ({_describe(exc)})") from None
    parent, _, child = target.rpartition(".")
    if parent and parent in sys.modules:
        setattr(sys.modules[parent], child, module)
    return module


def _import_file(path: Path, sha: str, data: bytes):
    """The file as a fresh module, executed from ``data`` (the bytes that were hashed)."""
    name = f"arm_testbed_plugin_{path.stem}_{sha[:12]}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise InputError(str(path), None, "cannot import this file as a Python module")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses and pickling look the module up by name
    try:
        exec(compile(data, str(path), "exec", dont_inherit=True), module.__dict__)  # noqa: S102
    except Exception as exc:  # noqa: BLE001 - the user's file failed to import: one line
        del sys.modules[name]
        raise InputError(str(path), None, f"cannot import ({_describe(exc)})") from None
    return module


def _class_of(module, class_name: str, where: str) -> type:
    cls = getattr(module, class_name, None)
    if cls is None:
        raise InputError(where, class_name, "no such class in the controller file")
    if not isinstance(cls, type):
        raise InputError(where, class_name, f"is a {type(cls).__name__}, not a class")
    return cls


def construct(cls: type, kwargs: dict, spec) -> object:
    """``cls(**kwargs)`` for a plug-in ``spec`` (a controller's PluginSpec or a disturbance's
    DisturbanceSpec: its ``params_path``, ``source_path``, ``target``, ``class_name``); a
    constructor that raises is one InputError naming the params file (or the class)."""
    where = str(spec.params_path or spec.source_path or spec.target)
    try:
        return cls(**kwargs)
    except Exception as exc:  # noqa: BLE001 - the user's constructor: one line naming it
        key = "params" if spec.params_path else spec.class_name
        raise InputError(where, key, f"{spec.class_name}(**params) failed ({_describe(exc)})"
                         ) from None


def _describe(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    if len(text) > 200:
        text = text[:197] + "..."
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
