"""Start-up: what `run` imports and leaves behind, and the compile cache's key."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

from arm_testbed import compile_cache


def test_a_run_defers_scipy_and_freezes_its_start_up(tmp_path):
    """`run` in a fresh process: numba's registries loaded without scipy.linalg, numba's BLAS
    flag as its own check would have set it, the deferral gone from sys.meta_path, the
    collector on again with the start-up's objects frozen; a numba function that needs BLAS
    still compiles afterwards (numba imports scipy then) and computes the same numbers."""
    code = ("import gc, sys, contextlib, io\nfrom arm_testbed.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            f"    rc = main(['run', '--duration', '0.01', '--out', {str(tmp_path)!r}, '--no-rrd',"
            " '--no-mcap', '--no-figure'])\n"
            "import numba.np.arraymath as am\n"
            "from arm_testbed import numba_scipy\n"
            "before = 'scipy.linalg' in sys.modules\n"
            "import numpy as np\nfrom numba import njit\n"
            "f = njit(lambda a, b: (np.dot(a, b), np.convolve(a, b)))\n"
            "d, c = f(np.arange(3.0), np.ones(3))\n"
            "print(rc, before, am._HAVE_BLAS, numba_scipy._FINDER in sys.meta_path,"
            " gc.isenabled(), gc.get_freeze_count() > 10000, 'scipy.linalg' in sys.modules,"
            " d, c.tolist() == [0.0, 1.0, 3.0, 3.0, 2.0])\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert p.stdout.split() == ["0", "False", "True", "False", "True", "True", "True", "3.0",
                                "True"], p.stderr


def _reference_hash() -> str:
    """The compile cache's key as first defined: every ``*.py`` of the package in
    ``sorted(rglob)`` order, its relative name then its bytes."""
    pkg = Path(compile_cache.__file__).resolve().parent
    h = hashlib.sha256()
    for f in sorted(pkg.rglob("*.py")):
        h.update(str(f.relative_to(pkg)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def test_the_source_hash_is_the_hash_of_every_source(tmp_path):
    assert compile_cache.source_hash() == _reference_hash()
    memo = tmp_path / "memo.json"
    assert compile_cache.source_hash(memo) == _reference_hash()  # computed, then kept
    kept = json.loads(memo.read_text())
    assert kept["hash"] == _reference_hash()
    # while no file's size or mtime changed, the kept hash is what is used...
    memo.write_text(json.dumps({"stamp": kept["stamp"], "hash": "kept"}))
    assert compile_cache.source_hash(memo) == "kept"
    # ...and a different stamp (a file changed) hashes the contents again
    memo.write_text(json.dumps({"stamp": kept["stamp"] + "x", "hash": "kept"}))
    assert compile_cache.source_hash(memo) == _reference_hash()
    memo.write_text("not json")
    assert compile_cache.source_hash(memo) == _reference_hash()


def test_the_api_leaves_the_callers_collector_alone(tmp_path):
    """`simulate` with its files inside a user's program (a notebook, a training loop): no
    freeze, so the caller's objects stay collectable; the collector's state is the caller's."""
    code = ("import gc\nimport arm_testbed.api as at\n"
            f"at.simulate(duration_s=0.05, out={str(tmp_path)!r}, name='a', rrd=False)\n"
            "print(gc.isenabled(), gc.get_freeze_count())\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert p.stdout.split() == ["True", "0"], p.stderr
