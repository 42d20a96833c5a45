"""Shared fixtures: real scenarios, real controller files, real MuJoCo plant."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from arm_testbed import paths, scenario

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
