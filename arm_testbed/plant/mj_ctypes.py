"""libmujoco's stepping functions for compiled code: the ``libmujoco.so.*`` that the mujoco
Python bindings loaded, loaded into LLVM's symbol table and declared to numba as external
functions (``mj_step``, ``mj_step1``, ``mj_step2`` taking the ``mjModel*`` and ``mjData*``
addresses of the Python bindings' ``MjModel._address`` / ``MjData._address``). Compiled code that
calls them is cacheable (the symbols are resolved by name when the cache is loaded) and runs
without the GIL.

The compiled code relies on libmujoco's C ABI, not on the bindings: the three functions'
signature ``void f(const mjModel*, mjData*)``, the global ``void (*mju_user_warning)(const
char*)``, and the struct layout the bindings' arrays are views of (the bindings and the library
must be the same build). Before anything is declared, :func:`check_library` checks the library
actually loaded against that: its version (``mj_versionString``) equals the bindings' and the
header they were compiled with (``mujoco.mjVERSION_HEADER``), it lies in the supported range
(:data:`SUPPORTED`, the range of ``pyproject.toml``), it has the symbols, and it reads the
bindings' ``mjModel`` as they do (``mj_sizeModel`` through the library equals the bindings'). A
mismatch raises :class:`~arm_testbed.errors.InputError` (one line naming the library; the CLI
exits 2) instead of letting compiled code step a struct it misreads.

MuJoCo reports warnings (bad qpos/qvel/qacc/ctrl) through ``d.warning[i].number`` counters,
which the episode kernel reads; the text callback is replaced by a silent one so that nothing is
printed on stdout or appended to MUJOCO_LOG.TXT (the kernel builds the message from the
counters with ``mju_warningText``).
"""

from __future__ import annotations

import ctypes
import glob
import os
import re
from dataclasses import dataclass
from pathlib import Path

import llvmlite.binding as llvm
import mujoco
from numba import types

from arm_testbed.errors import InputError

#: The MuJoCo versions whose C ABI the compiled code was checked against: [lowest, first excluded).
SUPPORTED = ((3, 3, 7), (5, 0, 0))
#: The symbols the compiled code and this module use.
SYMBOLS = ("mj_step", "mj_step1", "mj_step2", "mj_version", "mj_versionString", "mj_sizeModel",
           "mju_user_warning")
_REINSTALL = "reinstall the environment (uv sync --locked)"


@dataclass(frozen=True)
class Library:
    """The checked libmujoco: its file, its version string, and the ctypes handle."""

    path: str
    version: str
    lib: ctypes.CDLL


def parse_version(text: str) -> tuple[int, ...] | None:
    """``"4.0.1"`` -> (4, 0, 1); None for a string that is not a MuJoCo release number."""
    m = re.fullmatch(r"(\d+)\.(\d+)\.(\d+)", text.strip())
    return tuple(int(g) for g in m.groups()) if m else None


def loaded_paths() -> list[str]:
    """The ``libmujoco`` files mapped into this process (Linux: /proc/self/maps), i.e. the one the
    bindings loaded when ``mujoco`` was imported; empty where the maps cannot be read."""
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return []
    fields = (line.split(None, 5) for line in maps.splitlines())
    return sorted({f[5] for f in fields if len(f) == 6 and os.path.basename(f[5]).startswith("libmujoco")})


def library_path() -> str:
    """The bindings' libmujoco: the one mapped into the process, else the one file of the
    package directory named for the bindings' version."""
    mapped = loaded_paths()
    if len(mapped) == 1:
        return mapped[0]
    pkg = os.path.dirname(mujoco.__file__)
    if len(mapped) > 1:
        raise InputError(pkg, None, f"more than one libmujoco is loaded ({', '.join(mapped)}); {_REINSTALL}")
    own = os.path.join(pkg, f"libmujoco.so.{mujoco.__version__}")
    if os.path.exists(own):
        return own
    files = sorted(glob.glob(os.path.join(pkg, "libmujoco.so*")))
    if len(files) != 1:
        raise InputError(pkg, None, f"no single libmujoco for the mujoco {mujoco.__version__} bindings "
                         f"(found {len(files)}); {_REINSTALL}")
    return files[0]


def check_library(path: str, bindings_version: str, header_version: int,
                  model: mujoco.MjModel | None = None) -> Library:
    """Load ``path`` with ctypes and check it is a libmujoco the compiled code can call with the
    bindings' structs: version ``bindings_version`` (the bindings' ``mujoco.__version__``),
    compiled from the header the bindings were (``header_version``, ``mujoco.mjVERSION_HEADER``),
    inside :data:`SUPPORTED`, with every symbol of :data:`SYMBOLS`; with ``model``, also that the
    library reads the bindings' mjModel as they do. Raises InputError naming ``path``."""
    try:
        lib = ctypes.CDLL(path)
    except OSError as exc:
        raise InputError(path, None, f"cannot be loaded as libmujoco ({exc}); {_REINSTALL}") from None
    absent = [s for s in SYMBOLS if not hasattr(lib, s)]
    if absent:
        raise InputError(path, None, f"is not a libmujoco the testbed can call: no {', '.join(absent)}")
    lib.mj_versionString.restype = ctypes.c_char_p
    lib.mj_versionString.argtypes = []
    lib.mj_version.restype = ctypes.c_int
    lib.mj_version.argtypes = []
    version = lib.mj_versionString().decode("ascii", "replace")
    number = lib.mj_version()
    parsed = parse_version(version)
    lo, hi = SUPPORTED
    span = f">={'.'.join(map(str, lo))},<{'.'.join(map(str, hi))}"
    if parsed is None or not lo <= parsed < hi:
        raise InputError(path, None, f"libmujoco {version} is outside the MuJoCo versions the compiled "
                         f"kernel supports ({span}); install one: uv sync --locked")
    if version != bindings_version.split("+")[0] or number != header_version:
        raise InputError(path, None, f"libmujoco {version} (mj_version {number}) does not match the mujoco "
                         f"bindings {bindings_version} (header {header_version}): the compiled kernel would "
                         f"misread their structs; {_REINSTALL}")
    if model is not None:
        lib.mj_sizeModel.restype = ctypes.c_int
        lib.mj_sizeModel.argtypes = [ctypes.c_void_p]
        seen, want = lib.mj_sizeModel(model._address), mujoco.mj_sizeModel(model)
        if seen != want:
            raise InputError(path, None, f"libmujoco {version} reads the bindings' mjModel differently "
                             f"(mj_sizeModel {seen} != {want}); {_REINSTALL}")
    return Library(path, version, lib)


_PATH = library_path()
LIBRARY = check_library(_PATH, mujoco.__version__, int(mujoco.mjVERSION_HEADER),
                        mujoco.MjModel.from_xml_string("<mujoco><worldbody><body><joint/><geom size='.1'/>"
                                                       "</body></worldbody></mujoco>"))
llvm.load_library_permanently(LIBRARY.path)
_lib = LIBRARY.lib

_SIG = types.void(types.intp, types.intp)  # (const mjModel* m, mjData* d)
#: mj_step(m, d): one full physics step.
mj_step = types.ExternalFunction("mj_step", _SIG)
#: mj_step1(m, d): position and velocity stages (kinematics, sensors) at the current state.
mj_step1 = types.ExternalFunction("mj_step1", _SIG)
#: mj_step2(m, d): actuation, acceleration, integration with the ctrl/qfrc_applied just written.
mj_step2 = types.ExternalFunction("mj_step2", _SIG)

_WARNING_CB = ctypes.CFUNCTYPE(None, ctypes.c_char_p)
_silent = _WARNING_CB(lambda msg: None)  # a ctypes callback takes the GIL itself


def silence_warnings() -> None:
    """Install the silent warning callback (process-wide, idempotent)."""
    ptr = ctypes.c_void_p.in_dll(_lib, "mju_user_warning")
    ptr.value = ctypes.cast(_silent, ctypes.c_void_p).value


def warning_text(d: mujoco.MjData) -> str | None:
    """The first MuJoCo warning counted in ``d`` since its last reset, as MuJoCo words it."""
    for i in range(len(d.warning)):
        w = d.warning[i]
        if w.number:
            return (f"MuJoCo warning: {mujoco.mju_warningText(i, int(w.lastinfo))} "
                    f"Time = {d.time:.4f}.")
    return None
