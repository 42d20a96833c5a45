"""numba's cache load without its compiler's registries: a cached kernel is loaded in
milliseconds instead of after ≈ 1 s of numba set-up.

Before it loads a cached function, numba's ``Cache.load_overload`` calls
``target_context.refresh()``, which imports and installs every lowering and typing registry
(``numba.cpython.*``, ``numba.np.*``, the typed containers, jitclass: ≈ 1 s here, most of the
CLI's start-up). Only *compiling* needs them. A cached function is machine code linked by name
against LLVM's symbol table: numba's C helpers, the exceptions and the C math functions (added
when the target context is made, ``BaseContext.__init__`` and ``CPUContext.init``), the NRT's
functions (added by ``rtsys.initialize``, the first thing ``refresh`` does), and ours (libmujoco's,
``plant/mj_ctypes.py``, added when that module is imported, before any kernel is loaded).

:func:`install` replaces ``load_overload`` with one that initialises the NRT and then loads, as
numba's does, without the refresh. A cache miss compiles as before: numba's compiler refreshes
both contexts itself (``CompilerBase.__init__``), so a first compile, an edited kernel or a
function of a user's own is unchanged. The loaded code is the same bytes either way, so results
are bit for bit those of the stock load (the suite's kernel and log digests run with it).

Installed by the CLI only (like :mod:`arm_testbed.numba_scipy`), when ``numba.core.caching`` is
imported (a command that never imports numba does not import it for this), for the numba
versions it was read against (:data:`TESTED`); any other version keeps numba's own load. Set
``ARM_TESTBED_NUMBA_FULL_LOAD=1`` to keep numba's own load anyway.

The load also rebuilds each loaded function's *environment* (``numba.core.environment``: the
globals and constants of the module a function came from) without importing that module when
it is not imported yet. Cached code links numba's own helpers (``numba.np.arrayobj``'s array
allocation, ``numba.np.random``'s generator), and numba's ``_rebuild_env`` imports their modules
only to hand their ``__dict__`` to the environment (``numba.np.arrayobj`` alone: 70-130 ms
here). Only object-mode code reads an environment's globals (``core/pylowering.py``); nopython
code, every kernel and helper here, reads only its constants, which the cache file carries. An
environment made so holds a stand-in ``{"__name__": module}`` for globals.

Two more start-up costs of the first load go the same way:

- the NRT's own functions (atomic reference counts, ``NRT_MemInfo_data_fast``, …) are an LLVM
  module that ``rtsys.initialize`` compiles in every process (≈ 40 ms). The CLI keeps their
  machine code in the compile cache folder (:func:`_nrt_library`, a file keyed on numba's and
  llvmlite's versions, the CPU numba compiles for and the module's IR text, with the SHA-256 of
  its contents) and loads it as numba loads a cached function's; a missing file, or one whose
  bytes are not those written, is compiled as numba does and written again.
- numba's ``typeof`` of an ndarray asks ``isinstance(val, np.ma.MaskedArray)``, which imports
  ``numpy.ma`` (20-30 ms) to answer no. No MaskedArray exists before ``numpy.ma`` is imported,
  so until then :func:`_typeof_ndarray` types the array without asking (numba's own code after
  that question); after, numba's own function answers.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import struct
import sys

#: numba releases whose ``Cache.load_overload`` / ``rtsys.initialize`` this was read against.
TESTED = ("0.61", "0.62", "0.63", "0.64", "0.65", "0.66", "0.67", "0.68")
#: The environment variable that keeps numba's own cache load.
FULL_LOAD_ENV = "ARM_TESTBED_NUMBA_FULL_LOAD"

_installed = False


def _load_overload(self, sig, target_context):
    """``Cache.load_overload`` without ``target_context.refresh()``: the NRT's symbols, which
    cached code links against, are registered first (what refresh does before its imports)."""
    _initialize_nrt(target_context)
    with self._guard_against_spurious_io_errors():
        return self._load_overload(sig, target_context)
    # None returned if the `with` block swallows an exception (as numba's own)


def _initialize_nrt(target_context) -> None:
    """``rtsys.initialize`` (numba/core/runtime/nrt.py, as read for :data:`TESTED`), its
    compiled module from :func:`_nrt_library`."""
    from numba.core.runtime import rtsys

    if rtsys._init:
        return
    import llvmlite.binding as ll
    from numba.core import config
    from numba.core.compiler_lock import global_compiler_lock
    from numba.core.runtime import _nrt_python as _nrt

    with global_compiler_lock:
        if rtsys._init:
            return
        if config.NRT_STATS:
            _nrt.memsys_enable_stats()
        for py_name, address in _nrt.c_helpers.items():
            ll.add_symbol(py_name if py_name.startswith("_") else "NRT_" + py_name, address)
        rtsys._library = _nrt_library(target_context)
        rtsys._init = True


_NRT_MAGIC = b"arm-testbed nrt\n"


def _nrt_library(ctx):
    """The NRT's LLVM functions as a code library: their machine code from the compile cache
    folder where it was kept for this numba, llvmlite, CPU and IR, else compiled (numba's
    ``compile_nrt_functions``) and kept there (written whole or not at all)."""
    import llvmlite
    import numba
    from numba.core import config
    from numba.core.runtime import nrtdynmod

    ir_mod, library = nrtdynmod.create_nrt_module(ctx)
    codegen = ctx.codegen()
    key = hashlib.sha256(repr((numba.__version__, llvmlite.__version__, codegen.magic_tuple(),
                               str(ir_mod))).encode()).hexdigest()[:32]
    path = os.path.join(config.CACHE_DIR, f"arm_testbed_nrt_{key}.bin") if config.CACHE_DIR \
        else None
    kept = _read_nrt(path) if path else None
    if kept is not None:
        try:
            return codegen.unserialize_library((library.name, "object", kept))
        except Exception:  # noqa: BLE001 - an unusable file: compile, as numba does
            pass
    if path:
        library.enable_object_caching()  # its machine code kept, to be written below
    library.add_ir_module(ir_mod)
    library.finalize()
    if path:
        try:
            _write_nrt(path, library.serialize_using_object_code()[2])
        except ValueError:  # no object code to keep after all: nothing written
            pass
    return library


def _read_nrt(path: str) -> tuple[bytes, bytes] | None:
    """(object code, bitcode) from a file :func:`_write_nrt` wrote, else None (missing, or not
    byte for byte what was written: its SHA-256 is checked before any of it is used)."""
    try:
        with open(path, "rb") as fh:
            data = fh.read()
        head = len(_NRT_MAGIC) + 32
        if not data.startswith(_NRT_MAGIC) or hashlib.sha256(data[head:]).digest() != \
                data[len(_NRT_MAGIC):head]:
            return None
        pos = head
        parts = []
        for _ in range(2):
            (n,) = struct.unpack_from("<Q", data, pos)
            pos += 8
            if pos + n > len(data):
                return None
            parts.append(data[pos:pos + n])
            pos += n
        return (parts[0], parts[1]) if pos == len(data) else None
    except (OSError, struct.error):
        return None


def _write_nrt(path: str, data: tuple[bytes, bytes]) -> None:
    """The file :func:`_read_nrt` reads: the magic, the payload's SHA-256, then each part with
    its length; written whole or not at all."""
    body = b"".join(struct.pack("<Q", len(b)) + b for b in data)
    tmp = f"{path}.{os.getpid()}.tmp"
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(tmp, "wb") as fh:
            fh.write(_NRT_MAGIC + hashlib.sha256(body).digest() + body)
        os.replace(tmp, path)
    except OSError:
        try:
            os.unlink(tmp)
        except OSError:
            pass


def _typeof_ndarray(val, c):
    """numba's ``typeof`` of an ndarray (numba/core/typing/typeof.py) without importing
    ``numpy.ma`` to ask whether ``val`` is a MaskedArray: none exists before it is imported."""
    if "numpy.ma" in sys.modules:
        return _NUMBA_TYPEOF_NDARRAY(val, c)
    from numba.core import errors, types
    from numba.np import numpy_support

    try:
        dtype = numpy_support.from_dtype(val.dtype)
    except errors.NumbaNotImplementedError:
        raise errors.NumbaValueError(f"Unsupported array dtype: {val.dtype}") from None
    return types.Array(dtype, val.ndim, numpy_support.map_layout(val),
                       readonly=not val.flags.writeable)


_NUMBA_TYPEOF_NDARRAY = None


def _rebuild_env(modname, consts, env_name):
    """``numba.core.environment._rebuild_env`` (what a cached function's pickled environment
    calls) without importing ``modname`` when it is not imported yet: nopython code never reads
    an environment's globals (see the module docstring)."""
    from numba.core import environment

    env = environment.lookup_environment(env_name)
    if env is not None:
        return env
    mod = sys.modules.get(modname)
    env = environment.Environment(mod.__dict__ if mod is not None else {"__name__": modname})
    env.consts[:] = consts
    env.env_name = env_name
    environment.Environment._memo[env_name] = env
    return env


def _patch(caching) -> bool:
    """Replace ``caching.Cache.load_overload`` (the module ``numba.core.caching``); False where
    numba's version or its cache class is not the one this was read against."""
    global _installed
    version = getattr(sys.modules.get("numba"), "__version__", "")
    if ".".join(version.split(".")[:2]) not in TESTED:
        return False
    cache = getattr(caching, "Cache", None)
    if not all(hasattr(cache, a) for a in ("load_overload", "_load_overload",
                                           "_guard_against_spurious_io_errors")):
        return False
    from numba.core import environment

    if not callable(getattr(environment, "_rebuild_env", None)) or not hasattr(
            environment.Environment, "_memo"):
        return False
    global _NUMBA_TYPEOF_NDARRAY
    import numpy as np
    from numba.core.runtime import nrt
    from numba.core.typing.typeof import typeof_impl

    if not hasattr(nrt.rtsys, "_init") or not hasattr(type(nrt.rtsys), "library"):
        return False
    cache.load_overload = _load_overload
    environment._rebuild_env = _rebuild_env  # what the cache files' pickles name
    _NUMBA_TYPEOF_NDARRAY = typeof_impl.dispatch(np.ndarray)
    typeof_impl.register(np.ndarray)(_typeof_ndarray)
    _installed = True
    return True


class _PatchOnImport:
    """Finds ``numba.core.caching`` as the regular finders do and patches it once it has run;
    then leaves ``sys.meta_path``. (A meta-path finder by protocol, ``find_spec``: not an
    ``importlib.abc.MetaPathFinder``, whose import brings importlib.resources, ≈ 50 ms.)"""

    def find_spec(self, name, path=None, target=None):
        if name != "numba.core.caching":
            return None
        uninstall()
        spec = importlib.util.find_spec(name)
        loader = getattr(spec, "loader", None)
        if loader is None or not hasattr(loader, "exec_module"):
            return spec
        run = loader.exec_module

        def exec_module(module) -> None:
            run(module)
            _patch(module)

        loader.exec_module = exec_module
        return spec


_FINDER = _PatchOnImport()


def install() -> None:
    """Load cached kernels without numba's registries from now on (idempotent; a no-op with
    ``ARM_TESTBED_NUMBA_FULL_LOAD=1``)."""
    if _installed or os.environ.get(FULL_LOAD_ENV, "") not in ("", "0"):
        return
    caching = sys.modules.get("numba.core.caching")
    if caching is not None:
        _patch(caching)
    elif _FINDER not in sys.meta_path:
        sys.meta_path.insert(0, _FINDER)


def uninstall() -> None:
    if _FINDER in sys.meta_path:
        sys.meta_path.remove(_FINDER)


def installed() -> bool:
    """Whether cached kernels load without numba's registries in this process."""
    return _installed
