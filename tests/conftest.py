"""Shared fixtures: real scenarios, real controller files, real MuJoCo plant."""

from __future__ import annotations

import ctypes.util
import os
import shutil
import subprocess
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path

import pytest

from arm_testbed import paths
from arm_testbed.model import scenario

ROOT = paths.ROOT

#: Set by .ci/run: a test marked ``system_packages`` whose packages are missing fails instead of
#: being skipped, so CI runs every viewer and render test.
REQUIRE_VIEWER_ENV = "ARM_TESTBED_REQUIRE_VIEWER"


def _debian_packages() -> dict[str, Callable[[], bool]]:
    """Debian package -> whether what the tests use from it is on this machine (the real file:
    the binary, the ICD manifest, the shared library)."""
    from arm_testbed.telemetry import rerun_viewer as rv

    return {
        "xvfb": lambda: shutil.which("Xvfb") is not None,
        "mesa-vulkan-drivers": lambda: rv.lavapipe_icd() is not None,  # lavapipe's ICD manifest
        "libvulkan1": rv._has_vulkan_loader,
        "libosmesa6": lambda: ctypes.util.find_library("OSMesa") is not None,
    }


def missing_debian_packages(*names: str) -> list[str]:
    checks = _debian_packages()
    unknown = set(names) - set(checks)
    assert not unknown, f"no check for Debian package(s) {sorted(unknown)}"
    return [n for n in names if not checks[n]()]


#: Set by tests/test_mujoco_versions.py for its run of the kernel and plant tests under another
#: MuJoCo: the version that run must import (and the guard that keeps it from starting another).
EXPECT_MUJOCO_ENV = "ARM_TESTBED_EXPECT_MUJOCO"


def pytest_configure(config):
    expected = os.environ.get(EXPECT_MUJOCO_ENV)
    if expected:
        import mujoco

        if mujoco.__version__ != expected:
            raise pytest.UsageError(f"{EXPECT_MUJOCO_ENV}={expected} but mujoco {mujoco.__version__} "
                                    f"is imported ({mujoco.__file__})")
    config.addinivalue_line(
        "markers", "system_packages(*names): the test needs these Debian packages (Xvfb, Mesa's lavapipe "
        f"Vulkan driver, OSMesa); skipped without them unless {REQUIRE_VIEWER_ENV}=1, then failed")


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    """Before the test's fixtures are built: skip (or, with ARM_TESTBED_REQUIRE_VIEWER=1, fail) a
    ``system_packages`` test whose packages are missing, naming the apt-get line that installs them."""
    names = [n for mark in item.iter_markers("system_packages") for n in mark.args]
    missing = missing_debian_packages(*names) if names else []
    if not missing:
        return
    reason = (f"needs the Debian package(s) {', '.join(missing)}: apt-get install -y {' '.join(missing)}")
    if os.environ.get(REQUIRE_VIEWER_ENV) == "1":
        pytest.fail(f"{reason} ({REQUIRE_VIEWER_ENV}=1 requires them)", pytrace=False)
    pytest.skip(reason)


def env_tool(name: str) -> Path:
    """A command-line tool of this test environment (a locked dependency's console script), next
    to the interpreter running the tests, whatever PATH holds."""
    exe = Path(sys.executable).parent / name
    assert exe.is_file() and os.access(exe, os.X_OK), (
        f"{exe} missing: the environment lacks {name} (uv sync --locked installs it)")
    return exe


def inertia_matrix(model, data):
    """MuJoCo's joint-space inertia M(q) (nv, nv) of ``data``'s last mj_forward, by mj_mulM on
    unit vectors (an API of MuJoCo 3.3 and 4; ``MjData.qM`` is gone in 4.0). kg·m² for a hinge."""
    import mujoco
    import numpy as np

    M = np.zeros((model.nv, model.nv))
    e, col = np.zeros(model.nv), np.zeros(model.nv)
    for j in range(model.nv):
        e[:] = 0.0
        e[j] = 1.0
        mujoco.mj_mulM(model, data, col, e)
        M[:, j] = col
    return M


@pytest.fixture(scope="session")
def example2():
    return scenario.load("example2")


@pytest.fixture(scope="session")
def example1():
    return scenario.load("example1")


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def cli(*args: str, cwd: Path | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    """Run the real `arm-testbed` CLI in a subprocess."""
    return subprocess.run(
        [sys.executable, "-m", "arm_testbed.cli", *args],
        capture_output=True, text=True, cwd=cwd or ROOT, timeout=timeout,
    )


def _toml_value(v) -> str:
    import numpy as np

    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(float(v)) if isinstance(v, float) else str(v)


def controller_file(path: Path, *, K, L, X1=None, kind="composite", law="theorem4", Q=1.0, mu=0.0,
                    observer_input="command", period_s=0.001, grid=None, width=0.5,
                    projection_bound=None) -> Path:
    """Write a real controller file (the format of controllers/README.md)."""
    grid = grid or [[-1.0, 1.0, 5], [-1.0, 1.0, 5]]
    lines = ["[controller]", f'kind = "{kind}"', f"period_s = {period_s!r}",
             f'observer_input = "{observer_input}"', f'adaptive_law = "{law}"']
    if projection_bound is not None:
        lines.append(f"projection_bound = {projection_bound!r}")
    lines += ["[gains]", f"K = {_toml_value(K)}", f"L = {_toml_value(L)}"]
    lines.append(f"X1 = {_toml_value(X1)}" if X1 is not None else 'P1_source = "lyapunov"')
    lines += ["[adaptation]", f"Q = {_toml_value(Q)}", f"mu = {mu!r}",
              "[rbf]", f"grid = {_toml_value(grid)}", f"width = {width!r}"]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def short_log(tmp_path_factory):
    """A complete 3 s MCAP log of the main job's scenario (no .rrd, no figure)."""
    from arm_testbed.cli import main

    d = tmp_path_factory.mktemp("short")
    assert main(["run", "--duration", "3", "--out", str(d), "--name", "r", "--no-rrd",
                 "--no-figure"]) == 0
    return d / "r.mcap"
