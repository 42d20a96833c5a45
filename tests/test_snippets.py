"""Every fenced snippet of the README and the docs runs as written, so none can rot.

A block's language says what is done with it: ``python`` runs as a script, an untagged /
``sh`` / ``bash`` block runs line by line in bash (each line must exit 0), ``toml`` and ``json``
must parse; other languages (``yaml`` cluster configs) are shown, not run. Each runs in a fresh
folder that holds the project's data folders (examples/, scenarios/, controllers/, models/,
docs/) and an empty logs/ (``ARM_TESTBED_ROOT`` names it, so ``logs/`` is its own), with this
environment's ``arm-testbed`` first on PATH; a leading
``uv run [--locked]`` is dropped (the environment is already this one).

An HTML comment on the line before a block adjusts it, and says why:

- ``<!-- snippet: skip REASON -->``: not run (root installs, a browser app, the quick start that
  CI runs itself);
- ``<!-- snippet: short SECONDS -->``: ``--duration SECONDS`` is added to each ``run``, ``sweep``,
  ``ablate`` and ``robustness`` line that names no duration (a test-sized horizon);
- ``<!-- snippet: not-here "TEXT" REASON -->``: lines containing TEXT are not run (a viewer
  window that stays open until closed; tests/test_viewer.py covers it).
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), ROOT / "controllers" / "README.md",
        ROOT / "models" / "README.md"]
DATA = ("examples", "scenarios", "controllers", "models", "docs", "tests")
SHELL = {"", "sh", "bash", "shell", "console"}
SHORT_COMMANDS = ("run", "sweep", "ablate", "robustness")
MARKER = re.compile(r"<!--\s*snippet:\s*(.*?)\s*-->")


@dataclass
class Snippet:
    file: Path
    line: int
    lang: str
    text: str
    marker: list[str]

    @property
    def id(self) -> str:
        return f"{self.file.relative_to(ROOT)}:{self.line}"


def snippets() -> list[Snippet]:
    out = []
    for f in DOCS:
        lines = f.read_text(encoding="utf-8").splitlines()
        i = 0
        while i < len(lines):
            m = re.match(r"^```(\S*)\s*$", lines[i])
            if not m:
                i += 1
                continue
            j = i + 1
            while j < len(lines) and not lines[j].startswith("```"):
                j += 1
            marks, k = [], i - 1
            while k >= 0 and re.match(r"^<!--.*-->\s*$", lines[k]):  # comments above the fence
                if mk := MARKER.search(lines[k]):
                    marks.insert(0, mk.group(1))
                k -= 1
            out.append(Snippet(f, i + 1, m.group(1).lower(), "\n".join(lines[i + 1 : j]),
                               marks))
            i = j + 1
    return out


ALL = snippets()


def test_markers_give_reasons():
    for s in ALL:
        for mk in s.marker:
            assert mk.split()[0] in ("skip", "short", "not-here"), f"{s.id}: unknown {mk!r}"
            if mk.startswith("skip"):
                assert len(mk.split()) >= 3, f"{s.id}: a skip says why"
            if mk.startswith("not-here"):
                assert re.match(r'not-here "[^"]+" \S+', mk), f"{s.id}: not-here \"TEXT\" REASON"


def _skipped(s: Snippet) -> bool:
    return any(mk.startswith("skip") for mk in s.marker)


def _option(s: Snippet, pattern: str) -> re.Match | None:
    return next((m for mk in s.marker if (m := re.match(pattern, mk))), None)


def _sandbox(tmp_path: Path) -> Path:
    for d in DATA:
        (tmp_path / d).symlink_to(ROOT / d)
    (tmp_path / "logs").mkdir()
    return tmp_path


def _env(root: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env["PYTHONPATH"] = str(ROOT)
    env["ARM_TESTBED_ROOT"] = str(root)  # the project's data folders: the sandbox's (its logs/)
    env.pop("DISPLAY", None)
    env.pop("WAYLAND_DISPLAY", None)
    return env


def _shell_lines(s: Snippet) -> list[str]:
    """The block's commands: continuation lines joined, comments and blank lines dropped."""
    joined, cur = [], ""
    for raw in s.text.splitlines():
        cur += raw.rstrip()[:-1] + " " if raw.rstrip().endswith("\\") else raw
        if not raw.rstrip().endswith("\\"):
            joined.append(cur)
            cur = ""
    short = _option(s, r"short (\S+)")
    not_here = [m.group(1) for mk in s.marker if (m := re.match(r'not-here "([^"]+)"', mk))]
    out = []
    for line in joined:
        cmd = line.split("  #")[0].split(" # ")[0].strip()
        if not cmd or cmd.startswith("#"):
            continue
        if any(text in cmd for text in not_here):
            continue
        cmd = re.sub(r"^uv run (--locked )?", "", cmd)
        words = shlex.split(cmd)
        if (short and len(words) > 1 and words[0] == "arm-testbed" and words[1] in SHORT_COMMANDS
                and "--duration" not in words):
            cmd += f" --duration {short.group(1)}"
        out.append(cmd)
    return out


@pytest.mark.parametrize("s", [s for s in ALL if not _skipped(s)],
                         ids=lambda s: s.id)
def test_snippet_runs_as_written(s: Snippet, tmp_path):
    where = _sandbox(tmp_path)
    if s.lang == "python":
        script = where / "snippet.py"
        script.write_text(s.text + "\n", encoding="utf-8")
        r = subprocess.run([sys.executable, str(script)], cwd=where, env=_env(where),
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, f"{s.id}\n{r.stderr[-3000:]}"
    elif s.lang in SHELL:
        lines = _shell_lines(s)
        assert lines, f"{s.id}: a shell block with no command"
        for cmd in lines:
            r = subprocess.run(["bash", "-o", "pipefail", "-c", cmd], cwd=where, env=_env(where),
                               capture_output=True, text=True, timeout=600, stdin=subprocess.DEVNULL)
            assert r.returncode == 0, f"{s.id}: {cmd}\n{r.stderr[-3000:]}"
    elif s.lang == "toml":
        tomllib.loads(s.text)
    elif s.lang == "json":
        json.loads(s.text)
    else:
        pytest.skip(f"{s.lang}: shown, not run")
