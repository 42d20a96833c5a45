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
"""

from __future__ import annotations

import importlib.util
import os
import sys

#: numba releases whose ``Cache.load_overload`` / ``rtsys.initialize`` this was read against.
TESTED = ("0.61", "0.62", "0.63", "0.64", "0.65", "0.66", "0.67", "0.68")
#: The environment variable that keeps numba's own cache load.
FULL_LOAD_ENV = "ARM_TESTBED_NUMBA_FULL_LOAD"

_installed = False


def _load_overload(self, sig, target_context):
    """``Cache.load_overload`` without ``target_context.refresh()``: the NRT's symbols, which
    cached code links against, are registered first (what refresh does before its imports)."""
    from numba.core.runtime import rtsys

    rtsys.initialize(target_context)
    with self._guard_against_spurious_io_errors():
        return self._load_overload(sig, target_context)
    # None returned if the `with` block swallows an exception (as numba's own)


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
    cache.load_overload = _load_overload
    environment._rebuild_env = _rebuild_env  # what the cache files' pickles name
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
