"""The MuJoCo versions the project allows (pyproject.toml: >=3.3.7,<5): the libmujoco that the
compiled kernel calls is checked against the bindings (plant/mj_ctypes.py), and the kernel and
plant tests run once more under the oldest allowed MuJoCo, in an environment of its own
(`uv run --with`, over the project's locked one)."""

from __future__ import annotations

import ctypes.util
import os
import shutil
import subprocess

import mujoco
import pytest
from conftest import EXPECT_MUJOCO_ENV, ROOT

from arm_testbed.errors import InputError
from arm_testbed.plant import mj_ctypes

#: The lowest MuJoCo pyproject.toml allows; the lock holds the newest 4.0.x.
OLDEST = "3.3.7"
HEADER = int(mujoco.mjVERSION_HEADER)


def one_line(exc: InputError) -> str:
    text = exc.one_line()
    assert "\n" not in text
    return text


def test_the_kernel_calls_the_bindings_own_libmujoco():
    lib = mj_ctypes.LIBRARY
    assert lib.version == mujoco.__version__ == mujoco.mj_versionString()
    assert lib.path in mj_ctypes.loaded_paths()  # the file the bindings mapped, not another
    assert os.path.dirname(lib.path) == os.path.dirname(mujoco.__file__)
    assert mj_ctypes.parse_version(lib.version) is not None
    lo, hi = mj_ctypes.SUPPORTED
    assert lo <= mj_ctypes.parse_version(lib.version) < hi


def test_a_libmujoco_of_another_version_is_refused():
    """The real library, held against bindings of another version or header: one line naming
    the library and both versions (the CLI prints it and exits 2)."""
    other = "4.0.1" if mujoco.__version__.startswith("3.") else OLDEST
    with pytest.raises(InputError) as e:
        mj_ctypes.check_library(mj_ctypes.LIBRARY.path, other, HEADER)
    msg = one_line(e.value)
    assert msg.startswith(mj_ctypes.LIBRARY.path) and mujoco.__version__ in msg and other in msg
    assert "uv sync --locked" in msg
    with pytest.raises(InputError) as e:
        mj_ctypes.check_library(mj_ctypes.LIBRARY.path, mujoco.__version__, HEADER + 1)
    assert str(HEADER + 1) in one_line(e.value)


def test_a_library_that_is_not_libmujoco_is_refused(tmp_path):
    libm = ctypes.util.find_library("m")  # a real shared library without MuJoCo's symbols
    with pytest.raises(InputError) as e:
        mj_ctypes.check_library(libm, mujoco.__version__, HEADER)
    assert "mj_step" in one_line(e.value)
    junk = tmp_path / "libmujoco.so.9.9.9"
    junk.write_bytes(b"\x7fELF not really")
    with pytest.raises(InputError) as e:
        mj_ctypes.check_library(str(junk), mujoco.__version__, HEADER)
    assert one_line(e.value).startswith(str(junk)) and "cannot be loaded" in one_line(e.value)


def test_versions_outside_the_supported_range():
    assert mj_ctypes.parse_version("4.0.1") == (4, 0, 1) and mj_ctypes.parse_version("4.0") is None
    lo, hi = mj_ctypes.SUPPORTED
    assert lo == mj_ctypes.parse_version(OLDEST) and hi == (5, 0, 0)  # pyproject's range
    text = (ROOT / "pyproject.toml").read_text()
    assert f'"mujoco>={OLDEST},<5"' in text


def test_kernel_and_plant_tests_pass_under_the_oldest_mujoco():
    """`uv run --locked --with mujoco==3.3.7 pytest -q tests/test_kernel.py tests/test_plant.py`:
    the locked environment with MuJoCo 3.3.7 laid over it (uv's cache, the project's .venv
    untouched). Their bit-identity references are the same digests the locked MuJoCo meets."""
    if os.environ.get(EXPECT_MUJOCO_ENV):
        pytest.skip("this is the run under another MuJoCo already")
    uv = os.environ.get("UV") or shutil.which("uv")  # `uv run` names itself in $UV
    if not uv:
        pytest.skip(f"uv not found (pip install uv): the run under mujoco {OLDEST} needs it")
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    env[EXPECT_MUJOCO_ENV] = OLDEST
    cmd = [uv, "run", "--locked", "--with", f"mujoco=={OLDEST}", "python", "-m", "pytest", "-q",
           "-p", "no:cacheprovider", "tests/test_kernel.py", "tests/test_plant.py"]
    p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=1200,
                       stdin=subprocess.DEVNULL)
    tail = (p.stdout[-4000:] + p.stderr[-2000:])
    assert p.returncode == 0, tail
    assert " passed" in p.stdout and " failed" not in p.stdout, tail


def test_the_cli_names_a_mismatched_libmujoco_in_one_line(tmp_path):
    """The whole path through the CLI: the check runs when the commands are imported, before any
    compiled code has called libmujoco, and a mismatch is one line on stderr, exit 2, nothing
    written. A second build of libmujoco is not at hand, so in that process only the bindings
    claim another version (``mujoco.__version__``) before arm_testbed is imported."""
    import sys

    other = "4.0.1" if mujoco.__version__.startswith("3.") else OLDEST
    code = (f"import sys, mujoco; mujoco.__version__ = {other!r}\n"
            "from arm_testbed.cli import main\n"
            f"sys.exit(main(['run', '--duration', '0.1', '--out', {str(tmp_path)!r}]))\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       timeout=300)
    err = p.stderr.strip().splitlines()
    assert p.returncode == 2, p.stderr
    assert len(err) == 1 and "Traceback" not in p.stderr, p.stderr
    assert err[0].startswith(f"arm-testbed: {mj_ctypes.LIBRARY.path}: libmujoco {mujoco.__version__}")
    assert other in err[0] and "uv sync --locked" in err[0]
    assert not list(tmp_path.iterdir())
