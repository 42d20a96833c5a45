"""Shared fixtures: real scenarios, real controller files, real MuJoCo plant."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from arm_testbed import paths
from arm_testbed.model import scenario

ROOT = paths.ROOT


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
