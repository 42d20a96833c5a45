"""libmujoco's stepping functions for compiled code: the ``libmujoco.so.*`` that ships inside
the mujoco package, loaded into LLVM's symbol table and declared to numba as external functions
(``mj_step``, ``mj_step1``, ``mj_step2`` taking the ``mjModel*`` and ``mjData*`` addresses of
the Python bindings' ``MjModel._address`` / ``MjData._address``). Compiled code that calls them
is cacheable (the symbols are resolved by name when the cache is loaded) and runs without the
GIL.

MuJoCo reports warnings (bad qpos/qvel/qacc/ctrl) through ``d.warning[i].number`` counters,
which the episode kernel reads; the text callback is replaced by a silent one so that nothing is
printed on stdout or appended to MUJOCO_LOG.TXT (the kernel builds the message from the
counters with ``mju_warningText``).
"""

from __future__ import annotations

import ctypes
import glob
import os

import llvmlite.binding as llvm
import mujoco
from numba import types

_LIB_PATH = sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco.so.*")))[0]
llvm.load_library_permanently(_LIB_PATH)
_lib = ctypes.CDLL(_LIB_PATH)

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
