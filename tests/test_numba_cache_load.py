"""The CLI's cache load without numba's registries (arm_testbed/numba_cache_load.py): a run
loads its cached kernels without them, a log it writes verifies bit for bit under numba's own
load, and a function numba has to compile afterwards still compiles."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

from tests.conftest import ROOT

#: A fresh process: the CLI's 0.01 s run, then what it left loaded.
_RUN = ("import sys, contextlib, io\nfrom arm_testbed.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    rc = main(['run', '--duration', '0.01', '--out', {out!r}, '--no-rrd', '--no-mcap',"
        " '--no-figure'])\n"
        "from arm_testbed import numba_cache_load\n"
        "print(rc, numba_cache_load.installed(), 'numba.np.arraymath' in sys.modules,"
        " 'numba.np.npyimpl' in sys.modules, 'numba.np.arrayobj' in sys.modules,"
        " 'numpy.ma' in sys.modules)\n"
        "import numpy as np\nfrom numba import njit\n"
        "g = njit(lambda a: (np.sort(a)[::-1] * 2.0).sum() + len(str(a.size)))\n"
        "print(g(np.arange(4.0)), 'numba.np.arraymath' in sys.modules,"
        " 'numba.np.arrayobj' in sys.modules)\n")


def _python(code: str, **env: str) -> list[str]:
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300, cwd=ROOT, env={**os.environ, **env})
    assert p.returncode == 0, p.stderr
    return p.stdout.split()


def test_a_run_loads_its_kernels_without_numbas_registries(tmp_path):
    """The run's kernels come from the cache with none of numba's lowering registries
    imported, nor the modules of numba's helpers they link (``numba.np.arrayobj``: their
    environments are rebuilt without them), nor ``numpy.ma`` (typeof of an ndarray); a new
    function compiles afterwards (numba's compiler loads them then). The
    first call fills the compile cache where it is cold (a cache miss compiles, with the
    registries); the second is the load under test."""
    _python(_RUN.format(out=str(tmp_path)))
    out = _python(_RUN.format(out=str(tmp_path)))
    assert out == ["0", "True", "False", "False", "False", "False", "13.0", "True", "True"]


def test_the_full_load_is_kept_on_request(tmp_path):
    out = _python(_RUN.format(out=str(tmp_path)), ARM_TESTBED_NUMBA_FULL_LOAD="1")
    assert out == ["0", "False", "True", "True", "True", "True", "13.0", "True", "True"]


def test_a_log_written_with_it_verifies_under_numbas_own_load(tmp_path):
    """The same machine code either way: a log written by the CLI (registries skipped)
    re-simulates bit for bit in a process that loads the kernels with numba's own load."""
    run = subprocess.run(
        [sys.executable, "-m", "arm_testbed.cli", "run", "--scenario", "example2_realistic",
         "--duration", "0.5", "--out", str(tmp_path), "--no-rrd", "--no-figure", "--json"],
        capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert run.returncode == 0, run.stderr
    log = json.loads(run.stdout)["mcap"]
    ver = subprocess.run(
        [sys.executable, "-m", "arm_testbed.cli", "replay", log, "--verify", "--json"],
        capture_output=True, text=True, timeout=300, cwd=ROOT,
        env={**os.environ, "ARM_TESTBED_NUMBA_FULL_LOAD": "1"})
    assert ver.returncode == 0, ver.stderr
    got = json.loads(ver.stdout)["verify"]
    assert got["identical"] is True and got["compared_ticks"] == 500


def test_the_nrt_functions_load_from_the_compile_cache(tmp_path):
    """The NRT's compiled module is kept in the compile cache folder and loaded from there; a
    damaged file is compiled again and replaced, and the run is the same. On a copy of the
    folder (this test writes into it)."""
    _python(_RUN.format(out=str(tmp_path)))  # the kernels in the compile cache (cold: compiled)
    from arm_testbed import compile_cache

    compile_cache.configure()
    cache = tmp_path / "cache"
    shutil.copytree(os.environ["NUMBA_CACHE_DIR"], cache)
    for f in cache.glob("arm_testbed_nrt_*.bin"):
        f.unlink()
    want = ["0", "True", "False", "False", "False", "False", "13.0", "True", "True"]
    assert _python(_RUN.format(out=str(tmp_path)), NUMBA_CACHE_DIR=str(cache)) == want
    (kept,) = cache.glob("arm_testbed_nrt_*.bin")
    good = kept.read_bytes()
    assert good.startswith(b"arm-testbed nrt\n")
    for damaged in (b"garbage", good[:40], good[:-1] + bytes([good[-1] ^ 0xFF])):
        kept.write_bytes(damaged)
        assert _python(_RUN.format(out=str(tmp_path)), NUMBA_CACHE_DIR=str(cache)) == want
    assert kept.read_bytes() == good  # compiled again, the same machine code
